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
from carma.reasoner import ObjectGallery, build_prompt, encode_image, get_reasoner
from carma.reasoner.local import LocalReasoner
from carma.reasoner.prompt import Prompt
from carma.testing.variants import VARIANTS, Variant, variant_pipeline, variant_prompts
from carma.types import PersonView, TimedTriplet, Triplet
from runs import LocalRun

pytestmark = pytest.mark.dataset


def _run(scene_dir: Path, out: Path, detector: str = "recorded", variant: Variant | None = None) -> list[TimedTriplet]:
    config = RunConfig(
        scene=scene_dir,
        configuration=Configuration.TRIGGER,
        reasoner="local",
        out=out,
        detector=detector,
        concurrency=1,
        save_prompts=False,  # the triplets are what is scored; mosaics only cost time here
    )
    pipeline = variant_pipeline(config, variant)
    try:
        return list(pipeline.run().triplets)
    finally:
        pipeline.close()


def _f1(scene_dir: Path, pred: list[TimedTriplet]) -> float:
    return score_events(flatten_timeline(CarmaScene.open(scene_dir).timeline), pred).counts.f1


@pytest.fixture(scope="module")
def original_f1(scene_dir: Path, local_demo_run: LocalRun) -> float:
    return _f1(scene_dir, list(local_demo_run.triplets))


def test_factory_builds_local() -> None:
    assert isinstance(get_reasoner("local"), LocalReasoner)


def test_trigger_config_beats_published_gpt4o(scene_dir: Path, local_demo_run: LocalRun) -> None:
    """The default tier's one whole-scene local run (shared with the view tests), scored."""
    triplets = list(local_demo_run.triplets)
    # Published CARMA with GPT-4o on this scene: 0.588. The best reachable here is 5/6
    # (the annotated "orange on the red apple" contradicts the images; not tuned to).
    assert _f1(scene_dir, triplets) >= 0.80
    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    assert sequence_accuracy(gt, triplets).accuracy >= 0.5
    assert all((row.meta.get("evidence") or {}).get("reason") for row in triplets)  # each explains itself


@pytest.mark.slow
def test_trigger_config_beats_published_gpt4o_and_is_deterministic(
    scene_dir: Path, tmp_path: Path, original_f1: float
) -> None:
    first = _run(scene_dir, tmp_path / "a")
    second = _run(scene_dir, tmp_path / "b")
    assert [(r.t, r.triplet) for r in first] == [(r.t, r.triplet) for r in second]
    # Published CARMA with GPT-4o on this scene: 0.588. The best reachable here is 5/6
    # (the annotated "orange on the red apple" contradicts the images; not tuned to).
    assert _f1(scene_dir, first) == original_f1 >= 0.80
    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    assert sequence_accuracy(gt, first).accuracy >= 0.5
    # Every written triplet explains itself.
    for row in first:
        evidence = row.meta.get("evidence") or {}
        assert evidence.get("reason"), row


@pytest.mark.slow
def test_pose_detector_feeds_the_local_reasoner(scene_dir: Path, tmp_path: Path) -> None:
    assert _f1(scene_dir, _run(scene_dir, tmp_path / "pose", detector="pose")) >= 0.80


#: Variants under which the reasoner is known to lose more than 0.1 of F1 (measured, see
#: benchmarks/results/local.md); strict, so a fix shows up as an unexpected pass.
KNOWN_WEAK: dict[str, str] = {
    # F1 as measured; the cause where it was looked into, else what the answers show.
    "shifted up 0.3": "0.000: head out of the crop; no event found",
    "turned 30 + 2x farther + jpeg 25": "0.250: 1 of 6 events found",
    "second arm from the right": "0.667: the composed hand's skin beside the person's left hand read as the "
    "orange carried (726.15 s), which superseded the dark red apple's hold before its placement (0.769 before the "
    "crops' gamma was read off the room behind the person)",
    "jacket like object 1 + seen from above": "0.600: the dark red apple's pick-up and placement missed (before "
    "one shoulder width per window, its place read as emptied under the hand, then the placement on the plate as "
    "on the table: 0.667); the other four events as in the unchanged scene",
}


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_WEAK[n], strict=True)) if n in KNOWN_WEAK else n
        for n in VARIANTS
        if n != "original"
    ],
)
def test_robust_to_other_cameras_and_rooms(scene_dir: Path, tmp_path: Path, original_f1: float, name: str) -> None:
    """The same recording as another camera or room would give it: within 0.1 of the F1."""
    assert _f1(scene_dir, _run(scene_dir, tmp_path / "v", variant=VARIANTS[name])) >= original_f1 - 0.1


