"""Small typed containers that flow between carma's components.

A :class:`Triplet` is the system's output: who (actor) does what (action) with which
object instance, optionally on/in a second instance, and whether the robot takes part.
It reads and writes the dataset's JSON format unchanged, so carma's results and the
published runs are interchangeable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

from carma.errors import CarmaError, ConfigError

#: The dataset's id of the robot's hand (a reference crop, a holder, a receiver).
ROBOT_HAND = "robot_hand"


class Action(str, Enum):
    """The actions of the CARMA task vocabulary (paper Fig. 2)."""

    IDLE = "idle"
    GRASP = "grasp"
    HOLD = "hold"
    PLACE_DOWN = "place_down"
    POUR = "pour"
    HANDOVER = "handover"


#: Synonyms the dataset's annotations and VLM answers use, mapped to the vocabulary.
ACTION_SYNONYMS: dict[str, Action] = {
    "pick_up": Action.GRASP,
    "pickup": Action.GRASP,
    "pick": Action.GRASP,
    "place": Action.PLACE_DOWN,
    "put_down": Action.PLACE_DOWN,
    "fill": Action.POUR,
    "hand_over": Action.HANDOVER,
    "none": Action.IDLE,
}

#: The authors' scoring normalisation (dataset README): grasp, pick_up and hold count as
#: hold; place as place_down; fill as pour. Coarser than :data:`ACTION_SYNONYMS` on purpose.
EVAL_ACTION_CLASSES: dict[str, str] = {
    "grasp": "hold",
    "pick_up": "hold",
    "hold": "hold",
    "place": "place_down",
    "fill": "pour",
}


def parse_action(value: str) -> Action:
    """Map an action string (vocabulary word or synonym, any case) to an :class:`Action`.

    Raises:
        ValueError: the word is neither in the vocabulary nor a known synonym.
    """
    key = value.strip().lower().replace(" ", "_").replace("-", "_")
    if key in ACTION_SYNONYMS:
        return ACTION_SYNONYMS[key]
    try:
        return Action(key)
    except ValueError:
        known = ", ".join(a.value for a in Action)
        raise ValueError(f"unknown action {value!r} (expected one of {known})") from None


def eval_action(value: str) -> str:
    """The action class used when scoring (see :data:`EVAL_ACTION_CLASSES`)."""
    key = value.strip().lower()
    return EVAL_ACTION_CLASSES.get(key, key)


@dataclass(frozen=True, slots=True)
class Triplet:
    """One actor-action-object statement, in the dataset's vocabulary.

    ``action`` is kept as written (``pick_up`` stays ``pick_up``) so that files round-trip;
    use :meth:`normalized` or :func:`eval_action` to compare. ``object``/``on`` are ``""``
    when absent, as in the dataset.
    """

    action: str
    object: str = ""
    on: str = ""
    robot_interaction: bool = False
    receiver: str = ""
    relation: str = "on"

    @classmethod
    def idle(cls) -> Triplet:
        return cls(action=Action.IDLE.value)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Triplet:
        """Build from one dataset entry; raises ``ValueError`` on a wrong shape."""
        if not isinstance(data, Mapping):
            raise ValueError(f"a triplet must be a JSON object, got {type(data).__name__}")
        action = data.get("action")
        if not isinstance(action, str) or not action:
            raise ValueError(f"a triplet needs a non-empty 'action' string, got {action!r}")
        robot = data.get("robot_interaction", False)
        if not isinstance(robot, bool):
            raise ValueError(f"'robot_interaction' must be true or false, got {robot!r}")
        fields: dict[str, str] = {}
        for key in ("object", "on", "in", "receiver"):
            value = data.get(key, "")
            if value is None:
                value = ""
            if not isinstance(value, str):
                raise ValueError(f"'{key}' must be a string, got {value!r}")
            fields[key] = value
        relation = "in" if fields["in"] and not fields["on"] else "on"
        return cls(
            action=action,
            object=fields["object"],
            on=fields["on"] or fields["in"],
            robot_interaction=robot,
            receiver=fields["receiver"],
            relation=relation,
        )

    def to_dict(self) -> dict[str, Any]:
        """The dataset's JSON entry (``on`` and ``receiver`` only when set)."""
        out: dict[str, Any] = {"object": self.object, "action": self.action}
        if self.on:
            out["on"] = self.on
        if self.receiver:
            out["receiver"] = self.receiver
        out["robot_interaction"] = self.robot_interaction
        return out

    @property
    def is_idle(self) -> bool:
        return eval_action(self.action) == Action.IDLE.value

    def normalized(self) -> Triplet:
        """The same statement with the action mapped to its scoring class."""
        return replace(self, action=eval_action(self.action))

    def key(self) -> tuple[str, str, str, bool]:
        """What scoring compares: (action class, object, on, robot_interaction).

        Only an ``on`` relation counts as ``on``: the dataset's definition compares the
        ``on`` field, and the authors' evaluator reads an answer's ``in`` as no ``on`` (that
        is how their published figures come out, e.g. trigger-label-gpt-5 0.556 over the 16
        scenes; reading ``in`` as ``on`` would give 0.533).
        """
        return (eval_action(self.action), self.object, self.scored_on, self.robot_interaction)

    @property
    def scored_on(self) -> str:
        """``on`` as scoring sees it: the second object of an ``on`` relation, else ``""``."""
        return self.on if self.relation == "on" else ""

    def describe(self) -> str:
        """A short human-readable form, e.g. ``place_down object_2 on object_5``."""
        parts = [self.action]
        if self.object:
            parts.append(self.object)
        if self.on:
            parts.append(f"{self.relation} {self.on}")
        if self.receiver:
            parts.append(f"to {self.receiver}")
        if self.robot_interaction:
            parts.append("(with robot)")
        return " ".join(parts)


