"""Real prompts (``carma.reasoner.build_prompt``) from small synthetic images, for tests."""

from __future__ import annotations

import zlib

import numpy as np

from carma.config import Configuration
from carma.reasoner import ObjectGallery, Prompt, build_prompt, encode_image
from carma.types import Triplet


def synthetic_image(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A small BGR image with structure (JPEG of pure noise is big and slow)."""
    base = rng.integers(0, 256, size=(1, 1, 3), dtype=np.uint8)
    ramp = np.linspace(0, 120, w, dtype=np.float32)[None, :, None]
    image = (base.astype(np.float32) + ramp + rng.normal(0, 8, size=(h, w, 3))).clip(0, 255)
    return image.astype(np.uint8)


def make_prompt(
    person: str = "1",
    t: float = 1712345678.25,
    *,
    n_objects: int = 3,
    n_images: int = 4,
    robot: bool = False,
    seed: int | None = None,
    configuration: Configuration = Configuration.TRIGGER_LABEL_PREV,
) -> Prompt:
    """A real prompt (``build_prompt``) from synthetic images; distinct per (person, t, seed)."""
    rng = np.random.default_rng(seed if seed is not None else zlib.crc32(f"{person}@{t}".encode()))
    objects = [(f"object_{i}", synthetic_image(rng, 40, 48)) for i in range(1, n_objects + 1)]
    if robot:
        objects.append(("robot_hand", synthetic_image(rng, 40, 48)))
    gallery = ObjectGallery(objects, width=64)
    crops = [encode_image(synthetic_image(rng, 72, 40), 64, "crop") for _ in range(n_images)]
    return build_prompt(
        person_id=person,
        timestamp=t,
        configuration=configuration,
        gallery=gallery,
        person_images=crops,
        previous=Triplet("hold", "object_1"),
        label="holding",
    )
