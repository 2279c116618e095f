"""The Action Reasoner's prompt (paper Fig. 2) as a value.

A :class:`Prompt` holds everything one reasoner call sees: the introduction, one crop per
known object captioned ``object_x`` (and ``robot_hand`` where the scene has one), the last
four person crops ``image_0..image_3`` (the last caption carrying the previous triplet
and/or the detector's label, as the configuration says) and the task description. Images
are downscaled and JPEG-encoded once, when the prompt is built; the same bytes go to every
backend, the cache key and the human-readable mosaic.
"""

from __future__ import annotations

import base64
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.types import ROBOT_HAND, Action, Configuration, Triplet

INTRODUCTION = (
    "You are the action reasoner of a robot that observes people working at a table. "
    "The following images show the object instances known in the scene, each captioned with its "
    "unique id, and then the most recent views of one person, oldest first."
)

TASK = (
    "Task: look at the last image (image_{last}) and answer four questions. "
    "(1) Which action is the person performing? One of: {actions}. "
    '(2) Which of the available objects ({objects}) does the action involve? Use "" if none. '
    "(3) If a second object is involved (for example the object is placed on or poured into it), "
    'name it and the spatial relation ("on" or "in"); otherwise use "". '
    "(4) Is the robot hand interacting with the person (true/false)? "
    "Answer with one JSON object and nothing else, for example: "
    '{{"object": "object_2", "action": "place_down", "on": "object_4", "robot_interaction": false}}'
)

ACTIONS = tuple(a.value for a in Action)

#: The JSON schema of an answer, for backends with structured output.
ANSWER_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "action": {"type": "string", "enum": list(ACTIONS)},
        "object": {"type": "string"},
        "on": {"type": "string"},
        "relation": {"type": "string", "enum": ["on", "in", ""]},
        "robot_interaction": {"type": "boolean"},
    },
    "required": ["action", "object", "on", "relation", "robot_interaction"],
    "additionalProperties": False,
}