#: The paper's own prompts (configuration 4's recorded mosaics, 128 px tiles) with their
#: person tiles changed as another person, room or camera would show them
#: (:func:`carma.testing.variants.variant_prompts`): each within 2 of the unchanged prompts'
#: count (0.1 of 22).
PROMPT_VARIANTS = (
    "jacket like object 1 over a black shirt",
    "clothing like object 1",
    "turned 30",
    "seen from above",
    "jacket like object 1 + seen from above",
)

#: Prompt variants known to lose more (measured; strict, so a fix shows up as an unexpected
#: pass). Each recorded mosaic carries its own JPEG copy of the reference tiles: the measurer
#: keeps the persons' clothes and rolls across them, but learns the objects' sizes afresh, so
#: colour alone reads clothes as the object held.
KNOWN_WEAK_PROMPTS: dict[str, str] = {
    "seen from above": "13 of 22 (unchanged: 16): the orange's grip and hold by the left hand missed "
    "(717-719 s: its colour read as the dark red apple's in the squeezed tiles)",
    "jacket like object 1 + seen from above": "9 of 22 (unchanged: 16): the orange's pick-up by the left hand "
    "missed (717-719 s: held still above the table where its resting place was never seen away from that hand), "
    "the dark red apple's placement on the plate read as let go at table height",
}


@pytest.fixture(scope="module")
def original_prompts(scene_dir: Path) -> int:
    return variant_prompts(scene_dir, 4, "local").correct


@pytest.mark.slow
@pytest.mark.xdist_group("prompt_variants")
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_WEAK_PROMPTS[n], strict=True))
        if n in KNOWN_WEAK_PROMPTS
        else n
        for n in PROMPT_VARIANTS
    ],
)
def test_the_papers_prompts_as_another_room_shows_them(scene_dir: Path, original_prompts: int, name: str) -> None:
    assert original_prompts >= 11  # published GPT-4o: 11
    assert variant_prompts(scene_dir, 4, "local", VARIANTS[name]).correct >= original_prompts - 2


@pytest.mark.slow
@pytest.mark.xdist_group("prompt_variants")
def test_a_camera_looking_down_on_the_table_is_learnt_from_the_prompts(scene_dir: Path) -> None:
    """Seen from above, the table begins closer below the shoulders: with every depth taken
    as seen, hands at the table read as lifted in front of the body and no placement reached
    table height (3 of 22); the person's depth factor, learnt from where the table begins in
    their tiles, brings the depths back (7; 9 when a prompt's first crop kept the view of
    before it was learnt, two of them right by a hand read as carrying the orange); and one
    shoulder width for the window's crops, where the pose's width of the squeezed body
    jitters by 16 % from crop to crop, keeps a still hand still and a lift a lift (13)."""
    assert variant_prompts(scene_dir, 4, "local", VARIANTS["seen from above"]).correct >= 13


