"""The offline `local` reasoner and the `pose` action detector on the real scene_009."""

from __future__ import annotations

from pathlib import Path

import pytest

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events
from carma.perception.action import get_detector
from carma.pipeline import run_pipeline


def _run(scene_dir: Path, out: Path, detector: str = "recorded") -> list[tuple[float, str]]:
    config = RunConfig(
        scene=scene_dir, configuration=Configuration.TRIGGER, reasoner="local", out=out, detector=detector
    )
    result = run_pipeline(config)
    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    f1 = score_events(gt, result.triplets).counts.f1
    assert f1 >= 0.59, f"event F1 {f1:.3f} below the published GPT-4o CARMA result"
    known = {f"object_{i}" for i in range(1, 6)} | {""}
    assert all(t.triplet.object in known and t.triplet.on in known for t in result.triplets)
    return [(t.t, t.triplet.describe()) for t in result.triplets]


def test_local_reasoner_beats_published_f1_and_is_deterministic(scene_dir: Path, tmp_path: Path) -> None:
    first = _run(scene_dir, tmp_path / "a")
    assert first == _run(scene_dir, tmp_path / "b")


def test_local_reasoner_with_pose_detector(scene_dir: Path, tmp_path: Path) -> None:
    _run(scene_dir, tmp_path / "pose", detector="pose")


def test_pose_detector_triggers_near_every_event(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    detector = get_detector("pose")
    triggers = [view.timestamp for f in scene.iter_frames() for view in map(detector.update, f.persons) if view.trigger]
    events = [e.t for e in flatten_timeline(scene.timeline) if not e.triplet.is_idle]
    assert len(triggers) <= 32  # the recorded detector's count: every trigger is a paid VLM call
    missed = [t for t in events if not any(abs(t - trig) <= 1.0 for trig in triggers)]
    assert not missed, f"no trigger within 1 s of {missed}"


@pytest.mark.parametrize("name", ["recorded", "pose"])
def test_detectors_by_name(name: str) -> None:
    assert get_detector(name).name == name
