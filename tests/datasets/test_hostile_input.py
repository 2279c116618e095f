"""Hostile dataset files (issue 15): tiny files must not take memory, stack or time.

Every case builds its hostile file itself; the readers answer with a one-line
:class:`DatasetError` naming the file (the CLI cases are in tests/cli/test_cli_hostile.py).
"""

from __future__ import annotations

import os
import pickle
import struct
from pathlib import Path

import numpy as np
import pytest

from carma.datasets import load_pickle, loads_restricted, read_image, read_json
from carma.datasets.carma import FrameRef, image_size
from carma.errors import DatasetError, UnsafePickleError
from carma.runfolder import parse_result_name
from carma.untrusted import json_depth
from fakes.hostile import Reduce, _reconstruct, png_header


def _one_line(err: pytest.ExceptionInfo[BaseException], path: Path | None = None) -> str:
    text = str(err.value)
    assert "\n" not in text
    if path is not None:
        assert str(path) in text
    return text


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        # _reconstruct of a 20000x20000x3 uint8 array that carries no data (1.2 GB from ~200 bytes)
        (Reduce(_reconstruct, (np.ndarray, (20000, 20000, 3), b"B")), "cannot fill"),
        # bytearray(4e9) from 69 bytes
        (Reduce(bytearray, (4_000_000_000,)), "cannot fill"),
        # ndarray((20000, 20000, 3)) called directly
        (Reduce(np.ndarray, ((20000, 20000, 3),)), "numpy.ndarray directly"),
        # an object-dtype array (its elements are not bounded by the bytes)
        (np.array([1, "a", None], dtype=object), "object dtype"),
        # an array state that claims a shape its bytes cannot fill
        (Reduce(_reconstruct, (np.ndarray, (0,), b"b"), (1, (20000, 20000, 3), np.dtype("u1"), False, b"")), "needs"),
    ],
)
def test_allocations_are_bounded_by_the_pickles_bytes(tmp_path: Path, payload: object, message: str) -> None:
    path = tmp_path / "1742756710.5_id_x.pkl"
    path.write_bytes(pickle.dumps({"id_x": payload}, protocol=4))
    assert path.stat().st_size < 1000
    with pytest.raises(DatasetError, match=message) as err:
        load_pickle(path)
    _one_line(err, path)