@pytest.mark.slow
@pytest.mark.xdist_group("prompt_variants")
def test_clothes_of_the_apples_colour_do_not_hide_where_it_is_put(scene_dir: Path) -> None:
    """Clothes of the dark red apple's colour: the apple is read in the hand from the orange's
    pick-up on (the clothes behind the hand keep its colour there). Its placement on the plate
    is read where it is put down: the crops' gamma is read off the room behind the person,
    not their clothes (before: no support read, the apple "held" until it lay still at table
    height, then idle; 11 of 22)."""
    score = variant_prompts(scene_dir, 4, "local", VARIANTS["clothing like object 1"])
    rows = sorted((r for r in score.rows if r.person.endswith("bf56")), key=lambda r: r.t)
    placed = [
        r for r in rows if r.answer is not None and r.answer.action == "place_down" and r.answer.object == "object_1"
    ]
    assert placed and placed[0].answer is not None and placed[0].answer.on == "object_5", [
        (r.t, r.answer) for r in rows
    ]
    assert score.correct >= 14


@pytest.mark.slow
@pytest.mark.xdist_group("prompt_variants")
def test_a_hand_on_what_it_let_go_at_table_height_does_not_take_it_again(scene_dir: Path) -> None:
    """A jacket of the dark red apple's colour, seen from above: the apple, carried to the
    plate, is let go at rest at table height (no support read). The hand on it, and leaving
    it with the sleeve's colour behind, took it again at the next prompts ("held" to the last
    prompt, the held-out recording's symptom); what the person put down last is not gripped,
    and the place it lies still shows it whatever they wear."""
    from carma.reasoner.local_holding import TABLE_REST_S

    score = variant_prompts(scene_dir, 4, "local", VARIANTS["jacket like object 1 + seen from above"])
    rows = sorted((r for r in score.rows if r.person.endswith("bf56")), key=lambda r: r.t)
    rested = [r for r in rows if "at rest at table height" in str(r.evidence.get("reason", ""))]
    assert rested, [(r.t, r.evidence.get("reason")) for r in rows]
    # Lifted, then still at table height over prompts spanning TABLE_REST_S: no longer held,
    # idle with low confidence (where it went is not known).
    first = rested[0]
    assert first.answer is not None and first.answer.is_idle
    assert first.confidence is not None and first.confidence < 0.5
    assert float(str(first.evidence["reason"]).split(" for ")[1].split(" s")[0]) >= TABLE_REST_S
    after = [r for r in rows if r.t > first.t]
    assert after and all(r.answer is not None and r.answer.is_idle for r in after), [
        (r.t, r.answer, r.evidence.get("reason")) for r in after
    ]
    # The yellow apple put down on the plate beside the orange: the orange, seen lying across the
    # table, is not what it stands on (before: "on object_4", the sleeve's colour in the ring).
    placed = next(r for r in rows if r.answer is not None and r.answer.action == "place_down")
    assert (placed.answer.object, placed.answer.on) == ("object_2", "object_5"), placed.evidence
    assert "object_4" in placed.evidence.get("supports_elsewhere", []), placed.evidence
    # ... nor, the hand leaving it with the sleeve's colour, carried: it lies across the table,
    # matching better there than at the hand (before: "grasp object_4" for the next 3 s).
    repeats = [r for r in rows if placed.t < r.t < placed.t + 3.5]
    assert repeats and all(r.answer == placed.answer for r in repeats), [(r.t, r.answer) for r in repeats]
    assert score.correct >= 9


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
            yield build_prompt(
                person_id=view.person_id,
                timestamp=frame.timestamp,
                configuration=Configuration.TRIGGER,
                gallery=gallery,
                person_images=list(images),
                previous=None,
                label=None,
                frame_index=frame.index,
                context={"history": (), "views": tuple(views), "frame_index": frame.index},
            )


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
    from carma.perception.crops import grasp_point
    from carma.perception.hands import HandDetector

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
            gx, gy = (int(v) for v in grasp_point(hand))
            x, y = max(0, gx - 24), min(crop.shape[0] - 48, gy + 22)  # just below the hand
            crop[y : y + 48, x : x + 48] = gripper[: crop.shape[0] - y, : crop.shape[1] - x]
        crops.append(crop)
        views.append(dataclasses.replace(frame.persons[0], crop=crop))
    gallery = ObjectGallery([*((o.id, o.image) for o in scene.objects), ("robot_hand", gripper)])
    prompt = build_prompt(
        person_id=views[-1].person_id,
        timestamp=views[-1].timestamp,
        configuration=Configuration.TRIGGER,
        gallery=gallery,
        person_images=[encode_image(c, 256, "image") for c in crops],
        previous=None,
        label=None,
        context={"history": (), "views": tuple(views)},
    )
    answer = LocalReasoner().answer(prompt)
    assert answer.triplet is not None
    assert answer.triplet.object != "robot_hand"
    assert answer.triplet.action == "grasp" and answer.triplet.object == "object_2", answer.evidence
    assert answer.triplet.robot_interaction is expected, answer.evidence


