"""The per-endpoint VLM budget (``carma.reasoner.limits``): the book's rules on a fake clock,
the backend holding a lease per request, and a 429's Retry-After pausing every worker.

Sharing one book across processes and Ray workers is tested through ``carma batch``
(tests/batch)."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable

import pytest

from carma.errors import ConfigError
from carma.reasoner import get_reasoner
from carma.reasoner.limits import Budget, BudgetBook, Limits, current_budget, install_budget
from fakes.openai_server import MODEL, Fail, FakeOpenAIServer, Reply


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _grants(book: BudgetBook, clock: Clock, n: int, step: float = 0.0, endpoint: str = "e") -> list[bool]:
    """Ask ``n`` times, ``step`` seconds apart, never releasing."""
    out = []
    for _ in range(n):
        lease, _wait = book.try_acquire(endpoint)
        out.append(lease is not None)
        clock.now += step
    return out


@pytest.mark.parametrize(
    ("limits", "n", "step", "expected"),
    [
        (Limits(), 5, 0.0, [True] * 5),  # unlimited
        (Limits(concurrent=2), 4, 0.0, [True, True, False, False]),  # in flight capped, none released
        (Limits(rpm=3), 5, 0.0, [True, True, True, False, False]),  # 3 per minute, all at once
        (Limits(rpm=3), 5, 20.0, [True, True, True, True, True]),  # ...spread out: the 4th is 60 s after the 1st
        (Limits(rpm=3), 5, 10.0, [True, True, True, False, False]),  # ...at 30, 40 s: the window still holds 3
        (Limits(rpm=2, concurrent=5), 3, 0.0, [True, True, False]),  # the tighter limit wins
    ],
)
def test_book_grants(limits: Limits, n: int, step: float, expected: list[bool]) -> None:
    clock = Clock()
    book = BudgetBook(limits, clock=clock)
    assert _grants(book, clock, n, step) == expected


def test_release_frees_a_slot_and_endpoints_are_separate() -> None:
    clock = Clock()
    book = BudgetBook(Limits(concurrent=1), clock=clock)
    lease, _ = book.try_acquire("a")
    assert lease is not None
    assert book.try_acquire("a") == (None, pytest.approx(0.05))  # taken: poll again soon
    assert book.try_acquire("b")[0] is not None  # another endpoint has its own budget
    book.release("a", lease)
    assert book.try_acquire("a")[0] is not None
    assert book.stats()["a"] == {"granted": 2, "max_in_flight": 1, "pauses": 0}


def test_rpm_wait_is_until_the_oldest_grant_leaves_the_window() -> None:
    clock = Clock()
    book = BudgetBook(Limits(rpm=1), clock=clock)
    assert book.try_acquire("e")[0] is not None
    clock.now += 15
    lease, wait = book.try_acquire("e")
    assert lease is None and wait == pytest.approx(45.0)


def test_pause_stops_every_request_until_it_ends() -> None:
    clock = Clock()
    book = BudgetBook(Limits(), clock=clock)
    book.pause("e", 3.0)
    book.pause("e", 1.0)  # a shorter pause does not cut a longer one
    assert book.try_acquire("e") == (None, pytest.approx(3.0))
    clock.now += 3.0
    assert book.try_acquire("e")[0] is not None
    assert book.stats()["e"]["pauses"] == 1


def test_a_lease_never_released_expires() -> None:
    clock = Clock()
    book = BudgetBook(Limits(concurrent=1), clock=clock, lease_ttl_s=30)
    assert book.try_acquire("e")[0] is not None  # its worker dies holding it
    assert book.try_acquire("e")[0] is None
    clock.now += 31
    assert book.try_acquire("e")[0] is not None


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"rpm": 0}, "requests per minute must be > 0"),
        ({"rpm": -5}, "requests per minute must be > 0"),
        ({"concurrent": 0}, "concurrent requests must be >= 1"),
    ],
)
def test_bad_limits(kwargs: dict[str, float], error: str) -> None:
    with pytest.raises(ConfigError, match=error):
        Limits(**kwargs)  # type: ignore[arg-type]


def test_budget_client_waits_for_a_lease() -> None:
    clock = Clock()
    book = BudgetBook(Limits(concurrent=1), clock=clock)
    held, _ = book.try_acquire("e")
    assert held is not None
    slept: list[float] = []

    def sleep(seconds: float) -> None:
        slept.append(seconds)
        if len(slept) == 3:
            book.release("e", held)  # another worker finishes

    with Budget(book, sleep=sleep).slot("e") as waited:
        assert waited == pytest.approx(3 * 0.05)
        assert book.try_acquire("e")[0] is None  # this slot holds the only lease
    assert book.try_acquire("e")[0] is not None  # released on exit


def _answer() -> str:
    return json.dumps({"action": "hold", "object": "object_1", "on": "", "relation": "", "robot_interaction": False})


def test_backend_requests_hold_a_lease_and_429_pauses_the_endpoint(prompt_factory: Callable[..., object]) -> None:
    clock = Clock()
    book = BudgetBook(Limits(concurrent=1), clock=clock)
    seen_by_others: list[tuple[str | None, float]] = []

    def sleep(seconds: float) -> None:
        # While this worker honours Retry-After, another worker asks for a lease.
        seen_by_others.append(book.try_acquire(backend.endpoint))  # type: ignore[attr-defined]
        clock.now += seconds

    with FakeOpenAIServer(expected_model=MODEL) as server:
        server.script(Fail(429, headers={"Retry-After": "30"}), Reply(_answer()))
        backend = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, budget=Budget(book), sleep=sleep)
        answer = backend.answer(prompt_factory())  # type: ignore[arg-type]
    assert answer.triplet is not None and answer.triplet.object == "object_1"
    assert seen_by_others == [(None, pytest.approx(30.0))]  # the whole endpoint waited, not just this thread
    assert book.stats()[backend.endpoint] == {"granted": 2, "max_in_flight": 1, "pauses": 1}  # type: ignore[attr-defined]


def test_threads_of_one_backend_share_the_concurrent_budget(prompt_factory: Callable[..., object]) -> None:
    book = BudgetBook(Limits(concurrent=2))
    with FakeOpenAIServer(expected_model=MODEL, delay_s=0.1) as server:
        server.default = lambda request: Reply(_answer())
        backend = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, budget=Budget(book))
        threads = [
            threading.Thread(target=backend.answer, args=(prompt_factory(seed=i),))  # type: ignore[attr-defined]
            for i in range(6)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(server.requests) == 6
        assert server.max_in_flight == 2


def test_installed_budget_is_used_by_backends_built_afterwards(prompt_factory: Callable[..., object]) -> None:
    book = BudgetBook(Limits(rpm=100))
    install_budget(Budget(book))
    try:
        assert current_budget() is not None
        with FakeOpenAIServer(expected_model=MODEL) as server:
            server.default = lambda request: Reply(_answer())
            backend = get_reasoner(f"openai:{MODEL}", base_url=server.base_url)
            backend.answer(prompt_factory())  # type: ignore[arg-type]
    finally:
        install_budget(None)
    assert book.stats()[backend.endpoint]["granted"] == 1  # type: ignore[attr-defined]
