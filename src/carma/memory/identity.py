"""Memory-backed instance ids, shared by the Person Tracker and the Object Detector.

Both components do the same three things with Memory: hand out numbered ids that continue
after the highest one Memory already holds (``person_7`` after ``person_6``, across runs),
re-identify a detection no live track claims by Memory's nearest instance, and write what
they saw (instance + observation with an optional JPEG crop). :class:`InstanceIds` does
them once; :func:`assign` is the Hungarian step both use on a cost matrix.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: A cost at or above this is "never match" in :func:`assign`.
INFEASIBLE = 1e6


def assign(cost: np.ndarray) -> list[tuple[int, int]]:
    """Rows matched to columns at the least total cost, infeasible pairs left out."""
    if cost.size == 0:
        return []
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < INFEASIBLE]


@dataclass
class Sighting:
    """One detection to record: its id, when the instance was first seen, where it is."""

    instance_id: str
    first_seen: float
    box: tuple[float, float, float, float]
    embedding: np.ndarray
    crop: np.ndarray | None = None
    position: tuple[float, float, float] | None = None


class InstanceIds:
    """Ids of one kind (``person`` or ``object``) backed by an optional Memory store.

    Args:
        memory: a :class:`~carma.memory.MemoryStore`, or ``None`` (ids in this process only).
        kind: the instance kind in Memory.
        prefix: new ids are ``f"{prefix}{n}"``.
        source: the observation source written to Memory.
        jpeg_quality: quality of the crops stored with observations.
    """

    def __init__(self, memory: Any, kind: str, prefix: str, source: str, jpeg_quality: int = 85) -> None:
        self.memory = memory
        self.kind = kind
        self.prefix = prefix
        self.source = source
        self.jpeg_quality = jpeg_quality
        self._next = 1
        self._loaded = False

    def new(self, taken: Iterable[str] = ()) -> str:
        """A fresh id: after the highest in Memory and not in ``taken``."""
        if not self._loaded:
            self._loaded = True
            if self.memory is not None:
                pattern = re.compile(rf"^{re.escape(self.prefix)}(\d+)$")
                for inst in self.memory.instances(self.kind):
                    m = pattern.match(str(inst.id))
                    if m:
                        self._next = max(self._next, int(m.group(1)) + 1)
        busy = set(taken)
        while f"{self.prefix}{self._next}" in busy:
            self._next += 1
        new = f"{self.prefix}{self._next}"
        self._next += 1
        return new

    def reidentify(
        self,
        embedding: np.ndarray,
        taken: Iterable[str],
        max_distance: float,
        position: tuple[float, float, float] | None = None,
    ) -> str | None:
        """Memory's nearest instance of this kind within ``max_distance``, unless taken."""
        if self.memory is None or float(np.linalg.norm(embedding)) == 0:
            return None
        match = self.memory.nearest_instance(
            embedding=embedding, position=position, kind=self.kind, max_distance=max_distance
        )
        found = getattr(match, "instance_id", None)
        if found is None or found in set(taken):
            return None
        return str(found)

    def record(self, t: float, sightings: Sequence[Sighting]) -> None:
        """Write the instances and one observation each (with the crop as JPEG)."""
        if self.memory is None or not sightings:
            return
        import cv2

        from carma.memory import Instance, Observation

        observations = []
        for s in sightings:
            self.memory.upsert_instance(
                Instance(s.instance_id, kind=self.kind, label=self.kind, first_seen=s.first_seen, last_seen=t)
            )
            jpeg = None
            if s.crop is not None and s.crop.size:
                ok, buf = cv2.imencode(".jpg", s.crop, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                jpeg = buf.tobytes() if ok else None
            observations.append(
                Observation(
                    s.instance_id,
                    t,
                    source=self.source,
                    box=s.box,
                    position=s.position,
                    embedding=s.embedding.astype(np.float32),
                    crop_jpeg=jpeg,
                )
            )
        self.memory.add_observations(observations)


__all__ = ["INFEASIBLE", "InstanceIds", "Sighting", "assign"]
