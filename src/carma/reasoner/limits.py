"""A VLM endpoint's budget shared by every worker: requests per minute, requests in flight,
and a pause for everyone when the server answers 429 with ``Retry-After``.

A provider's limits are per key and endpoint, not per process: eight workers of a batch that
each keep under the limit together exceed it eightfold. So the budget's state lives in one
place, a :class:`BudgetBook` (one entry per endpoint), and every request asks it for a
lease first (:meth:`Budget.slot`). The book is a plain object: in-process for one run, served
by a ``multiprocessing`` manager for a batch of local processes, or inside a Ray actor for a
batch on a cluster (:mod:`carma.batch`); the client side only calls its three methods.

Example::

    from carma.reasoner.limits import Budget, BudgetBook, Limits, install_budget
    install_budget(Budget(BudgetBook(Limits(rpm=60, concurrent=4))))
    # every openai:/gemini: backend built from now on in this process asks it before a request

Leases expire (``lease_ttl_s``) so a worker that died holding one does not shrink the
budget for good. Waiting for a lease does not count against a request's retry budget.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from carma.errors import ConfigError

logger = logging.getLogger(__name__)

#: The window of a requests-per-minute limit.
WINDOW_S = 60.0
#: How often a worker asks again while the concurrent requests are all taken.
POLL_S = 0.05


@dataclass(frozen=True)
class Limits:
    """One endpoint's limits; ``None`` is unlimited."""

    rpm: float | None = None
    concurrent: int | None = None

    def __post_init__(self) -> None:
        if self.rpm is not None and not self.rpm > 0:
            raise ConfigError(f"requests per minute must be > 0, got {self.rpm}")
        if self.concurrent is not None and self.concurrent < 1:
            raise ConfigError(f"concurrent requests must be >= 1, got {self.concurrent}")

    @property
    def unlimited(self) -> bool:
        return self.rpm is None and self.concurrent is None


@dataclass
class _Endpoint:
    leases: dict[str, float] = field(default_factory=dict)  # lease id -> expiry
    starts: deque[float] = field(default_factory=deque)  # grant times within the window
    paused_until: float = 0.0
    granted: int = 0
    max_in_flight: int = 0
    pauses: int = 0


class BudgetBook:
    """The shared state: per endpoint, the leases in flight, the recent grants and a pause.

    Thread-safe. Every method is quick and never blocks, so the book can be served by a
    manager process or a Ray actor; the waiting happens in the workers (:class:`Budget`).
    """

    def __init__(
        self, limits: Limits, *, lease_ttl_s: float = 600.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.limits = limits
        self.lease_ttl_s = lease_ttl_s
        self._clock = clock
        self._lock = threading.Lock()
        self._endpoints: dict[str, _Endpoint] = {}
        self._ids = itertools.count(1)

    def try_acquire(self, endpoint: str) -> tuple[str | None, float]:
        """A lease id, or ``None`` and the seconds to wait before asking again."""
        with self._lock:
            now = self._clock()
            e = self._endpoints.setdefault(endpoint, _Endpoint())
            for lease, expiry in list(e.leases.items()):
                if expiry <= now:
                    logger.warning("budget %s: lease %s expired unreleased (a worker died?)", endpoint, lease)
                    del e.leases[lease]
            while e.starts and e.starts[0] <= now - WINDOW_S:
                e.starts.popleft()
            if e.paused_until > now:
                return None, e.paused_until - now
            if self.limits.concurrent is not None and len(e.leases) >= self.limits.concurrent:
                return None, POLL_S
            if self.limits.rpm is not None and len(e.starts) >= self.limits.rpm:
                return None, max(POLL_S, e.starts[0] + WINDOW_S - now)
            lease = f"{endpoint}#{next(self._ids)}"
            e.leases[lease] = now + self.lease_ttl_s
            e.starts.append(now)
            e.granted += 1
            e.max_in_flight = max(e.max_in_flight, len(e.leases))
            return lease, 0.0

    def release(self, endpoint: str, lease: str) -> None:
        with self._lock:
            e = self._endpoints.get(endpoint)
            if e is not None:
                e.leases.pop(lease, None)

    def pause(self, endpoint: str, seconds: float) -> None:
        """No new request to ``endpoint`` for ``seconds`` (a 429's ``Retry-After``), for every worker."""
        with self._lock:
            e = self._endpoints.setdefault(endpoint, _Endpoint())
            until = self._clock() + max(0.0, seconds)
            if until > e.paused_until:
                e.paused_until = until
                e.pauses += 1

    def stats(self) -> dict[str, dict[str, Any]]:
        """Per endpoint: requests granted, most in flight at once, pauses."""
        with self._lock:
            return {
                name: {"granted": e.granted, "max_in_flight": e.max_in_flight, "pauses": e.pauses}
                for name, e in self._endpoints.items()
            }


class Budget:
    """The workers' side: waits for a lease of the (possibly remote) ``book``.

    ``book`` is anything with :class:`BudgetBook`'s ``try_acquire``/``release``/``pause``:
    the book itself, a manager proxy of it, or an adapter to a Ray actor.
    """

    def __init__(self, book: Any, *, sleep: Callable[[float], None] = time.sleep, max_sleep_s: float = 1.0) -> None:
        self.book = book
        self._sleep = sleep
        self.max_sleep_s = max_sleep_s

    @contextlib.contextmanager
    def slot(self, endpoint: str) -> Iterator[float]:
        """Hold one request's lease for ``endpoint``; yields the seconds waited for it."""
        waited = 0.0
        while True:
            lease, wait = self.book.try_acquire(endpoint)
            if lease is not None:
                break
            # Short sleeps: a lease freed or a pause shortened is seen soon.
            step = min(wait, self.max_sleep_s)
            self._sleep(step)
            waited += step
        try:
            yield waited
        finally:
            self.book.release(endpoint, lease)

    def pause(self, endpoint: str, seconds: float) -> None:
        self.book.pause(endpoint, seconds)


#: The budget of this process (a batch worker installs the batch's at start-up).
_installed: list[Budget] = []


def install_budget(budget: Budget | None) -> None:
    """Make ``budget`` the one every VLM backend built in this process uses (``None``: none)."""
    _installed[:] = [budget] if budget is not None else []


def current_budget() -> Budget | None:
    return _installed[0] if _installed else None


__all__ = ["Budget", "BudgetBook", "Limits", "current_budget", "install_budget"]
