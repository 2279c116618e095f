"""`carma run` on raw input: an image folder of full frames, tracked and reasoned offline."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from raw_clips import CLIP_CREATED, person_frames, run_carma, write_video

from carma.cli import cli
from carma.datasets import CarmaScene


def test_image_folder_runs_through_tracker_detector_and_local_reasoner(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    scene = CarmaScene.open(scene_dir)
    for i, ref in enumerate(scene.frames[20:44]):
        crop = ref.load().persons[0].crop
        canvas = np.full((480, 640, 3), 235, np.uint8)
        h, w = crop.shape[:2]
        canvas[90 : 90 + h, 170 : 170 + w] = crop
        cv2.imwrite(str(frames / f"{i:04d}.png"), canvas)
    out = tmp_path / "out"
    argv = [
        "run",
        str(frames),
        "--objects",
        str(scene_dir / "object_images"),
        "--detector",
        "pose",
        "--out",
        str(out),
        "--json",
    ]
    # No timestamps.txt: the clock must be given (no rate is guessed), here as the camera's 4 fps.
    assert cli(argv) == 2
    assert "no clock for these 24 images" in capsys.readouterr().err and not out.exists()
    argv += ["--fps", "4"]
    assert cli(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 24
    run = json.loads((out / "run.json").read_text())
    persons = {p["person"] for p in run["prompts"]}
    assert len(persons) <= 1  # one person, one id
    assert all(t["object"] in {"", *(f"object_{i}" for i in range(1, 6))} for t in summary["triplets"])
    assert cli(["memory", "show", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0
    memory = json.loads(capsys.readouterr().out)
    assert sum(1 for i in memory["instances"] if i["kind"] == "person") == 1
    assert {i["id"] for i in memory["instances"] if i["kind"] == "object"} == {f"object_{i}" for i in range(1, 6)}


def test_raw_input_without_object_crops_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    assert cli(["run", str(folder), "--out", str(tmp_path / "o")]) == 2
    assert "needs reference crops" in capsys.readouterr().err


def test_rgbd_recording_without_crops_detects_the_objects(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No reference crops: the Object Detector finds the objects at start and they go to Memory."""
    from carma.perception.sources import write_rgbd_recording
    from carma.testing.synthetic import TableScene

    table = TableScene.random(3)
    views = [table.render(seed) for seed in range(3)]
    recording = write_rgbd_recording(tmp_path / "rec", [(v.image, v.depth) for v in views], views[0].intrinsics)
    out = tmp_path / "out"
    assert cli(["run", str(recording), "--fps", "15", "--out", str(out), "--json"]) == 0  # no timestamps.txt
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 3 and summary["counts"]["prompts"] == 0  # nobody at this table
    assert cli(["memory", "show", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0
    objects = [i for i in json.loads(capsys.readouterr().out)["instances"] if i["kind"] == "object"]
    assert len(objects) == len(table.shapes)


# -- raw input without traps (issue 12) ------------------------------------------------------

NATIVE_LINE = re.compile(r"^(?:[IWEF]\d{4} \d\d:\d\d|INFO: |WARNING: All log messages before absl)", re.M)


@pytest.mark.slow  # the default tier runs raw input through the pose detector in the image-folder test
def test_raw_input_defaults_to_the_pose_detector(clip: Path, scene_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    argv = ["run", str(clip), "--objects", str(scene_dir / "object_images"), "--out", str(out), "--json"]
    assert cli(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["prompts"] > 0  # the recorded detector has nothing to read: 0 prompts
    assert json.loads((out / "run.json").read_text())["detector"] == "pose"
    # The clip's clock is its creation time: triplets and Memory's "last seen" on the same clock.
    times = [t["t"] for t in summary["triplets"]]
    assert times and all(CLIP_CREATED <= t <= CLIP_CREATED + 6.0 for t in times)
    assert cli(["memory", "show", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0
    memory = json.loads(capsys.readouterr().out)
    objects = [i for i in memory["instances"] if i["kind"] == "object"]
    assert objects and all(i["first_seen"] == CLIP_CREATED for i in objects)
    from carma.memory import open_memory

    with open_memory(f"sqlite:///{out / 'memory.db'}") as store:
        named = next(t["object"] for t in reversed(summary["triplets"]) if t["object"])
        assert store.object_state(named).last_seen == max(t["t"] for t in summary["triplets"] if t["object"] == named)


def test_recorded_detector_on_raw_input_is_a_one_line_error(clip: Path, scene_dir: Path, tmp_path: Path) -> None:
    done = run_carma("run", str(clip), "--objects", str(scene_dir / "object_images"), "--detector", "recorded",
                     "--out", str(tmp_path / "o"))  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--detector recorded" in done.stderr and "clip.mp4" in done.stderr
    assert not (tmp_path / "o" / "prompts.jsonl").exists()


_NO_MEDIAPIPE = """
class _NotInstalled:  # what an install without the perception extra looks like to Python
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "mediapipe":
            raise ModuleNotFoundError(f"No module named {name!r}")
        return None
sys.meta_path.insert(0, _NotInstalled())
"""


@pytest.mark.parametrize(
    ("reasoner", "detector", "named"),
    [
        ("local", "pose", "the person tracker"),  # raw input: tracker, detector and reasoner all need it
        ("replay:nowhere", "pose", "the pose action detector"),  # every part that needs it is named
    ],
)
def test_missing_perception_extra_is_reported_before_the_first_frame(
    clip: Path, scene_dir: Path, tmp_path: Path, reasoner: str, detector: str, named: str
) -> None:
    out = tmp_path / "o"
    done = run_carma("run", str(clip), "--objects", str(scene_dir / "object_images"), "--reasoner", reasoner,
                     "--detector", detector, "--out", str(out), prelude=_NO_MEDIAPIPE)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "carma-hri[perception]" in done.stderr and named in done.stderr
    assert not out.exists() or not any(out.iterdir())  # no frame was read, nothing written


@pytest.mark.slow
@pytest.mark.parametrize(
    ("flags", "native_lines"),
    [
        (["-q"], False),  # quiet: MediaPipe's absl/glog and TFLite lines are filtered
        ([], False),  # the default too
        (["-v"], True),  # with -v they are shown (so this test sees them when they are there)
    ],
)
def test_native_log_lines_reach_the_terminal_only_with_verbose(
    scene_dir: Path, tmp_path: Path, flags: list[str], native_lines: bool
) -> None:
    clip = write_video(tmp_path / "short.mp4", person_frames(scene_dir, 20, 28))
    done = run_carma(*flags, "run", str(clip), "--objects", str(scene_dir / "object_images"), "--out",
                     str(tmp_path / "o"), "--json", "--no-eval")  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout)["counts"]["frames"] == 8
    assert bool(NATIVE_LINE.search(done.stderr)) is native_lines, done.stderr[-2000:]


def test_source_options_on_a_dataset_scene_are_refused(scene_dir: Path, tmp_path: Path, capsys) -> None:
    assert cli(["run", str(scene_dir), "--start-time", "5", "--out", str(tmp_path / "o")]) == 2
    assert "--start-time only for raw input" in capsys.readouterr().err


@pytest.mark.slow  # bags are read in the default tier by tests/perception/test_rosbag.py
def test_rosbag_with_several_topics_runs_with_topic(scene_dir: Path, tmp_path: Path, capsys) -> None:
    """A robot's bag (JPEG CompressedImage at 4 Hz, a second camera beside it) through the whole pipeline."""
    pytest.importorskip("rosbags")

    from fakes.ros_recordings import T0, TS, header, image_msg, write_bag

    def jpeg(image: np.ndarray, t: float):
        import cv2

        data = np.frombuffer(cv2.imencode(".jpg", image)[1].tobytes(), np.uint8)
        return TS.types["sensor_msgs/msg/CompressedImage"](header=header(t), format="jpeg", data=data)

    frames = person_frames(scene_dir)
    bag = write_bag(
        tmp_path / "bag",
        {
            "/head/image/compressed": [jpeg(f, T0 + i / 4) for i, f in enumerate(frames)],
            "/wrist/image": [image_msg(frames[0][:48, :64], T0)],
        },
    )
    out = tmp_path / "out"
    base = ["run", str(bag), "--objects", str(scene_dir / "object_images"), "--out", str(out), "--json"]
    assert cli(base) == 2
    assert "choose one with --topic" in capsys.readouterr().err
    assert cli([*base, "--topic", "/head/image/compressed"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 24 and summary["counts"]["prompts"] > 0
    assert all(T0 <= t["t"] <= T0 + 6 for t in summary["triplets"]) and summary["triplets"]
