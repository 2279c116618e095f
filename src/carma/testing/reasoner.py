"""``test`` / ``test:FILE``: a reasoner that answers from a script.

For tests and examples of code built on carma: no model, no network, no state. The script
is one of

* a sequence of answers, given out in call order (then ``default``);
* a mapping from ``(person, t)`` (``t`` rounded to 1e-4 s) or from ``t`` alone to an answer;
* a function ``prompt -> answer``;

where an answer is a :class:`~carma.types.Triplet`, a dict in the dataset's format, or
``None`` ("no change"). ``--reasoner test`` answers idle to everything; ``test:FILE``
reads a JSON list of answers, or an object mapping timestamps to answers. Every prompt it
is asked is kept in :attr:`ScriptedReasoner.prompts`.

Example::

    reasoner = ScriptedReasoner([{"action": "grasp", "object": "object_2"}])
    run_pipeline(config, reasoner=reasoner)
    assert list(reasoner.prompts[0].object_ids[:2]) == ["object_1", "object_2"]
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from carma.datasets.carma import read_json
from carma.errors import ConfigError
from carma.reasoner.base import Reasoner, ReasonerAnswer, ReasonerTraits, register_backend
from carma.reasoner.prompt import Prompt
from carma.types import Triplet

Answer = Triplet | Mapping[str, Any] | None
Script = Sequence[Answer] | Mapping[Any, Answer] | Callable[[Prompt], Answer]


def _triplet(answer: Answer) -> Triplet | None:
    if answer is None or isinstance(answer, Triplet):
        return answer
    try:
        return Triplet.from_dict(answer)
    except ValueError as e:
        raise ConfigError(f"test reasoner: bad scripted answer {answer!r}: {e}") from None


class ScriptedReasoner(Reasoner):
    """Answers from ``script`` (see the module docstring); ``default`` once it has none."""

    def __init__(self, script: Script | None = None, default: Answer = None) -> None:
        self.default = _triplet(default) if default is not None else Triplet.idle()
        self.prompts: list[Prompt] = []
        self._lock = threading.Lock()
        self._fn: Callable[[Prompt], Answer] | None = None
        self._queue: list[Triplet | None] = []
        self._table: dict[Any, Triplet | None] = {}
        if callable(script):
            self._fn = script
        elif isinstance(script, Mapping):
            self._table = {self._key(k): _triplet(v) for k, v in script.items()}
        elif script is not None:
            self._queue = [_triplet(a) for a in script]

    @staticmethod
    def _key(key: Any) -> Any:
        if isinstance(key, tuple):
            return (str(key[0]), round(float(key[1]), 4))
        return round(float(key), 4)

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        with self._lock:
            self.prompts.append(prompt)
            t = round(prompt.timestamp, 4)
            if self._fn is not None:
                triplet = _triplet(self._fn(prompt))
            elif self._table:
                triplet = self._table.get((prompt.person_id, t), self._table.get(t, self.default))
            elif self._queue:
                triplet = self._queue.pop(0)
            else:
                triplet = self.default
        raw = json.dumps(triplet.to_dict()) if triplet is not None else ""
        return ReasonerAnswer(triplet=triplet, raw=raw, images=len(prompt.objects) + len(prompt.person_images))


@register_backend("test", traits=ReasonerTraits(arg="file"))
def _factory(arg: str, options: object) -> Reasoner:
    if not arg:
        return ScriptedReasoner()
    data = read_json(Path(arg))
    if isinstance(data, list):
        return ScriptedReasoner(data)
    if isinstance(data, dict):
        try:
            return ScriptedReasoner({float(k): v for k, v in data.items()})
        except ValueError:
            raise ConfigError(f"{arg}: a test script maps timestamps to answers") from None
    raise ConfigError(f"{arg}: a test script is a JSON list of answers or an object of timestamp: answer")