@pytest.mark.slow  # a whole scene of MediaPipe work
def test_a_held_object_not_seen_for_a_while_is_let_go(scene_dir: Path) -> None:
    """The record says the person holds a (purple) cup that is nowhere in view and the hands
    are empty: belief decays instead of freezing the person for good."""
    scene = CarmaScene.open(scene_dir)
    cup = np.full((80, 80, 3), 235, np.uint8)
    cup[15:65, 20:60] = (160, 40, 120)
    objects = [*((o.id, o.image) for o in scene.objects), ("object_9", cup)]
    window = [p for p in _prompts(scene_dir, objects, stop=1742756724.0) if p.timestamp >= 1742756711.5]
    assert window[-1].timestamp - window[0].timestamp > 3.5
    person = window[0].person_id
    held = (TimedTriplet(t=1742756711.0, actor=person, triplet=Triplet("grasp", "object_9")),)
    reasoner = LocalReasoner()
    answers = [reasoner.answer(dataclasses.replace(p, context={**p.context, "history": held})) for p in window]
    assert answers[0].triplet == Triplet("grasp", "object_9")  # too early to doubt the record
    let_go = next(i for i, a in enumerate(answers) if "no longer held" in a.evidence.get("reason", ""))
    assert window[let_go].timestamp - window[0].timestamp >= 3.0
    assert answers[let_go].triplet is not None and answers[let_go].triplet.is_idle
    assert answers[let_go].confidence is not None and answers[let_go].confidence < 0.5
    assert all(a.triplet is not None and a.triplet.object != "object_9" for a in answers[let_go:])


def test_a_crop_whose_pose_has_another_size_is_measured_as_showing_nothing() -> None:
    """Shoulders 110 px wide in three crops and 28 px in one, a quarter second apart: the
    odd pose is a failed detection, not the person shrinking."""
    from carma.perception.crops import CropMeasurement, HandContent
    from carma.perception.hands import HandObservation
    from carma.reasoner.local_state import consistent_poses

    def measured(person_px: float) -> CropMeasurement:
        resample = 120.0 / person_px
        hands = HandObservation(image_size=(200, 200), scale=120.0, shoulders=(100.0, 50.0), found=True)
        content = HandContent("right", (90.0, 150.0), {"object_2": 1.0}, 0.9)
        empty = np.zeros((200, 200, 3), np.uint8)
        return CropMeasurement(hands, (content,), {}, empty, empty, resample=resample)

    window = [measured(v) for v in (110.0, 108.0, 28.0, 112.0)]
    kept = consistent_poses(window)
    assert [bool(a.contents) for a in kept] == [True, True, False, True]
    assert consistent_poses(window[:2]) == window[:2]  # too few crops to judge
    # A window of phantoms that agree with each other (the person leaving, the pose guessing
    # small bodies) is told by the person's own size over their crops so far.
    phantoms = [measured(v) for v in (30.0, 33.0, 44.0, 36.0)]
    assert all(a.contents for a in consistent_poses(phantoms))
    assert not any(a.contents for a in consistent_poses(phantoms, typical=110.0))
    assert [bool(a.contents) for a in consistent_poses(window, typical=110.0)] == [True, True, False, True]
    assert [bool(a.contents) for a in consistent_poses(window[:2], typical=40.0)] == [False, False]
