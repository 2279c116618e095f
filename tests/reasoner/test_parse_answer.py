"""``parse_answer``: a table of the answers VLMs really give, and a property over any text."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carma.errors import VLMResponseError
from carma.reasoner import parse_answer
from carma.types import Action, Triplet

KNOWN = ("object_1", "object_2", "object_3")


@pytest.mark.parametrize(
    ("text", "expected", "error"),
    [
        # the schema's own shape
        (
            '{"action": "hold", "object": "object_1", "on": "", "relation": "", "robot_interaction": false}',
            Triplet("hold", "object_1"),
            None,
        ),
        # prose around the JSON, as chat models like to add
        (
            'Sure! Here is the answer: {"action": "grasp", "object": "object_2"} Hope this helps.',
            Triplet("grasp", "object_2"),
            None,
        ),
        # a ```json fence
        (
            '```json\n{"action": "place_down", "object": "object_1", "on": "object_3"}\n```',
            Triplet("place_down", "object_1", "object_3"),
            None,
        ),
        # "in" instead of "on" sets the relation
        (
            '{"action": "pour", "object": "object_1", "in": "object_2"}',
            Triplet("pour", "object_1", "object_2", relation="in"),
            None,
        ),
        # a synonym of the vocabulary (pick_up -> grasp)
        ('{"action": "pick up", "object": "object_3"}', Triplet("grasp", "object_3"), None),
        # idle drops any object the model still names
        ('{"action": "idle", "object": "object_1"}', Triplet.idle(), None),
        # None/"none"/null mean no object
        ('{"action": "hold", "object": "none", "on": null}', Triplet("hold"), None),
        # robot_interaction as a string
        (
            '{"action": "handover", "object": "object_1", "robot_interaction": "yes"}',
            Triplet("handover", "object_1", robot_interaction=True),
            None,
        ),
        # a one-element list around the object
        ('[{"action": "hold", "object": "object_2"}]', Triplet("hold", "object_2"), None),
        # unknown object id: not grounded
        ('{"action": "hold", "object": "object_9"}', None, VLMResponseError),
        # unknown second object
        ('{"action": "place_down", "object": "object_1", "on": "table"}', None, VLMResponseError),
        # an action outside the vocabulary
        ('{"action": "juggle", "object": "object_1"}', None, VLMResponseError),
        # no action at all
        ('{"object": "object_1"}', None, VLMResponseError),
        # action of the wrong type
        ('{"action": 3}', None, VLMResponseError),
        # robot_interaction that is not a boolean
        ('{"action": "hold", "robot_interaction": "maybe"}', None, VLMResponseError),
        # plain prose
        ("The person is holding a cup.", None, VLMResponseError),
        # empty and blank answers
        ("", None, VLMResponseError),
        ("   \n", None, VLMResponseError),
        # JSON that is not an object
        ("42", None, VLMResponseError),
        ('["hold", "object_1"]', None, VLMResponseError),
        # cut at max tokens
        ('{"action": "hold", "obj', None, VLMResponseError),
        # an integer too long for Python's int parser (was a ValueError before the fix)
        ('{"action": "hold", "n": ' + "9" * 5000 + "}", None, VLMResponseError),
        # ... and on its own
        ("9" * 5000, None, VLMResponseError),
        # nesting deeper than the JSON parser's recursion limit
        ('{"action": ' + "[" * 100_000 + "]" * 100_000 + "}", None, VLMResponseError),
    ],
)
def test_parse_answer_table(text: str, expected: Triplet | None, error: type[Exception] | None) -> None:
    if error is not None:
        with pytest.raises(error):
            parse_answer(text, KNOWN)
    else:
        assert parse_answer(text, KNOWN) == expected


def test_none_is_an_empty_answer() -> None:
    with pytest.raises(VLMResponseError, match="empty"):
        parse_answer(None, KNOWN)


def test_robot_interaction_needs_a_robot() -> None:
    text = '{"action": "handover", "object": "object_1", "robot_interaction": true}'
    assert parse_answer(text, KNOWN, robot_known=False).robot_interaction is False


# -- property: whatever the text, a triplet or a VLMResponseError -----------------------
_BIG = "__BIG_NUMBER__"

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from([*(a.value for a in Action), "pick_up", "place", *KNOWN, "object_9", "robot_hand", "none", ""]),
    st.just(_BIG),  # replaced by a >4300-digit integer literal after dumping
)
json_values = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)
answer_keys = st.sampled_from(["action", "object", "on", "in", "relation", "robot_interaction", "receiver"])
answer_dicts = st.dictionaries(answer_keys | st.text(max_size=10), json_values, max_size=7)


def _dump(value: Any, big_digits: int) -> str:
    text = json.dumps(value, ensure_ascii=False)  # NaN/Infinity allowed, as lenient servers emit them
    return text.replace(f'"{_BIG}"', "1" + "7" * big_digits)


def _wrap(body: str, how: int) -> str:
    return [body, f"Answer: {body} done", f"```json\n{body}\n```", f"```\n{body}", body[: len(body) // 2]][how]


def _check(text: str) -> None:
    try:
        triplet = parse_answer(text, KNOWN)
    except VLMResponseError:
        return
    assert triplet.action in {a.value for a in Action}
    assert triplet.object in (*KNOWN, "")
    assert triplet.on in (*KNOWN, "")
    assert triplet.relation in ("on", "in")
    assert isinstance(triplet.robot_interaction, bool)


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text())
def test_any_text_parses_or_raises_vlm_error(text: str) -> None:
    _check(text)


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(answer_dicts, st.integers(0, 4), st.sampled_from([10, 4400, 6000]))
def test_any_json_answer_parses_or_raises_vlm_error(data: dict[str, Any], how: int, big: int) -> None:
    _check(_wrap(_dump(data, big), how))


@settings(deadline=None)
@given(json_values, st.integers(0, 4))
def test_any_json_value_parses_or_raises_vlm_error(value: Any, how: int) -> None:
    _check(_wrap(_dump(value, 4400), how))


@settings(deadline=None)
@given(
    st.sampled_from([a.value for a in Action]),
    st.sampled_from([*KNOWN, ""]),
    st.sampled_from([*KNOWN, ""]),
    st.booleans(),
)
def test_valid_answers_round_trip(action: str, obj: str, on: str, robot: bool) -> None:
    text = json.dumps({"action": action, "object": obj, "on": on, "relation": "on", "robot_interaction": robot})
    triplet = parse_answer(text, KNOWN)
    if action == "idle":
        assert triplet == Triplet.idle()
    else:
        assert (triplet.action, triplet.object, triplet.on, triplet.robot_interaction) == (action, obj, on, robot)
