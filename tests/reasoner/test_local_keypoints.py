"""The local reasoner takes the pose the person tracker already computed instead of running
the pose model on the crop again (raw input), and answers the same from it."""

from __future__ import annotations

import dataclasses
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.perception.hands import HandDetector
from carma.reasoner import ObjectGallery, build_prompt, encode_image
from carma.reasoner.local import LocalReasoner, _tracker_poses
from carma.types import PersonView

pytestmark = pytest.mark.dataset


def _prompts(scene_dir: Path, keypoints: dict[int, np.ndarray] | None, limit: int = 6) -> list:
    """The first ``limit`` trigger prompts of scene_009; with ``keypoints`` (per frame index)
    every view carries the pose computed for its crop, as the tracker's views do."""
    scene = CarmaScene.open(scene_dir)
    gallery = ObjectGallery([(o.id, o.image) for o in scene.objects])
    images: deque = deque(maxlen=4)
    views: deque[PersonView] = deque(maxlen=4)
    prompts = []
    for frame in scene.iter_frames():
        view = frame.persons[0]
        if keypoints is not None:
            view = dataclasses.replace(view, keypoints=keypoints.get(frame.index))
        images.append(encode_image(view.crop, 256, "image"))
        views.append(view)
        if view.trigger:
            prompts.append(
                build_prompt(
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
            )
            if len(prompts) == limit:
                break
    return prompts


@pytest.mark.slow
def test_tracker_keypoints_spare_the_pose_model_and_give_the_same_answers(scene_dir: Path) -> None:
    detector = HandDetector()
    poses = {f.index: detector.detect(f.persons[0].crop).keypoints for f in CarmaScene.open(scene_dir).iter_frames()}
    detector.close()
    without = LocalReasoner()
    answers = [without.answer(p).triplet for p in _prompts(scene_dir, None)]
    assert without.measurer.hands.model.calls > 0  # recorded crops: the pose model runs
    given = LocalReasoner()
    answers_given = [given.answer(p).triplet for p in _prompts(scene_dir, poses)]
    assert given.measurer.hands.model.calls == 0  # every crop came with its pose
    assert answers_given == answers and any(not a.is_idle for a in answers)


def test_keypoints_of_another_image_are_not_used() -> None:
    crop = np.zeros((40, 30, 3), np.uint8)
    kp = np.zeros((33, 3))
    own = PersonView(person_id="p", timestamp=0.0, crop=crop, keypoints=kp)
    other = dataclasses.replace(own, crop=np.zeros((20, 30, 3), np.uint8))
    assert _tracker_poses([own, other], [crop, crop])[0] is kp
    assert _tracker_poses([own, other], [crop, crop])[1] is None  # another image than the one asked about
    assert _tracker_poses([own], [crop, crop]) == [None, None]  # views do not line up with the crops
