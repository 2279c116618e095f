"""The offline ``local`` reasoner on the real scene_009: scores, robustness, grounding rules.

Runs go through the real pipeline (``carma run ... --reasoner local``) with Memory in a
temporary folder; the robustness variants change every person crop on the way in.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events, sequence_accuracy
from carma.pipeline.variants import Transform, VariantPipeline, brightness, farther, gamma, mirror
from carma.reasoner import ObjectGallery, build_prompt, encode_image, get_reasoner
from carma.reasoner.local import LocalReasoner
from carma.reasoner.prompt import Prompt
from carma.types import PersonView, TimedTriplet, Triplet

pytestmark = pytest.mark.dataset
def _run(scene_dir: Path, out: Path, detector: str = "recorded", transform: Transform | None = None,
         references: bool = False) -> list[TimedTriplet]:
    config = RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, reasoner="local", out=out,
                       detector=detector, concurrency=1)
    pipeline = VariantPipeline(config, transform, references)
    try:
        return list(pipeline.run().triplets)
    finally:
        pipeline.close()


def _f1(scene_dir: Path, pred: list[TimedTriplet]) -> float:
    return score_events(flatten_timeline(CarmaScene.open(scene_dir).timeline), pred).counts.f1


def test_factory_builds_local() -> None:
    assert isinstance(get_reasoner("local"), LocalReasoner)


@pytest.mark.slow
def test_trigger_config_beats_published_gpt4o_and_is_deterministic(scene_dir: Path, tmp_path: Path) -> None:
    first = _run(scene_dir, tmp_path / "a")
    second = _run(scene_dir, tmp_path / "b")
    assert [(r.t, r.triplet) for r in first] == [(r.t, r.triplet) for r in second]
    # Published CARMA with GPT-4o on this scene: 0.588. The best reachable here is 5/6
    # (the annotated "orange on the red apple" contradicts the images; not tuned to).
    assert _f1(scene_dir, first) >= 0.59
    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    assert sequence_accuracy(gt, first).accuracy >= 0.5
    # Every written triplet explains itself.
    for row in first:
        evidence = row.meta.get("evidence") or {}
        assert evidence.get("reason"), row


@pytest.mark.slow
def test_pose_detector_feeds_the_local_reasoner(scene_dir: Path, tmp_path: Path) -> None:
    assert _f1(scene_dir, _run(scene_dir, tmp_path / "pose", detector="pose")) >= 0.59


@pytest.mark.slow
@pytest.mark.parametrize(
    ("transform", "references", "min_f1"),
    [
        pytest.param(mirror, True, 0.59, id="mirrored crops and references"),
        pytest.param(gamma(0.6), False, 0.59, id="brighter (gamma 0.6)"),
        pytest.param(brightness(35), False, 0.59, id="brightness +35"),
        pytest.param(farther(0.7), False, 0.59, id="camera 1/0.7 farther"),
        pytest.param(gamma(1.6), False, 0.59, id="darker (gamma 1.6)"),
        pytest.param(brightness(-35), False, 0.59, id="brightness -35"),
    ],
)
def test_robust_to_mirror_lighting_and_distance(
    scene_dir: Path, tmp_path: Path, transform: Transform, references: bool, min_f1: float
) -> None:
    assert _f1(scene_dir, _run(scene_dir, tmp_path / "v", transform=transform, references=references)) >= min_f1


def _prompts(scene_dir: Path, objects: list[tuple[str, np.ndarray]], stop: float | None = None) -> Iterator[Prompt]:
    """Prompts as the pipeline builds them on the recorded triggers (config trigger)."""
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery(objects)
    images: deque = deque(maxlen=4)
    views: deque[PersonView] = deque(maxlen=4)
    for frame in scene.iter_frames():
        view = frame.persons[0]
        if stop is not None and view.timestamp > stop:
            return
        images.append(encode_image(view.crop, 256, "image"))
        views.append(view)
        if view.trigger:
            yield build_prompt(person_id=view.person_id, timestamp=frame.timestamp,
                               configuration=Configuration.TRIGGER, gallery=gallery, person_images=list(images),
                               previous=None, label=None, frame_index=frame.index,
                               context={"history": (), "views": tuple(views), "frame_index": frame.index})


@pytest.mark.slow
@pytest.mark.parametrize(
    "keep",
    [
        ("object_3", "object_5"),  # only the supports: no fruit to name
        ("object_1", "object_4"),  # the fruit the person moves last, without the plate
        ("object_2",),  # one object
    ],
)
def test_never_names_an_object_the_prompt_does_not_offer(scene_dir: Path, keep: tuple[str, ...]) -> None:
    scene = CarmaScene.open(scene_dir)
    objects = [(o.id, o.image) for o in scene.objects if o.id in keep]
    reasoner = LocalReasoner()
    for prompt in _prompts(scene_dir, objects, stop=1742756727.0):
        answer = reasoner.answer(prompt)
        assert answer.triplet is not None
        assert answer.triplet.object in ("", *keep)
        assert answer.triplet.on in ("", *keep)
        assert answer.confidence is not None and 0.0 <= answer.confidence <= 1.0
        assert answer.evidence.get("reason")


def test_world_state_held_object_stays_held_and_no_place_without_grasp(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    objects = [(o.id, o.image) for o in scene.objects]
    prompts = list(_prompts(scene_dir, objects, stop=1742756711.0))
    person = prompts[0].person_id
    # 1. The record says the person holds the yellow apple; the first prompt (hands at rest)
    # shows nothing new, so the held object stays held.
    held = (TimedTriplet(t=1742756700.0, actor=person, triplet=Triplet("grasp", "object_2")),)
    first = dataclasses.replace(prompts[0], context={**prompts[0].context, "history": held})
    answer = LocalReasoner().answer(first)
    assert answer.triplet == Triplet("grasp", "object_2")
    # 2. The apple lands on the plate at 1742756710.68, but a reasoner that never saw it
    # taken (empty record, first call) may not say "placed": nobody holds it.
    landing = next(p for p in prompts if abs(p.timestamp - 1742756710.68) < 0.05)
    answer = LocalReasoner().answer(landing)
    assert answer.triplet is not None and answer.triplet.action != "place_down"


def _gripper() -> np.ndarray:
    """A stand-in for a robot hand's reference crop: a striped grey-blue block on white."""
    patch = np.full((48, 48, 3), 235, np.uint8)
    patch[8:40, 8:40] = (160, 120, 90)
    patch[8:40:6, 8:40] = (40, 40, 40)
    return patch


