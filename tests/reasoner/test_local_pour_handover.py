"""Pour and handover by the ``local`` reasoner, on frames composed from real scene_009 crops.

scene_009 has one person and no pouring, so the evidence is composed: a cup (a shaded green
cylinder, an elongated object whose tilt can be measured) pasted into the person's real hand,
the scene's real bowl crop pasted on the table below it; a second person made of the
recording mirrored, with the real yellow apple cut from the first person's hand pasted into
theirs. The poses, the table, the light and the other objects are the recording's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.perception.crops import grasp_point
from carma.perception.hands import HandDetector
from carma.reasoner import ObjectGallery, build_prompt, encode_image
from carma.reasoner.local import LocalReasoner
from carma.reasoner.prompt import Prompt
from carma.types import PersonView, TimedTriplet, Triplet

pytestmark = pytest.mark.dataset

#: scene_009 frames 24..27 (1742756709.3-710.2): the yellow apple (object_2) carried in the
#: right hand above the table.
CARRY = slice(24, 28)
#: Frames 8..11: the person idle, hands resting.
IDLE = slice(12, 16)
TABLE_WHITE = 235


def _cup() -> np.ndarray:
    """Reference crop of a cup: a green cylinder lit from one side, on white."""
    import cv2

    ref = np.full((200, 200, 3), TABLE_WHITE, np.uint8)
    x = np.linspace(-1.0, 1.0, 70)
    hsv = np.zeros((170, 70, 3), np.uint8)
    hsv[..., 0] = (58 + 10 * x)[None, :].astype(np.uint8)
    hsv[..., 1] = 190
    hsv[..., 2] = (120 + 100 * np.sqrt(1.0 - 0.8 * x**2))[None, :].astype(np.uint8)
    ref[15:185, 65:135] = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    return ref


def _paste(crop: np.ndarray, patch: np.ndarray, centre: Sequence[float], angle: float, scale: float) -> np.ndarray:
    """``patch`` scaled, turned by ``angle`` degrees and pasted centred at ``centre``; its
    near-white background is left out."""
    import cv2

    h, w = patch.shape[:2]
    small = cv2.resize(patch, (max(2, int(w * scale)), max(2, int(h * scale))), interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    side = int(np.hypot(sh, sw)) + 2
    m = cv2.getRotationMatrix2D((sw / 2, sh / 2), angle, 1.0)
    m[0, 2] += side / 2 - sw / 2
    m[1, 2] += side / 2 - sh / 2
    turned = cv2.warpAffine(small, m, (side, side), borderValue=(TABLE_WHITE,) * 3)
    inside = cv2.warpAffine(np.full((sh, sw), 255, np.uint8), m, (side, side)) > 0
    keep = inside & (np.abs(turned.astype(int) - TABLE_WHITE).sum(axis=2) > 30)
    out = crop.copy()
    x0, y0 = int(centre[0] - side / 2), int(centre[1] - side / 2)
    ys, xs = np.nonzero(keep)
    ok = (ys + y0 >= 0) & (ys + y0 < out.shape[0]) & (xs + x0 >= 0) & (xs + x0 < out.shape[1])
    out[ys[ok] + y0, xs[ok] + x0] = turned[ys[ok], xs[ok]]
    return out


def _prompt(gallery: ObjectGallery, views: Sequence[PersonView], t: float, history: tuple[TimedTriplet, ...]) -> Prompt:
    return build_prompt(
        person_id=views[-1].person_id,
        timestamp=t,
        configuration=Configuration.TRIGGER,
        gallery=gallery,
        person_images=[encode_image(v.crop, 256, "image") for v in views],
        previous=None,
        label=None,
        context={"history": history, "views": tuple(views)},
    )


def _pour_views(scene: CarmaScene, tilt: float) -> list[PersonView]:
    """The carry frames with the cup in the right hand (upright in the first two, turned by
    ``tilt`` in the last two) and the bowl below it."""
    detector = HandDetector()
    bowl = next(o.image for o in scene.objects if o.id == "object_3")
    views = []
    for k, ref in enumerate(scene.frames[CARRY]):
        view = ref.load().persons[0]
        crop = view.crop.copy()
        obs = detector.detect(crop)
        hand = obs.hand("right")
        assert hand is not None
        g = grasp_point(hand)
        crop = _paste(crop, bowl, (g[0] + 0.2 * obs.scale, g[1] + 0.6 * obs.scale), 0.0, 0.33)
        hand = detector.detect(crop).hand("right")
        assert hand is not None
        crop = _paste(crop, _cup(), grasp_point(hand), tilt if k >= 2 else 0.0, 0.45)
        views.append(dataclasses.replace(view, crop=crop))
    return views


@pytest.mark.parametrize(
    ("tilt", "expected"),
    [
        (100.0, Triplet("pour", "object_9", on="object_3")),  # turned over the bowl: pouring
        (0.0, None),  # held upright over the bowl: no pour
    ],
)
def test_a_held_cup_tilted_over_the_bowl_is_poured_into_it(
    scene_dir: Path, tilt: float, expected: Triplet | None
) -> None:
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery([*((o.id, o.image) for o in scene.objects), ("object_9", _cup())])
    views = _pour_views(scene, tilt)
    person = views[0].person_id
    held = (TimedTriplet(t=views[0].timestamp - 5.0, actor=person, triplet=Triplet("grasp", "object_9")),)
    answer = LocalReasoner().answer(_prompt(gallery, views, views[-1].timestamp, held))
    assert answer.triplet is not None
    if expected is None:
        assert answer.triplet.action != "pour", answer.evidence
    else:
        assert answer.triplet == expected, answer.evidence
        assert answer.evidence["tilt_deg"] >= 50.0
        assert answer.confidence is not None and answer.confidence <= 0.7


def test_a_round_fruit_is_never_poured(scene_dir: Path) -> None:
    """The real yellow apple carried (and turned: an apple has no measurable orientation)
    over the real bowl is never a pour."""
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery([(o.id, o.image) for o in scene.objects])
    views = [ref.load().persons[0] for ref in scene.frames[CARRY]]
    person = views[0].person_id
    held = (TimedTriplet(t=views[0].timestamp - 5.0, actor=person, triplet=Triplet("grasp", "object_2")),)
    answer = LocalReasoner().answer(_prompt(gallery, views, views[-1].timestamp, held))
    assert answer.triplet is not None and answer.triplet.action != "pour", answer.evidence


def _receiver_views(scene: CarmaScene, carry: list[PersonView], with_apple: bool) -> list[PersonView]:
    """A second person (the idle frames mirrored) at the same moments as ``carry``; with the
    apple cut from the first person's right hand pasted into theirs in the last three."""
    detector = HandDetector()
    views = []
    for k, (ref, giver) in enumerate(zip(scene.frames[IDLE], carry, strict=True)):
        crop = np.ascontiguousarray(ref.load().persons[0].crop[:, ::-1])
        if with_apple and k >= 1:
            g_obs = detector.detect(giver.crop)
            g_hand = g_obs.hand("right")
            r_hand = detector.detect(crop).hand("left") or detector.detect(crop).hand("right")
            assert g_hand is not None and r_hand is not None
            gx, gy = (int(v) for v in grasp_point(g_hand))
            rad = int(0.22 * g_obs.scale)
            patch = giver.crop[max(0, gy - rad) : gy + rad, max(0, gx - rad) : gx + rad].copy()
            yy, xx = np.mgrid[: patch.shape[0], : patch.shape[1]]
            outside = (yy - patch.shape[0] / 2) ** 2 + (xx - patch.shape[1] / 2) ** 2 > rad**2
            patch[outside] = TABLE_WHITE
            crop = _paste(crop, patch, grasp_point(r_hand), 0.0, 1.0)
        views.append(dataclasses.replace(giver, person_id="person_b", crop=crop))
    return views


