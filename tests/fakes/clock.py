"""Injectable time for tests: record the waits instead of sleeping them."""

from __future__ import annotations


class Sleeps(list[float]):
    """A ``sleep`` that appends the requested seconds and returns at once."""

    def __call__(self, seconds: float) -> None:
        self.append(seconds)