@dataclass(frozen=True, slots=True)
class TimedTriplet:
    """A triplet stated by ``actor`` at time ``t`` (seconds since the epoch)."""

    t: float
    actor: str
    triplet: Triplet
    meta: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not math.isfinite(self.t):
            raise CarmaError(f"triplet time must be finite, got {self.t!r}")


@dataclass(frozen=True, slots=True)
class DetectorMessage:
    """One message of the action detector for one person: its label for one crop."""

    timestamp: float
    action: str
    trigger: bool
    image: Any  # numpy uint8 HxWx3 BGR person crop


@dataclass(frozen=True, slots=True)
class PersonView:
    """What the pipeline knows about one person at one frame.

    ``crop`` is the current person crop (BGR uint8). ``label``/``trigger`` are the action
    detector's output for this frame (``trigger`` is true when any message accumulated since
    the last frame carries one); ``messages`` keeps those messages for detectors and replay.
    ``keypoints`` holds pose landmarks in crop pixels where a pose model ran.
    """

    person_id: str
    timestamp: float
    crop: Any
    label: str = "idle"
    trigger: bool = False
    messages: tuple[DetectorMessage, ...] = ()
    box: tuple[float, float, float, float] | None = None
    keypoints: Any = None

    def __post_init__(self) -> None:
        shape = getattr(self.crop, "shape", None)
        if shape is None or len(shape) != 3 or shape[2] != 3:
            raise CarmaError(f"person {self.person_id} at {self.timestamp}: crop must be HxWx3, got shape {shape}")


@dataclass(frozen=True, slots=True)
class Frame:
    """One time step of a scene: every person seen, plus the full image where there is one."""

    timestamp: float
    persons: tuple[PersonView, ...]
    index: int = 0
    image: Any = None
    depth: Any = None
    source: str = ""

    def person(self, person_id: str) -> PersonView | None:
        for view in self.persons:
            if view.person_id == person_id:
                return view
        return None


class Configuration(str, Enum):
    """When the reasoner is asked and what its prompt gets (paper, end of section III)."""

    SAMPLING_PREV = "sampling-prev"
    TRIGGER_PREV = "trigger-prev"
    TRIGGER = "trigger"
    TRIGGER_LABEL_PREV = "trigger-label-prev"

    @property
    def number(self) -> int:
        """The paper's numbering, 1-4."""
        return list(Configuration).index(self) + 1

    @property
    def use_trigger(self) -> bool:
        return self is not Configuration.SAMPLING_PREV

    @property
    def use_label(self) -> bool:
        return self is Configuration.TRIGGER_LABEL_PREV

    @property
    def use_previous(self) -> bool:
        return self is not Configuration.TRIGGER

    @property
    def folder(self) -> str:
        """The dataset's folder name: ``use_label-use_trigger-use_previous_triplet``."""
        return f"{self.use_label}-{self.use_trigger}-{self.use_previous}"

    @property
    def description(self) -> str:
        return {
            Configuration.SAMPLING_PREV: "discrete sampling + previous triplet",
            Configuration.TRIGGER_PREV: "action trigger + previous triplet",
            Configuration.TRIGGER: "action trigger",
            Configuration.TRIGGER_LABEL_PREV: "action trigger + action label + previous triplet",
        }[self]

    @classmethod
    def parse(cls, value: str | int | Configuration) -> Configuration:
        """Accept a name (``trigger-prev``), a paper number (``2``) or a folder name."""
        if isinstance(value, Configuration):
            return value
        text = str(value).strip()
        for member in cls:
            if text in (member.value, str(member.number), member.folder):
                return member
        names = ", ".join(f"{m.value} ({m.number})" for m in cls)
        raise ConfigError(f"unknown configuration {value!r}; expected one of {names}")