def test_an_object_in_two_peoples_hands_is_handed_over(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery([(o.id, o.image) for o in scene.objects])
    giver = [ref.load().persons[0] for ref in scene.frames[CARRY]]
    a = giver[0].person_id
    t = giver[-1].timestamp
    history = (TimedTriplet(t=giver[0].timestamp - 2.0, actor=a, triplet=Triplet("grasp", "object_2")),)
    reasoner = LocalReasoner()
    first = reasoner.answer(_prompt(gallery, giver, t, history))
    assert first.triplet == Triplet("grasp", "object_2"), first.evidence
    # The receiver, asked next: the apple is in both hands; the giver has not let go.
    receiver = _receiver_views(scene, giver, with_apple=True)
    taking = reasoner.answer(_prompt(gallery, receiver, t + 0.01, history))
    assert taking.triplet is not None and taking.triplet.is_idle, taking.evidence
    assert "handed over" in taking.evidence["reason"], taking.evidence
    assert taking.confidence is not None and taking.confidence < 0.5
    # The giver, asked again: hands the apple to the receiver.
    given = reasoner.answer(_prompt(gallery, giver, t + 0.02, history))
    assert given.triplet == Triplet("handover", "object_2", receiver="person_b"), given.evidence


def test_no_handover_without_the_other_hand_on_it(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery([(o.id, o.image) for o in scene.objects])
    giver = [ref.load().persons[0] for ref in scene.frames[CARRY]]
    t = giver[-1].timestamp
    history = (
        TimedTriplet(t=giver[0].timestamp - 2.0, actor=giver[0].person_id, triplet=Triplet("grasp", "object_2")),
    )
    reasoner = LocalReasoner()
    reasoner.answer(_prompt(gallery, giver, t, history))
    other = reasoner.answer(_prompt(gallery, _receiver_views(scene, giver, with_apple=False), t + 0.01, history))
    assert other.triplet is not None and other.triplet.object != "object_2", other.evidence
    again = reasoner.answer(_prompt(gallery, giver, t + 0.02, history))
    assert again.triplet == Triplet("grasp", "object_2"), again.evidence
