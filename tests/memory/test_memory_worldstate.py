"""World state replay and the feasibility check, table-driven."""

from __future__ import annotations

import pytest

from carma.memory import WorldState, changes_state, replay_world
from carma.types import TimedTriplet, Triplet

A, B = "person_a", "person_b"


def rec(*rows: tuple[str, str, str, str] | tuple[str, str, str, str, str]) -> list[TimedTriplet]:
    """(actor, action, object, on[, receiver]) rows at t = 1, 2, 3 …"""
    out = []
    for i, row in enumerate(rows):
        actor, action, obj, on, *rest = row
        out.append(TimedTriplet(float(i + 1), actor, Triplet(action, obj, on, receiver=rest[0] if rest else "")))
    return out


@pytest.mark.parametrize(
    ("record", "obj", "holder", "support"),
    [
        (rec((A, "grasp", "object_1", "")), "object_1", A, None),  # grasp: held by the actor
        (rec((A, "pick_up", "object_1", "")), "object_1", A, None),  # synonym of grasp
        (rec((A, "hold", "object_1", "")), "object_1", A, None),  # hold implies held
        (rec((A, "grasp", "object_1", ""), (A, "place_down", "object_1", "object_3")), "object_1", None, "object_3"),
        (rec((A, "grasp", "object_1", ""), (A, "place", "object_1", "object_3")), "object_1", None, "object_3"),
        (rec((A, "grasp", "object_1", ""), (A, "place_down", "object_1", "")), "object_1", None, None),  # on the table
        (rec((A, "grasp", "object_1", ""), (A, "pour", "object_1", "object_3")), "object_1", A, None),  # pour keeps
        (rec((A, "grasp", "object_1", ""), (A, "fill", "object_1", "object_3")), "object_1", A, None),  # fill = pour
        (rec((A, "grasp", "object_1", ""), (A, "handover", "object_1", "", B)), "object_1", B, None),  # to receiver
        (rec((A, "grasp", "object_1", ""), (A, "idle", "", "")), "object_1", A, None),  # idle changes nothing
        (rec((A, "place_down", "object_1", "object_3"), (B, "grasp", "object_1", "")), "object_1", B, None),
        (rec((A, "grasp", "object_1", "")), "object_2", None, None),  # never mentioned
        (rec((A, "teleport", "object_1", "")), "object_1", None, None),  # unknown action: ignored
    ],
)
def test_replay(record: list[TimedTriplet], obj: str, holder: str | None, support: str | None) -> None:
    world = replay_world(record)
    assert (world.holder(obj), world.support(obj)) == (holder, support)


def test_replay_sorts_by_time_and_lists_held_objects() -> None:
    record = rec((A, "grasp", "object_1", ""), (A, "grasp", "object_2", ""), (B, "grasp", "object_3", ""))
    world = replay_world(reversed(record))
    assert world.held_by(A) == ["object_1", "object_2"] and world.held_by(B) == ["object_3"]
    assert world.last_t == 3.0


def test_handover_with_robot_and_no_receiver_goes_to_the_robot_hand() -> None:
    world = replay_world(
        [
            TimedTriplet(1.0, A, Triplet("grasp", "object_1")),
            TimedTriplet(2.0, A, Triplet("handover", "object_1", robot_interaction=True)),
        ]
    )
    assert world.holder("object_1") == "robot_hand"


HELD_BY_B = rec((B, "grasp", "object_3", ""))


@pytest.mark.parametrize(
    ("record", "actor", "triplet", "reason"),
    [
        ([], A, Triplet("place_down", "object_2", "object_5"), f"object_2 is not held by {A}"),  # never grasped
        ([], A, Triplet("pour", "object_2", "object_3"), f"object_2 is not held by {A}"),  # pour needs it in hand
        (HELD_BY_B, A, Triplet("grasp", "object_3"), f"object_3 is held by {B}"),  # another holds it
        (HELD_BY_B, A, Triplet("hold", "object_3"), f"object_3 is held by {B}"),
        (HELD_BY_B, A, Triplet("place_down", "object_3", "object_1"), f"object_3 is not held by {A}"),
        (HELD_BY_B, A, Triplet("handover", "object_3", receiver="person_c"), f"object_3 is held by {B}"),
        (HELD_BY_B, B, Triplet("place_down", "object_3", "object_3"), "object_3 cannot be on itself"),
        (HELD_BY_B, B, Triplet("place_down", "object_3", "object_1"), None),  # the holder places it
        (HELD_BY_B, B, Triplet("pour", "object_3", "object_1"), None),
        (HELD_BY_B, B, Triplet("grasp", "object_3"), None),  # re-grasping what one holds
        (HELD_BY_B, B, Triplet("handover", "object_3", receiver=A), None),
        ([], A, Triplet("grasp", "object_1"), None),  # free object
        ([], A, Triplet("handover", "object_1", robot_interaction=True), None),  # robot hands it over
        ([], A, Triplet("idle"), None),  # idle is always possible
        ([], A, Triplet("teleport", "object_1"), "unknown action 'teleport'"),
    ],
)
def test_check(record: list[TimedTriplet], actor: str, triplet: Triplet, reason: str | None) -> None:
    assert replay_world(record).check(actor, triplet) == reason


@pytest.mark.parametrize(
    ("triplet", "expected"),
    [
        (Triplet("grasp", "object_1"), True),
        (Triplet("place", "object_1", "object_2"), True),
        (Triplet("handover", "object_1"), True),
        (Triplet("pour", "object_1", "object_2"), False),  # holder unchanged
        (Triplet("idle"), False),
        (Triplet("grasp", ""), False),  # no object: nothing to change
    ],
)
def test_changes_state(triplet: Triplet, expected: bool) -> None:
    assert changes_state(triplet) is expected


def test_world_state_copy_is_independent() -> None:
    world = WorldState()
    world.apply(A, Triplet("grasp", "object_1"))
    other = world.copy()
    other.apply(A, Triplet("place_down", "object_1", "object_2"))
    assert world.holder("object_1") == A and other.holder("object_1") is None
