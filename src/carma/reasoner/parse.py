"""Turn a reasoner's answer text into a grounded :class:`~carma.types.Triplet`.

VLMs wrap JSON in prose or code fences, use synonyms, name objects that do not exist.
:func:`parse_answer` accepts the first JSON object in the text, maps the action through
the dataset's synonyms and checks every object id against the known instances. Whatever
the input, it returns a triplet or raises :class:`~carma.errors.VLMResponseError`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from carma.errors import VLMResponseError
from carma.types import Action, Triplet, parse_action

_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL | re.IGNORECASE)


class Answer(BaseModel):
    """The answer's schema (paper Fig. 2); extra keys are ignored."""

    model_config = ConfigDict(extra="ignore", str_strip_whitespace=True)

    action: str
    object: str = ""
    on: str = ""
    relation: str = "on"
    robot_interaction: bool = False

    @field_validator("object", "on", "relation", mode="before")
    @classmethod
    def _none_is_empty(cls, value: Any) -> Any:
        if value is None:
            return ""
        if isinstance(value, str) and value.strip().lower() in ("none", "null", "n/a"):
            return ""
        return value

    @field_validator("robot_interaction", mode="before")
    @classmethod
    def _boolish(cls, value: Any) -> Any:
        if isinstance(value, str) and value.strip().lower() in ("true", "false", "yes", "no"):
            return value.strip().lower() in ("true", "yes")
        if value is None:
            return False
        return value


#: Answers longer than this are refused before any parsing (a valid one is ~100 characters).
MAX_ANSWER_CHARS = 100_000


def _object_spans(text: str) -> list[tuple[int, int]]:
    """``(start, end)`` of every balanced ``{…}`` in ``text``, by start; one linear pass.

    Braces inside JSON strings do not count (strings are only tracked inside braces, so
    an apostrophe in the prose around the JSON cannot derail the scan).
    """
    spans: list[tuple[int, int]] = []
    opened: list[int] = []
    in_string = escaped = False
    for i, char in enumerate(text):
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == "{":
            opened.append(i)
        elif char == "}" and opened:
            spans.append((opened.pop(), i + 1))
        elif char == '"' and opened:
            in_string = True
    spans.sort()
    return spans


def _first_json_object(text: str) -> Any:
    """The first ``{…}`` of ``text`` (a fenced block's first) that is JSON; linear in the
    text's length: each candidate span is parsed at most once and the parsing done in all
    is bounded by a few times the length."""
    fenced = _FENCE.search(text)
    candidates = [fenced.group(1)] if fenced else []
    candidates.append(text)
    budget = 4 * len(text) + 1000
    for candidate in candidates:
        for start, end in _object_spans(candidate):
            if budget <= 0:
                break
            budget -= end - start
            try:
                return json.loads(candidate[start:end])
            except (ValueError, RecursionError):
                # ValueError, not only JSONDecodeError: an integer of more than 4300 digits
                # raises a plain ValueError (Python's int max_str_digits guard).
                continue
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError, ValueError):
        raise VLMResponseError("answer holds no JSON object", body=text[:2000]) from None


def parse_answer(text: str | None, known_objects: Collection[str], *, robot_known: bool = True) -> Triplet:
    """Parse and ground one answer.

    Args:
        text: the raw answer (may be ``None`` or empty).
        known_objects: the instance ids the prompt showed; any other id is rejected.
        robot_known: whether a robot is in the scene (else ``robot_interaction`` is forced false).

    Raises:
        VLMResponseError: empty, not JSON, wrong shape, unknown action or unknown object id.
    """
    if text is None or not str(text).strip():
        raise VLMResponseError("empty answer", body=text or "")
    if len(text) > MAX_ANSWER_CHARS:
        raise VLMResponseError(
            f"answer of {len(text)} characters is over the limit of {MAX_ANSWER_CHARS}", body=text[:2000]
        )
    data = _first_json_object(str(text))
    if isinstance(data, list) and len(data) == 1:
        data = data[0]
    if not isinstance(data, dict):
        raise VLMResponseError(f"answer is a JSON {type(data).__name__}, not an object", body=str(text)[:2000])
    if "on" not in data and isinstance(data.get("in"), str):
        data = {**data, "on": data["in"], "relation": "in"}
    try:
        answer = Answer.model_validate(data)
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "answer"
        raise VLMResponseError(f"invalid answer field {where}: {first.get('msg')}", body=str(text)[:2000]) from None
    try:
        action = parse_action(answer.action)
    except ValueError as e:
        raise VLMResponseError(str(e), body=str(text)[:2000]) from None
    known = set(known_objects)
    for role, value in (("object", answer.object), ("on", answer.on)):
        if value and value not in known:
            raise VLMResponseError(
                f"answer names unknown {role} {value!r} (known: {', '.join(sorted(known)) or 'none'})",
                body=str(text)[:2000],
            )
    relation = answer.relation.lower() if answer.relation.lower() in ("on", "in") else "on"
    if action is Action.IDLE:
        return Triplet.idle()
    return Triplet(
        action=action.value,
        object=answer.object,
        on=answer.on,
        relation=relation,
        robot_interaction=bool(answer.robot_interaction) and robot_known,
    )
