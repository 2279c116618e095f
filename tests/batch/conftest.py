"""Fixtures of the batch tests: a real local Ray (2 CPUs, no dashboard), shut down after the module."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

import pytest


@pytest.fixture(scope="module")
def ray_local() -> Iterator[Any]:
    """A local Ray cluster in this process; the batch engine uses it as it is (and leaves it running)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