@dataclass(frozen=True)
class PromptImage:
    """One captioned image of a prompt: JPEG bytes (downscaled) plus the source array.

    ``source`` keeps the full-resolution BGR array for reasoners that compute on pixels
    (the ``local`` backend); it takes no part in the prompt's identity or serialisation.
    """

    caption: str
    jpeg: bytes
    width: int
    height: int
    source: Any = field(default=None, repr=False, compare=False)

    def data_url(self) -> str:
        return "data:image/jpeg;base64," + base64.b64encode(self.jpeg).decode("ascii")

    def decode(self) -> np.ndarray:
        """The downscaled image as BGR uint8."""
        import cv2

        image = cv2.imdecode(np.frombuffer(self.jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise CarmaError(f"prompt image {self.caption}: JPEG does not decode")
        return image

    @property
    def array(self) -> np.ndarray:
        """Full-resolution pixels where known, else the decoded JPEG."""
        return self.source if self.source is not None else self.decode()


#: Tallest a mosaic tile may be, in tile widths (person crops are about 3).
MAX_TILE_ASPECT = 8


def encode_image(image: np.ndarray, width: int, caption: str, quality: int = 90) -> PromptImage:
    """Downscale ``image`` (BGR) to ``width`` pixels wide (never up) and JPEG-encode it."""
    import cv2

    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        raise CarmaError(f"{caption}: expected an HxWx3 image, got shape {getattr(image, 'shape', None)}")
    h, w = image.shape[:2]
    if w > width:
        scaled = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    else:
        scaled = image
    ok, buf = cv2.imencode(".jpg", scaled, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise CarmaError(f"{caption}: JPEG encoding failed")
    return PromptImage(caption, buf.tobytes(), scaled.shape[1], scaled.shape[0], source=image)


def last_caption(index: int, previous: Triplet | None, label: str | None) -> str:
    """The caption of the current image, carrying label and previous triplet (Fig. 2)."""
    text = f"image_{index}"
    parts: list[str] = []
    if label:
        parts.append(f"person currently {label}")
    if previous is not None:
        prev = previous.action if not previous.object else f"{previous.action} {previous.object}"
        if previous.on:
            prev += f" {previous.relation} {previous.on}"
        parts.append(f"previous action was {prev}")
    if parts:
        text += ": " + " and his ".join(parts)
    return text


@dataclass(frozen=True)
class Prompt:
    """One reasoner question about one person at one frame."""

    person_id: str
    timestamp: float
    configuration: Configuration
    objects: tuple[PromptImage, ...]
    person_images: tuple[PromptImage, ...]
    previous: Triplet | None = None
    label: str | None = None
    frame_index: int = 0
    #: Things computed by carma that a pixel-level reasoner may use (pose keypoints per
    #: person image, the run's history); not part of the prompt's identity.
    context: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def object_ids(self) -> tuple[str, ...]:
        return tuple(img.caption for img in self.objects if img.caption != ROBOT_HAND)

    @property
    def has_robot(self) -> bool:
        return any(img.caption == ROBOT_HAND for img in self.objects)

    @property
    def task(self) -> str:
        return TASK.format(
            last=len(self.person_images) - 1,
            actions=", ".join(ACTIONS),
            objects=", ".join(self.object_ids) or "none",
        )

    def content_key(self) -> str:
        """sha256 of everything the model sees: texts, captions and image bytes."""
        digest = hashlib.sha256()
        digest.update(INTRODUCTION.encode())
        for image in (*self.objects, *self.person_images):
            digest.update(image.caption.encode())
            digest.update(hashlib.sha256(image.jpeg).digest())
        digest.update(self.task.encode())
        return digest.hexdigest()

    def openai_messages(self) -> list[dict[str, Any]]:
        """Chat-completions messages: text and image parts interleaved, captions as text."""
        content: list[dict[str, Any]] = [{"type": "text", "text": INTRODUCTION}]
        for image in (*self.objects, *self.person_images):
            content.append({"type": "text", "text": image.caption})
            content.append({"type": "image_url", "image_url": {"url": image.data_url()}})
        content.append({"type": "text", "text": self.task})
        return [{"role": "user", "content": content}]

    def summary(self) -> dict[str, Any]:
        """What ``run.json`` records of a prompt (no image bytes)."""
        return {
            "t": self.timestamp,
            "person": self.person_id,
            "frame": self.frame_index,
            "images": len(self.objects) + len(self.person_images),
            "captions": [img.caption for img in (*self.objects, *self.person_images)],
            "key": self.content_key(),
        }

    def to_json(self) -> dict[str, Any]:
        """Serialisable form (images base64) for the cache and for inspection."""
        return {
            "person": self.person_id,
            "t": self.timestamp,
            "configuration": self.configuration.value,
            "previous": self.previous.to_dict() if self.previous else None,
            "label": self.label,
            "frame": self.frame_index,
            "images": [
                {"caption": img.caption, "jpeg": base64.b64encode(img.jpeg).decode("ascii")}
                for img in (*self.objects, *self.person_images)
            ],
            "task": self.task,
        }

    def mosaic(self, tile_width: int = 128, caption_height: int = 72) -> np.ndarray:
        """The prompt as one image for humans, laid out like the dataset's mosaics."""
        import cv2

        tiles = (*self.objects, *self.person_images)
        # Tiles are scaled to tile_width: a 20000x1 crop would make a 2.5-million-row canvas,
        # so a tile is at most MAX_TILE_ASPECT times as tall as wide (squeezed beyond that).
        tall = max(1, *(round(img.height * tile_width / max(img.width, 1)) for img in tiles))
        tile_h = min(tall, MAX_TILE_ASPECT * tile_width)
        gap = 4
        canvas = np.full((tile_h + caption_height, len(tiles) * (tile_width + gap), 3), 255, np.uint8)
        for i, img in enumerate(tiles):
            pixels = img.decode()
            h = round(pixels.shape[0] * tile_width / pixels.shape[1])
            resized = cv2.resize(pixels, (tile_width, max(1, min(h, tile_h))), interpolation=cv2.INTER_AREA)
            x = i * (tile_width + gap)
            canvas[: resized.shape[0], x : x + tile_width] = resized
            for line_no, line in enumerate(_wrap(img.caption, 20)[:4]):
                cv2.putText(
                    canvas,
                    line,
                    (x + 2, tile_h + 16 + 14 * line_no),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.38,
                    (0, 0, 0),
                    1,
                    cv2.LINE_AA,
                )
        return canvas


def _wrap(text: str, width: int) -> list[str]:
    lines: list[str] = []
    current = ""
    for word in text.split():
        if current and len(current) + 1 + len(word) > width:
            lines.append(current)
            current = word
        else:
            current = f"{current} {word}".strip()
    if current:
        lines.append(current)
    return lines


class ObjectGallery:
    """The known objects' reference crops, encoded once per run and shared by all prompts."""

    def __init__(self, objects: Sequence[tuple[str, np.ndarray]], width: int = 256) -> None:
        self.images = tuple(encode_image(image, width, caption) for caption, image in objects)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(img.caption for img in self.images if img.caption != ROBOT_HAND)


def build_prompt(
    *,
    person_id: str,
    timestamp: float,
    configuration: Configuration,
    gallery: ObjectGallery,
    person_images: Sequence[PromptImage],
    previous: Triplet | None,
    label: str | None,
    frame_index: int = 0,
    context: Mapping[str, Any] | None = None,
) -> Prompt:
    """Assemble a prompt; previous triplet and label are included as the configuration says.

    ``person_images`` are the last crops of the person, oldest first, already encoded (the
    pipeline encodes each crop once and reuses it in up to four prompts); they are re-captioned
    here so that captions always run ``image_0..image_{n-1}``.
    """
    if not person_images:
        raise CarmaError(f"prompt for {person_id} at {timestamp}: no person image")
    prev = previous if configuration.use_previous else None
    lab = label if configuration.use_label else None
    n = len(person_images)
    captioned = tuple(
        PromptImage(
            last_caption(i, prev, lab) if i == n - 1 else f"image_{i}", img.jpeg, img.width, img.height, img.source
        )
        for i, img in enumerate(person_images)
    )
    return Prompt(
        person_id=person_id,
        timestamp=timestamp,
        configuration=configuration,
        objects=gallery.images,
        person_images=captioned,
        previous=prev,
        label=lab,
        frame_index=frame_index,
        context=dict(context or {}),
    )


def prompt_json(prompt: Prompt) -> str:
    return json.dumps(prompt.to_json())
