"""Multi-person test frames composed from the real scene_009 person crops.

The scene has one person; "other people" are the same recording recoloured (a gamma lift of
one colour channel turns the black jacket reddish or bluish, which MediaPipe still detects
reliably) and mirrored, each starting at a different time of the recording so their poses
differ. Frames are ``slots`` tiles of 320x300 side by side; an empty slot is flat grey.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from carma.types import Frame

TILE_W, TILE_H = 320, 300


def _lift(channel: int, gamma: float = 0.7) -> np.ndarray:
    return np.clip(255 * (np.arange(256) / 255) ** gamma, 0, 255).astype(np.uint8), channel


@dataclass(frozen=True)
class Actor:
    name: str
    start: int  # index of the first scene frame this actor shows
    channel: int | None = None  # colour channel lifted (None: original colours)
    flip: bool = False

    def tile(self, crops: list[np.ndarray], step: int) -> np.ndarray:
        import cv2

        img = cv2.resize(crops[(self.start + step) % len(crops)], (TILE_W, TILE_H))
        if self.channel is not None:
            lut, ch = _lift(self.channel)
            img = img.copy()
            img[:, :, ch] = cv2.LUT(img[:, :, ch], lut)
        if self.flip:
            img = img[:, ::-1]
        return np.ascontiguousarray(img)


ACTORS = {
    "A": Actor("A", 0),
    "B": Actor("B", 30, channel=2, flip=True),
    "C": Actor("C", 60, channel=0),
}


def compose(crops: list[np.ndarray], layout: list[str | None], step: int) -> np.ndarray:
    """One frame: ``layout[k]`` is the actor in slot ``k`` (``None``: empty)."""
    tiles = [ACTORS[name].tile(crops, step) if name else np.full((TILE_H, TILE_W, 3), 127, np.uint8) for name in layout]
    return np.hstack(tiles)


#: (number of frames, layout): two people, a third arrives, A and B swap places,
#: C leaves and comes back.
SCRIPT: list[tuple[int, list[str | None]]] = [
    (8, ["A", "B", None]),
    (8, ["A", "B", "C"]),
    (8, ["B", "A", "C"]),
    (8, ["B", "A", None]),
    (8, ["B", "A", "C"]),
]


def scripted_frames(crops: list[np.ndarray], script: list[tuple[int, list[str | None]]] = SCRIPT):
    """Yield ``(frame, truth)``: ``truth`` maps actor name to its slot's x range."""
    step = 0
    for count, layout in script:
        for _ in range(count):
            image = compose(crops, layout, step)
            truth = {name: (k * TILE_W, (k + 1) * TILE_W) for k, name in enumerate(layout) if name}
            yield Frame(timestamp=1000.0 + step / 4, persons=(), index=step, image=image, source="composite"), truth
            step += 1


def id_switches(assignments: list[dict[str, str]]) -> tuple[int, int]:
    """``(switches, conflicts)`` over per-frame ``{actor: predicted id}``.

    A switch is an actor whose id differs from the id it had the last time it was seen; a
    conflict is one id given to an actor that another actor had before (identity theft).
    """
    last: dict[str, str] = {}
    owner: dict[str, str] = {}
    switches = conflicts = 0
    for frame in assignments:
        for actor, pid in frame.items():
            if actor in last and last[actor] != pid:
                switches += 1
            if pid in owner and owner[pid] != actor:
                conflicts += 1
            owner.setdefault(pid, actor)
            last[actor] = pid
    return switches, conflicts
