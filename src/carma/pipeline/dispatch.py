"""Overlapping reasoner calls within one run, with results identical to asking one at a time.

A VLM answers in a second or more; asking one prompt after the other leaves the run waiting
on the network. What a prompt depends on says how far ahead one may ask:

* configuration 3 (``trigger``) carries no previous triplet: every prompt is built from the
  frame alone, so all of them may be in flight at once;
* the other configurations carry the person's previous answer: a person's next prompt
  waits for that person's last answer, other persons' prompts do not.

The :class:`Dispatcher` takes the prompts of each frame as they come (``submit``), starts
them as soon as their dependencies allow with at most ``workers`` calls in flight, and
applies frames (the caller's ``apply``: grounding, Memory, files, journal) strictly in frame
order, each with its answers in the order the prompts were submitted, in the caller's
thread: so the written files, journal and Memory are the ones a sequential run writes,
whatever order the answers arrived in.

Asking ahead is only for reasoners whose answer depends on nothing but the prompt's content
(:attr:`carma.reasoner.base.Reasoner.order_independent`): the ``local`` reasoner keeps
state across calls and reads the run's history from the prompt's context, so it is asked
frame by frame (``look_ahead=False``), persons of one frame still concurrently.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from carma.reasoner.base import ReasonerAnswer
from carma.reasoner.prompt import Prompt
from carma.types import Triplet

#: Frames held back at most while their answers are pending (bounds the crops kept in memory).
MAX_BUFFERED_FRAMES = 512

AskFn = Callable[[Prompt], tuple[ReasonerAnswer | None, str | None]]


@dataclass
class Ask:
    """One prompt to ask: ``build(previous=…)`` makes it from the person's previous answer.

    ``done`` is the journal entry of a resumed run (the answer is known: not asked again,
    unless ``ask_again``: a stateful reasoner rebuilding its state; the journal's answer
    still counts); ``payload`` is the caller's (the person's view), handed back untouched.
    """

    person: str
    build: Callable[..., Prompt]
    done: Mapping[str, Any] | None = None
    payload: Any = None
    ask_again: bool = False


@dataclass
class Answered:
    """An :class:`Ask` with its prompt and the outcome of the call (answer or error text)."""

    ask: Ask
    prompt: Prompt
    answer: ReasonerAnswer | None = None
    error: str | None = None


@dataclass
class _Item:
    ask: Ask
    finished: bool = False
    result: Answered | None = None
    exception: BaseException | None = None


@dataclass
class _Frame:
    frame: Any
    items: list[_Item] = field(default_factory=list)


def next_previous(previous: Triplet | None, item: Answered) -> Triplet | None:
    """The person's previous triplet after ``item``: its answer, unless it gave none.

    This is the pipeline's rule (:meth:`carma.pipeline.run.Pipeline._apply` sets the
    previous triplet to every answer that is not "no change"; a failed call leaves it).
    """
    if item.ask.done is not None:
        answer = item.ask.done.get("answer")
        return Triplet.from_dict(answer) if answer else previous
    if item.error is None and item.answer is not None and item.answer.triplet is not None:
        return item.answer.triplet
    return previous


class Dispatcher:
    """Asks the prompts of a run's frames, ahead where allowed; see the module docstring.

    Args:
        ask: one reasoner call, returning ``(answer, None)`` or ``(None, error text)``.
        apply: called in the caller's thread with each complete frame and its answers, in
            frame order (grounding, Memory, files, journal).
        workers: calls in flight at most.
        look_ahead: start prompts of later frames before earlier frames are answered.
        chained: prompts carry the person's previous answer (configurations 1, 2, 4): a
            person's next prompt starts once the previous one is applied, so the journal
            always holds every answer a later request was built on (a run killed at any
            request resumes from exactly what it had asked).
    """

    def __init__(
        self,
        ask: AskFn,
        apply: Callable[[Any, list[Answered]], None],
        *,
        workers: int,
        look_ahead: bool,
        chained: bool,
    ) -> None:
        self._ask = ask
        self._apply = apply
        self.workers = max(1, workers)
        self.look_ahead = look_ahead
        self.chained = chained
        self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="carma-reasoner")
        self._cond = threading.Condition()
        self._frames: deque[_Frame] = deque()
        self._previous: dict[str, Triplet | None] = {}
        # Per person: asks waiting for that person's previous ask to be applied (chained).
        self._waiting: dict[str, deque[_Item]] = {}
        self._busy: set[str] = set()
        self._outstanding = 0
        #: Most calls that were ever in flight at once (for tests and run statistics).
        self.max_in_flight = 0
        self._in_flight = 0

    # -- the caller's side ------------------------------------------------------------
    def submit(self, frame: Any, asks: list[Ask]) -> None:
        """Queue one frame's prompts; applies the frames complete by now, oldest first."""
        entry = _Frame(frame, [_Item(a) for a in asks])
        with self._cond:
            self._frames.append(entry)
            for item in entry.items:
                self._outstanding += 1
                self._start_or_queue(item)
        if not self.look_ahead:
            self.drain()
            return
        while True:
            self._collect(block=False)
            with self._cond:
                # Back-pressure: at most ``workers`` asks outstanding, and a bounded backlog.
                if self._outstanding < self.workers and len(self._frames) <= MAX_BUFFERED_FRAMES:
                    return
                self._cond.wait_for(
                    lambda: (
                        self._head_ready()
                        or (self._outstanding < self.workers and len(self._frames) <= MAX_BUFFERED_FRAMES)
                    )
                )

    def drain(self) -> None:
        """Wait for every queued prompt and apply the remaining frames in order."""
        self._collect(block=True)

    def close(self) -> None:
        """Stop: asks not started yet are dropped, running ones are waited for."""
        with self._cond:
            self._waiting.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)

    # -- internals ----------------------------------------------------------------------
    def _head_ready(self) -> bool:
        return bool(self._frames) and all(i.finished for i in self._frames[0].items)

    def _collect(self, block: bool) -> None:
        while True:
            with self._cond:
                if not self._frames:
                    return
                if block:
                    self._cond.wait_for(self._head_ready)
                elif not self._head_ready():
                    return
                entry = self._frames.popleft()
            for item in entry.items:
                if item.exception is not None:
                    raise item.exception  # not a reasoner's answer (a bug, an endpoint down): the run stops
            self._apply(entry.frame, [i.result for i in entry.items if i.result is not None])
            if self.chained:
                with self._cond:
                    for item in entry.items:
                        self._release(item.ask.person)

    def _release(self, person: str) -> None:
        # Called with the lock held: the person's last ask is applied, the next may start.
        self._busy.discard(person)
        queue = self._waiting.get(person)
        if queue:
            self._start_or_queue(queue.popleft())

    def _start_or_queue(self, item: _Item) -> None:
        # Called with the lock held.
        person = item.ask.person
        if self.chained and person in self._busy:
            self._waiting.setdefault(person, deque()).append(item)
            return
        if self.chained:
            self._busy.add(person)
        previous = self._previous.get(person) if self.chained else None
        self._pool.submit(self._run, item, previous)

    def _run(self, item: _Item, previous: Triplet | None) -> None:
        try:
            prompt = item.ask.build(previous=previous)
            answered = Answered(item.ask, prompt)
            if item.ask.done is None or item.ask.ask_again:
                with self._cond:
                    self._in_flight += 1
                    self.max_in_flight = max(self.max_in_flight, self._in_flight)
                try:
                    answered.answer, answered.error = self._ask(prompt)
                finally:
                    with self._cond:
                        self._in_flight -= 1
            item.result = answered
        except BaseException as e:  # handed to the caller's thread by _collect
            item.exception = e
        with self._cond:
            if item.result is not None:
                person = item.ask.person
                self._previous[person] = next_previous(self._previous.get(person), item.result)
            item.finished = True
            self._outstanding -= 1
            self._cond.notify_all()


__all__ = ["Answered", "Ask", "Dispatcher", "next_previous"]
