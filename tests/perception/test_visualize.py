"""Annotated images and videos of what perception sees."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from person_composites import scripted_frames

from carma.perception.objects3d import ObjectDetector
from carma.perception.tracker import PersonTracker
from carma.perception.visualize import annotate, write_video
from carma.testing.synthetic import TableScene
from carma.types import Frame


@pytest.mark.dataset
def test_annotated_people_and_video(scene_crops, pose_model, tmp_path):
    tracker = PersonTracker(pose=pose_model)
    frames = [tracker.update(f) for f, _ in scripted_frames(scene_crops, [(3, ["A", "B", "C"])])]
    images = [annotate(f) for f in frames]
    assert images[-1].shape == frames[-1].image.shape
    assert not np.array_equal(images[-1], frames[-1].image)  # something was drawn
    folder = write_video(images, tmp_path / "people")
    assert sorted(p.name for p in folder.iterdir()) == ["000000.png", "000001.png", "000002.png"]
    video = write_video(images, tmp_path / "people.avi", fps=4)
    cap = cv2.VideoCapture(str(video))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    cap.release()


def test_annotated_objects(tmp_path):
    rendered = TableScene.random(0).render(0)
    frame = Frame(0.0, (), image=rendered.image, depth=rendered.depth)
    det = ObjectDetector(intrinsics=rendered.intrinsics).update(frame)
    image = annotate(frame, objects=det)
    assert image.shape == rendered.image.shape and not np.array_equal(image, rendered.image)
    assert cv2.imwrite(str(tmp_path / "objects.png"), image)


def test_trigger_marker_on_dataset_crops(scene_dir):
    from carma.datasets import CarmaScene

    frame = CarmaScene.open(scene_dir).frames[0].load()
    image = annotate(frame)  # no full image: the crop is drawn on
    assert image.shape == frame.persons[0].crop.shape
