"""The ``local`` reasoner on the paper's own prompts of scene_009 (the recorded mosaics):
a hand closed on an object still on the table, a carry that leaves its place full, and a
placement that ends when no hand is in view (:mod:`carma.reasoner.local_grip`,
:mod:`carma.reasoner.local_free`)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.evaluation.prompts import recorded_prompts, score_prompts, slice_mosaic
from carma.reasoner import ObjectGallery, Prompt, build_prompt, encode_image
from carma.reasoner.local import LocalReasoner
from carma.types import TimedTriplet, Triplet

pytestmark = pytest.mark.dataset


def _mosaic_prompt(
    scene_dir: Path,
    folder: str,
    t: float,
    extra: tuple[tuple[str, np.ndarray], ...] = (),
    history: tuple[TimedTriplet, ...] = (),
) -> Prompt:
    """The recorded prompt of ``folder`` at ``t`` as a first prompt (no label), with ``extra``
    reference crops and the record ``history``."""
    scene = CarmaScene.open(scene_dir, need_frames=False)
    recorded = next(p for p in recorded_prompts(scene, folder) if abs(p.t - t) < 1e-3)
    tiles = slice_mosaic(cv2.imread(str(recorded.mosaic)), str(recorded.mosaic))
    ids = scene.object_ids()
    return build_prompt(
        person_id=recorded.person,
        timestamp=recorded.t,
        configuration=Configuration.TRIGGER,
        gallery=ObjectGallery([*zip(ids, tiles[: len(ids)], strict=True), *extra]),
        person_images=[encode_image(tile, 256, "image") for tile in tiles[len(ids) :]],
        previous=None,
        label=None,
        context={"history": history},
    )


@pytest.mark.parametrize(
    ("folder", "t", "expected", "why"),
    [
        # The left hand lies on the orange on the table in the last three tiles, hiding part
        # of it: grasped before it moves (annotated "hold").
        ("True-True-True", 1742756717.0811863, Triplet("grasp", "object_4"), "closed on object_4"),
        # The same hand rests beside the orange, which shows whole (annotated idle).
        ("False-True-True", 1742756708.0477536, Triplet.idle(), "no object moves"),
    ],
)
def test_a_hand_closed_on_an_object_on_the_table_grasps_it(
    scene_dir: Path, folder: str, t: float, expected: Triplet, why: str
) -> None:
    reasoner = LocalReasoner()
    try:
        answer = reasoner.answer(_mosaic_prompt(scene_dir, folder, t))
    finally:
        reasoner.close()
    assert answer.triplet == expected, answer.evidence
    assert why in answer.evidence["reason"]


def test_a_grasp_of_another_object_supersedes_a_hold_never_seen_released(scene_dir: Path) -> None:
    """The record says the person holds a (purple) cup that is nowhere in view; the right
    hand carries the yellow apple off the table: the cup was let go unseen, the apple is
    taken (before, the cup stayed "held" at every prompt while the hands did other things)."""
    cup = np.full((117, 128, 3), 235, np.uint8)
    cup[25:95, 40:90] = (160, 40, 120)
    person = "67bc6c24b50c035c485bbf56"
    held = (TimedTriplet(t=1742756700.0, actor=person, triplet=Triplet("grasp", "object_9")),)
    prompt = _mosaic_prompt(scene_dir, "True-True-True", 1742756709.610319, (("object_9", cup),), held)
    reasoner = LocalReasoner()
    try:
        answer = reasoner.answer(prompt)
    finally:
        reasoner.close()
    assert answer.triplet == Triplet("grasp", "object_2"), answer.evidence
    assert "let go unseen" in answer.evidence["reason"]


@pytest.mark.slow  # the 22 prompts of configuration 4, in order
def test_configuration_4_of_the_papers_prompts(scene_dir: Path) -> None:
    score = score_prompts(scene_dir, "trigger-label-prev", "local")
    assert score.correct >= 16, [(r.t, r.answer, r.truth) for r in score.rows if not r.correct]
    rows = {round(r.t, 2): r for r in score.rows}
    # The hand leaves the plate on which it put the red apple: its skin moving away is no
    # carry of the apple, which still lies there.
    leaving = rows[1742756730.42]
    assert leaving.answer == Triplet("place_down", "object_1", on="object_5"), leaving.evidence
    # The person leaves the table (no hand in view): the placement is over, idle, unsure.
    gone = rows[1742756733.88]
    assert gone.answer is not None and gone.answer.is_idle, gone.evidence
    assert "placement is over" in gone.evidence["reason"]
    assert gone.confidence is not None and gone.confidence < 0.5