def test_many_small_reconstructs_share_one_budget() -> None:
    # each _reconstruct alone fits the file's size; together they would not
    size = len(pickle.dumps([Reduce(_reconstruct, (np.ndarray, (999,), b"B")) for _ in range(100)], protocol=4))
    many = pickle.dumps([Reduce(_reconstruct, (np.ndarray, (size // 10,), b"B")) for _ in range(100)], protocol=4)
    assert loads_restricted(pickle.dumps([Reduce(_reconstruct, (np.ndarray, (10,), b"B"))], protocol=4))[0].size == 10
    with pytest.raises(DatasetError, match="cannot fill"):
        loads_restricted(many)


def test_real_arrays_still_round_trip() -> None:
    value = {"id_1": [{"image": np.arange(60, dtype=np.uint8).reshape(4, 5, 3), "t": np.float64(1.5)}]}
    loaded = loads_restricted(pickle.dumps(value, protocol=4))
    assert np.array_equal(loaded["id_1"][0]["image"], value["id_1"][0]["image"])
    assert loaded["id_1"][0]["t"] == 1.5


def _deep_tuple_key(depth: int) -> bytes:
    # {((((...),),),): None} built opcode by opcode: pickle.dumps itself would recurse
    return b"\x80\x04}" + b")" + b"\x85" * depth + b"N" + b"s."


def _deep_list(depth: int) -> bytes:
    return b"\x80\x04" + b"]" * depth + b"a" * (depth - 1) + b"."


def _deep_list_built_backwards(depth: int) -> bytes:
    # lists L0..Ln memoised empty, then L[i+1].append(L[i]) from the top down: the nesting only
    # appears after each list was already placed, which the opcode scan cannot see
    out = [b"\x80\x02"]
    for i in range(depth):
        out.append(b"]" + b"r" + struct.pack("<I", i) + b"0")
    for i in range(depth - 2, -1, -1):
        out.append(b"j" + struct.pack("<I", i + 1) + b"j" + struct.pack("<I", i) + b"a0")
    out.append(b"j" + struct.pack("<I", depth - 1) + b".")
    return b"".join(out)


@pytest.mark.parametrize(
    "data",
    [
        _deep_tuple_key(200_000),  # segfaulted (exit 139) hashing the key
        _deep_tuple_key(100_000),  # was a RecursionError traceback
        _deep_list(100_000),
        _deep_list_built_backwards(5_000),  # caught on the result, iteratively
    ],
    ids=["tuple-key-200k", "tuple-key-100k", "list-100k", "list-backwards-5k"],
)
def test_nesting_depth_is_bounded_before_recursion(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "deep.pkl"
    path.write_bytes(data)
    with pytest.raises(DatasetError, match="nested deeper than 100") as err:
        load_pickle(path)
    _one_line(err, path)


def test_backwards_list_is_a_real_deep_list() -> None:
    # the fixture above builds what it says (a sanity check with plain pickle, shallow)
    value = pickle.loads(_deep_list_built_backwards(5))
    assert value == [[[[[]]]]]


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    path = tmp_path / "1742756710.5_id_x.pkl"
    os.mkfifo(path)
    with pytest.raises(DatasetError, match="not a regular file") as err:
        load_pickle(path)
    _one_line(err, path)


def _frame_pickle(tmp_path: Path, persons: dict[object, object], name: str = "1742756710.5_id_x.pkl") -> Path:
    path = tmp_path / name
    path.write_bytes(pickle.dumps(persons, protocol=4))
    return path


def _message(image: np.ndarray, t: float = 1742756710.5) -> dict[str, object]:
    return {"action": "idle", "image": image, "timestamp": t, "trigger": False}


@pytest.mark.parametrize(
    ("persons", "message"),
    [
        ({"id_x": [_message(np.zeros((0, 0, 3), np.uint8))]}, "empty message image"),
        ({"id_x": [_message(np.zeros((3000, 3000, 3), np.uint8))]}, "over the cap"),
        ({"id_x": [_message(np.zeros((4, 4, 3), np.uint8), t=float("inf"))]}, "implausible timestamp"),
        ({"id_x": [_message(np.zeros((4, 4, 3), np.uint8), t=1e300)]}, "implausible timestamp"),
        (
            {"id_x": [_message(np.zeros((4, 4, 3), np.uint8))], "x": [_message(np.zeros((4, 4, 3), np.uint8))]},
            "name the same person x",
        ),
        ({"a/b": []}, "path separator"),
        ({"x/../../tmp/PWNED": []}, "path separator"),
        ({"a\0b": []}, "path separator"),
        ({"p" * 400: []}, "longer than 128"),
        ({"\ud800": []}, "lone surrogate"),
        ({"..": []}, "'..'"),
    ],
    ids=[
        "empty-crop",
        "pixel-cap",
        "inf-ts",
        "1e300-ts",
        "id_X-beside-X",
        "slash",
        "traversal",
        "nul",
        "long",
        "surrogate",
        "dotdot",
    ],
)
def test_bad_frames_are_one_line_errors(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, persons: dict[object, object], message: str
) -> None:
    monkeypatch.setenv("CARMA_MAX_PIXELS", "1000000")
    path = _frame_pickle(tmp_path, persons)
    with pytest.raises(DatasetError, match=message) as err:
        FrameRef(1742756710.5, path).load()
    _one_line(err, path)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("1" + "0" * 300 + "_id_x.pkl", "implausible timestamp"),  # t = 1e300
        ("1" + "0" * 400 + "_id_x.pkl", "implausible timestamp"),  # t = inf
        ("1742756710.5_id_" + "p" * 200 + ".pkl", "longer than 128"),
        ("1742756710.5_id_a..b.pkl", "'..'"),
    ],
)
def test_file_names_are_checked(name: str, message: str) -> None:
    with pytest.raises(DatasetError, match=message):
        parse_result_name(name)


def test_images_are_checked_for_pixels_before_decoding(tmp_path: Path) -> None:
    path = tmp_path / "object_1.png"
    path.write_bytes(png_header(70_000, 70_000))  # would decode to 14.7 GB
    with pytest.raises(DatasetError, match="70000x70000 pixels is over the cap") as err:
        read_image(path)
    _one_line(err, path)


def test_jpeg_and_png_headers_give_the_size(tmp_path: Path) -> None:
    import cv2

    image = np.zeros((30, 50, 3), np.uint8)
    for ext in (".png", ".jpg"):
        ok, buf = cv2.imencode(ext, image)
        assert ok and image_size(buf.tobytes()) == (50, 30)
        (tmp_path / f"a{ext}").write_bytes(buf.tobytes())
        assert read_image(tmp_path / f"a{ext}").shape == (30, 50, 3)
    assert image_size(b"GIF89a....") is None


def test_deep_json_is_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "ground_truth.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DatasetError, match="nested deeper than 100") as err:
        read_json(path)
    _one_line(err, path)


def test_json_depth_ignores_brackets_in_strings() -> None:
    assert json_depth('{"a": ["[[[[", {"b": "}}]]"}]}') == 3


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b'{"a": ' + b"1" * 5000 + b"}", "malformed JSON"),  # an integer of more than 4300 digits
        (b'{"a": "\xff"}', "not UTF-8"),
    ],
)
def test_odd_json_is_a_one_line_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "ground_truth.json"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=message) as err:
        read_json(path)
    _one_line(err, path)


def test_unsafe_pickle_keeps_its_class() -> None:
    with pytest.raises(UnsafePickleError):
        loads_restricted(pickle.dumps(Path("/etc")))


@pytest.mark.parametrize("person", ["x/../../tmp/PWNED", "a\0b", "..", "p" * 200])
def test_result_names_refuse_ids_that_leave_the_folder(person: str) -> None:
    from carma.runfolder import result_name

    with pytest.raises(DatasetError, match="person id"):
        result_name(1742756710.5, person)
    assert result_name(1742756710.5, "67bc") == "1742756710.5_id_67bc.json"


@pytest.mark.parametrize("name", ["../../../elsewhere", "a/b", "..", ""])
def test_run_names_stay_under_runs(tmp_path: Path, name: str) -> None:
    from carma.datasets import CarmaScene

    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "s" / "runs" / "a" / "b").mkdir(parents=True)
    scene = CarmaScene(root=tmp_path / "s", frames=[], objects=[])
    with pytest.raises(DatasetError, match="directly under"):
        scene.run(name)


def test_raw_input_images_are_checked_for_pixels_too(tmp_path: Path) -> None:
    from carma.perception.sources import ImageFolderSource

    (tmp_path / "frame_000.png").write_bytes(png_header(70_000, 70_000))
    with pytest.raises(DatasetError, match="over the cap"):
        list(ImageFolderSource(tmp_path, fps=4.0))


def test_a_fifo_in_an_image_folder_is_skipped_not_waited_on(tmp_path: Path) -> None:
    import cv2

    from carma.perception.sources import ImageFolderSource

    os.mkfifo(tmp_path / "frame_000.png")
    _, buf = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "frame_001.png").write_bytes(buf.tobytes())
    frames = list(ImageFolderSource(tmp_path, fps=4.0))
    assert [f.source for f in frames] == [str(tmp_path / "frame_001.png")]
