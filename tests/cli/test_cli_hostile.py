"""``carma run`` on hostile scenes (issue 15), in a subprocess: a segfault, a hang or a
traceback fails the test; the answer is one ``carma: error:`` line and exit code 2."""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fakes.hostile import T0, Reduce, _reconstruct, frame_pickle, make_scene, png_header, run_cli


def _put(scene: Path, name: str, data: bytes) -> None:
    (scene / "person_actions" / name).write_bytes(data)


def _huge_array(scene: Path) -> None:
    _put(
        scene,
        f"{T0 + 0.3!r}_id_p1.pkl",
        frame_pickle(T0 + 0.3, image=Reduce(_reconstruct, (np.ndarray, (20000, 20000, 3), b"B"))),
    )


def _bytearray(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", pickle.dumps({"id_p1": Reduce(bytearray, (4_000_000_000,))}))


def _object_dtype(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", frame_pickle(T0 + 0.3, image=np.array([[[1, "a", None]]], dtype=object)))


def _deep_key(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", b"\x80\x04}" + b")" + b"\x85" * 200_000 + b"N" + b"s.")


def _fifo(scene: Path) -> None:
    os.mkfifo(scene / "person_actions" / f"{T0 + 0.3!r}_id_p1.pkl")


def _empty_crop(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", frame_pickle(T0 + 0.3, image=np.zeros((0, 0, 3), np.uint8)))


def _far_future(scene: Path) -> None:
    _put(scene, "1" + "0" * 240 + "_id_p1.pkl", frame_pickle(T0 + 0.3))


def _huge_png(scene: Path) -> None:
    (scene / "object_images" / "object_2.png").write_bytes(png_header(70_000, 70_000))


def _deep_ground_truth(scene: Path) -> None:
    (scene / "ground_truth.json").write_text("[" * 100_000 + "]" * 100_000)


def _traversal_key(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", frame_pickle(T0 + 0.3, key="x/../../../tmp/PWNED"))


def _merged_keys(scene: Path) -> None:
    image = np.zeros((20, 20, 3), np.uint8)
    message = {"action": "idle", "image": image, "timestamp": T0 + 0.3, "trigger": False}
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", pickle.dumps({"id_p1": [message], "p1": [message]}))


def _surrogate_key(scene: Path) -> None:
    _put(scene, f"{T0 + 0.3!r}_id_p1.pkl", frame_pickle(T0 + 0.3, key="id_\ud800"))


CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "20000x20000 array from 200 bytes": (_huge_array, "cannot fill"),
    "bytearray(4e9)": (_bytearray, "cannot fill"),
    "object-dtype array": (_object_dtype, "object dtype"),
    "tuple key nested 200000 deep": (_deep_key, "nested deeper than 100"),
    "FIFO named .pkl": (_fifo, "not a regular file"),
    "0x0 crop": (_empty_crop, "empty message image"),
    "t = 1e240 in a file name": (_far_future, "implausible timestamp"),
    "PNG header of 70000x70000": (_huge_png, "over the cap"),
    "ground_truth.json nested 100000 deep": (_deep_ground_truth, "nested deeper than 100"),
    "person id with ../": (_traversal_key, "path separator"),
    "id_X beside X": (_merged_keys, "name the same person p1"),
    "lone surrogate person id": (_surrogate_key, "lone surrogate"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_hostile_scene_is_one_line_exit_2(tmp_path: Path, case: str) -> None:
    make, message = CASES[case]
    scene = make_scene(tmp_path)
    make(scene)
    out = tmp_path / "out"
    proc = run_cli(scene, out, *(() if case.startswith("ground_truth") else ("--no-eval",)), timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("carma: error:")]
    assert len(errors) == 1 and message in errors[0], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert not Path("/tmp/PWNED").exists() and not (tmp_path / "tmp").exists()


def test_clean_tiny_scene_runs(tmp_path: Path) -> None:
    scene = make_scene(tmp_path)
    proc = run_cli(scene, tmp_path / "out", "--no-eval", "--json")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert '"frames": 6' in proc.stdout


def test_pixel_cap_is_configurable(tmp_path: Path) -> None:
    scene = make_scene(tmp_path)
    proc = run_cli(scene, tmp_path / "out", "--no-eval", env={"CARMA_MAX_PIXELS": "1000"})
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "over the cap of 1000 (set CARMA_MAX_PIXELS to allow more)" in proc.stderr


# -- options are checked as values (issue 26) ----------------------------------------------
_OPENAI = ("--reasoner", "openai:gpt-4o", "--base-url", "http://127.0.0.1:9/v1", "--no-eval")
OPTION_CASES: dict[str, tuple[tuple[str, ...], str]] = {
    "temperature=nan": ((*_OPENAI, "--reasoner-option", "temperature=nan"), "expected a finite number, got 'nan'"),
    "temperature=inf": ((*_OPENAI, "--reasoner-option", "temperature=inf"), "expected a finite number, got 'inf'"),
    "temperature=1e400": ((*_OPENAI, "--reasoner-option", "temperature=1e400"), "expected a finite number"),
    "--timeout inf": ((*_OPENAI, "--timeout", "inf"), "timeout must be > 0 and at most 3600 s, got inf"),
    "--timeout nan": ((*_OPENAI, "--timeout", "nan"), "timeout must be > 0 and at most 3600 s, got nan"),
    "budget=x (internal)": ((*_OPENAI, "--reasoner-option", "budget=x"), "unknown option 'budget'"),
    "retry_policy=x (internal)": ((*_OPENAI, "--reasoner-option", "retry_policy=x"), "unknown option 'retry_policy'"),
    "invalid_retries=1000000": (
        (*_OPENAI, "--reasoner-option", "invalid_retries=1000000"),
        "invalid_retries must be in 0..10, got 1000000",
    ),
    "max_retries=1000": ((*_OPENAI, "--reasoner-option", "max_retries=1000"), "max_retries must be in 0..20"),
}


@pytest.mark.parametrize(("extra", "says"), OPTION_CASES.values(), ids=OPTION_CASES.keys())
def test_options_are_checked_as_values(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    extra: tuple[str, ...],
    says: str,
) -> None:
    from carma.cli.main import cli

    monkeypatch.setenv("OPENAI_API_KEY", "sk-carma-FAKE-options")
    scene = make_scene(tmp_path)
    assert cli(["run", str(scene), "--out", str(tmp_path / "out"), *extra]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("carma: error:")]
    assert len(errors) == 1 and says in errors[0], errors


@pytest.mark.parametrize(
    ("repeat", "says"),
    [("100000", "--repeat must be at most 1000, got 100000"), ("1e12", "invalid int value: '1e12'"), ("0", ">= 1")],
)
def test_batch_repeat_has_bounds(tmp_path: Path, capsys: pytest.CaptureFixture[str], repeat: str, says: str) -> None:
    from carma.cli.main import cli

    scene = make_scene(tmp_path)
    args = ["batch", str(scene), "--config", "trigger", "--reasoner", "test", "--out", str(tmp_path / "b")]
    assert cli([*args, "--repeat", repeat]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