@pytest.mark.parametrize(("paste", "expected"), [(True, True), (False, False)])
def test_robot_hand_next_to_the_persons_hand_sets_robot_interaction(
    scene_dir: Path, paste: bool, expected: bool
) -> None:
    from carma.perception.hands import HandDetector
    from carma.reasoner.local import _grasp_point

    scene = CarmaScene.open(scene_dir)
    frames = [ref.load() for ref in scene.frames[21:26]]  # 1742756708.56..709.61: apple taken
    detector = HandDetector()
    gripper = _gripper()
    crops, views = [], []
    for frame in frames[-4:]:
        crop = frame.persons[0].crop.copy()
        if paste:
            hand = detector.detect(crop).hand("right")
            assert hand is not None
            gx, gy = (int(v) for v in _grasp_point(hand))
            x, y = max(0, gx - 24), min(crop.shape[0] - 48, gy + 22)  # just below the hand
            crop[y : y + 48, x : x + 48] = gripper[: crop.shape[0] - y, : crop.shape[1] - x]
        crops.append(crop)
        views.append(dataclasses.replace(frame.persons[0], crop=crop))
    gallery = ObjectGallery([*((o.id, o.image) for o in scene.objects), ("robot_hand", gripper)])
    prompt = build_prompt(person_id=views[-1].person_id, timestamp=views[-1].timestamp,
                          configuration=Configuration.TRIGGER, gallery=gallery,
                          person_images=[encode_image(c, 256, "image") for c in crops], previous=None, label=None,
                          context={"history": (), "views": tuple(views)})
    answer = LocalReasoner().answer(prompt)
    assert answer.triplet is not None
    assert answer.triplet.object != "robot_hand"
    assert answer.triplet.action == "grasp" and answer.triplet.object == "object_2", answer.evidence
    assert answer.triplet.robot_interaction is expected, answer.evidence
