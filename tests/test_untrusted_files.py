"""Every file carma reads is untrusted (issue 26): an output folder someone sent you, its
journal and ``run.json``, a planted symlink, a FIFO. Each case is a clean one-line
:class:`CarmaError` or a bounded success, within 30 s, and nothing outside ``OUT`` changes."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from carma.errors import CarmaError, DatasetError
from carma.runfolder import OutputFolder
from carma.untrusted import (
    MAX_JSON_BYTES,
    check_record,
    json_lines,
    load_json_file,
    loads_json,
    printable,
    read_untrusted,
)

T = 1742756710.0
GOOD_LINE = json.dumps({"t": T, "person": "p1", "frame": 3, "outcome": "idle", "key": "k"})


@pytest.fixture(autouse=True)
def no_hang() -> Iterator[None]:
    """A case that blocks (a FIFO opened without O_NONBLOCK) fails after 30 s, not never."""

    def expire(*_: object) -> None:
        raise TimeoutError("hung for 30 s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(30)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture
def outside(tmp_path: Path) -> Path:
    """A file outside ``OUT`` that a planted link points to: it must never change."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    victim.chmod(0o644)
    return victim


def _run_folder(out: Path, journal: str = GOOD_LINE + "\n", run: str | None = None) -> None:
    """A folder as an earlier (interrupted) run left it."""
    (out / ".carma").mkdir(parents=True)
    (out / ".carma" / "files").write_text("prompts.jsonl\n")
    (out / "prompts.jsonl").write_text(journal)
    if run is not None:
        (out / "run.json").write_text(run)


def _link(name: str) -> Callable[[Path, Path], None]:
    def plant(out: Path, victim: Path) -> None:
        _run_folder(out)
        (out / name).unlink(missing_ok=True)
        (out / name).symlink_to(victim)

    return plant


def _link_state_dir(out: Path, victim: Path) -> None:
    out.mkdir()
    (out / ".carma").symlink_to(victim.parent)


def _state_dir_a_file(out: Path, victim: Path) -> None:
    out.mkdir()
    (out / ".carma").write_text("x")


def _link_cache(out: Path, victim: Path) -> None:
    _run_folder(out)
    (out / "cache").symlink_to(victim.parent)


def _fifo(name: str) -> Callable[[Path, Path], None]:
    def plant(out: Path, victim: Path) -> None:
        _run_folder(out)
        (out / name).unlink(missing_ok=True)
        os.mkfifo(out / name)

    return plant


def _journal(text: bytes) -> Callable[[Path, Path], None]:
    def plant(out: Path, victim: Path) -> None:
        _run_folder(out)
        (out / "prompts.jsonl").write_bytes(text + b"\n" + GOOD_LINE.encode() + b"\n")

    return plant


def _run_json(text: str) -> Callable[[Path, Path], None]:
    def plant(out: Path, victim: Path) -> None:
        _run_folder(out, run=text)

    return plant


def _huge_journal(out: Path, victim: Path) -> None:
    _run_folder(out)
    os.truncate(out / "prompts.jsonl", MAX_JSON_BYTES + 1)  # sparse: no disk, no time


def _line(**fields: object) -> bytes:
    return json.dumps({"t": T, "person": "p1", "frame": 1, **fields}).encode()


# (what is planted, what the one-line error says)
RESUME_CASES: dict[str, tuple[Callable[[Path, Path], None], str]] = {
    ".carma/lock a symlink out of OUT": (_link(".carma/lock"), "symlink"),
    ".carma/files a symlink out of OUT": (_link(".carma/files"), "symlink"),
    "prompts.jsonl a symlink out of OUT": (_link("prompts.jsonl"), "symlink"),
    "memory.db a symlink out of OUT": (_link("memory.db"), "symlink"),
    "memory.db-wal a symlink out of OUT": (_link("memory.db-wal"), "symlink"),
    ".carma a symlink to another folder": (_link_state_dir, "symlink"),
    ".carma a file": (_state_dir_a_file, "not a folder"),
    "cache a symlink": (_link_cache, "symlink"),
    "prompts.jsonl a FIFO": (_fifo("prompts.jsonl"), "not a regular file"),
    ".carma/files a FIFO": (_fifo(".carma/files"), "not a regular file"),
    "journal line of invalid UTF-8": (_journal(b'{"t": "\xff\xfe"}'), "not UTF-8"),
    "journal line nested 5000 deep": (_journal(b"[" * 5000 + b"]" * 5000), "nested deeper than 100"),
    "journal t a string": (_journal(_line(t="soon")), "t must be a number"),
    "journal person a list": (_journal(_line(person=["a"])), "person must be a string"),
    "journal frame of 5000 digits": (_journal(b'{"t": 1, "person": "p", "frame": ' + b"9" * 5000 + b"}"), "digits"),
    "journal t 1e400": (_journal(b'{"t": 1e400, "person": "p1"}'), "not a finite number"),
    "journal t NaN": (_journal(b'{"t": NaN, "person": "p1"}'), "not a finite number"),
    "journal a list": (_journal(b"[1, 2]"), "expected a JSON object"),
    "journal person ../x": (_journal(_line(person="../../etc")), "person"),
    "journal over 64 MiB": (_huge_journal, "over the limit"),
    "run.json nested 5000 deep": (_run_json("[" * 5000 + "]" * 5000), "nested deeper than 100"),
    "run.json config a string": (_run_json('{"config": "x"}'), "no 'config' object"),
    "run.json Infinity": (_run_json('{"config": {"configuration": "trigger"}, "x": Infinity}'), "finite"),
}


@pytest.mark.parametrize(("plant", "says"), RESUME_CASES.values(), ids=RESUME_CASES.keys())
def test_resume_of_a_hostile_folder_is_one_line(
    tmp_path: Path, outside: Path, plant: Callable[[Path, Path], None], says: str
) -> None:
    out = tmp_path / "out"
    plant(out, outside)
    before = sorted((p.name, p.stat().st_mode) for p in tmp_path.iterdir() if p.name != "out")
    with pytest.raises(CarmaError, match=says) as err, OutputFolder(out, resume=True) as folder:
        folder.open("trigger")
    assert "\n" not in str(err.value)
    assert outside.read_text() == "precious\n" and (outside.stat().st_mode & 0o777) == 0o644
    assert sorted((p.name, p.stat().st_mode) for p in tmp_path.iterdir() if p.name != "out") == before


def test_a_torn_last_journal_line_is_still_dropped(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run_folder(out, journal=GOOD_LINE + '\n{"t": 17427')  # a write cut short: no newline
    with OutputFolder(out, resume=True) as folder:
        assert [e["person"] for e in folder.open("trigger")] == ["p1"]


def test_a_malformed_middle_line_is_not_taken_for_a_torn_one(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run_folder(out, journal='{"t": 17427\n' + GOOD_LINE + "\n")
    with pytest.raises(CarmaError, match="line 1: malformed JSON"), OutputFolder(out, resume=True) as folder:
        folder.open("trigger")


def test_overwrite_empties_the_cache_of_its_entries_only(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run_folder(out)
    key = "ab" + "0" * 62
    (out / "cache" / "ab").mkdir(parents=True)
    (out / "cache" / "ab" / f"{key}.json").write_text("{}")
    (out / "cache" / "notes.txt").write_text("mine")
    (out / "cache" / "ab" / "mine.json").write_text("mine too")
    (out / "cache" / "zz").mkdir()
    (out / "cache" / "zz" / ("zz" + "0" * 62 + ".json")).write_text("not a shard carma writes")
    with OutputFolder(out, overwrite=True) as folder:
        folder.open("trigger")
    left = sorted(str(p.relative_to(out / "cache")) for p in (out / "cache").rglob("*") if p.is_file())
    assert left == ["ab/mine.json", "notes.txt", f"zz/zz{'0' * 62}.json"]


def test_overwrite_never_follows_a_cache_link(tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere" / "ab"
    elsewhere.mkdir(parents=True)
    entry = elsewhere / ("ab" + "1" * 62 + ".json")
    entry.write_text("{}")
    out = tmp_path / "out"
    _run_folder(out)
    (out / "cache").symlink_to(elsewhere.parent)
    with pytest.raises(CarmaError, match="symlink"), OutputFolder(out, overwrite=True) as folder:
        folder.open("trigger")
    assert entry.exists()


# -- the discipline itself, on files the issue did not name -----------------------------
def _fifo_file(path: Path) -> None:
    os.mkfifo(path)


READ_CASES: dict[str, tuple[Callable[[Path], None], str]] = {
    "a FIFO": (_fifo_file, "not a regular file"),
    "a folder": (lambda p: p.mkdir(), "not a regular file"),
    "over the size cap": (lambda p: (p.touch(), os.truncate(p, MAX_JSON_BYTES + 1)), "over the limit"),
    "invalid UTF-8": (lambda p: p.write_bytes(b'{"a": "\xc3"}'), "not UTF-8"),
    "nested 100000 deep": (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "nested deeper than 100"),
    "1e400": (lambda p: p.write_text('{"x": 1e400}'), "not a finite number"),
    "-Infinity": (lambda p: p.write_text("[-Infinity]"), "not a finite number"),
    "a 5000-digit integer": (lambda p: p.write_text("9" * 5000), "digits"),
    "not JSON": (lambda p: p.write_text("{'a': 1}"), "malformed JSON"),
}


@pytest.mark.parametrize(("make", "says"), READ_CASES.values(), ids=READ_CASES.keys())
def test_load_json_file_refuses_in_one_line(tmp_path: Path, make: Callable[[Path], None], says: str) -> None:
    path = tmp_path / "intrinsics.json"
    make(path)
    with pytest.raises(DatasetError, match=says) as err:
        load_json_file(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_read_untrusted_refuses_a_link_when_asked(tmp_path: Path, outside: Path) -> None:
    link = tmp_path / "link.json"
    link.symlink_to(outside)
    assert read_untrusted(link) == b"precious\n"  # followed by default (a dataset may link files)
    with pytest.raises(DatasetError, match="symlink"):
        read_untrusted(link, follow=False)


def test_json_lines_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "grounding.jsonl"
    path.write_text('{"a": 1}\n\n{"a": 2}\n[[[' + "]" * 3 + "\n")
    assert list(json_lines(path)) == [(1, {"a": 1}), (3, {"a": 2}), (4, [[[]]])]
    path.write_text('{"a": 1}\n{"a": NaN}\n')
    with pytest.raises(DatasetError, match=r"grounding.jsonl line 2: malformed JSON \(NaN"):
        list(json_lines(path))


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ({"t": True, "person": "p"}, "t must be a number, got True"),  # a bool is not a number
        ({"t": 1.5}, "missing person"),
        ({"t": 1, "person": None}, "person must be a string"),
        ({"t": 1, "person": "p", "answer": None}, None),  # null where allowed
        ({"t": 1, "person": "p", "extra": object()}, None),  # fields not listed pass
        ("x", "expected a JSON object, got str"),
    ],
)
def test_check_record(value: object, says: str | None) -> None:
    fields: dict[str, tuple[type | None, ...]] = {"t": (float,), "person": (str,), "answer": (dict, None)}
    if says is None:
        assert check_record(value, fields, {"t", "person"}, "f line 1") is value
    else:
        with pytest.raises(DatasetError, match=f"^f line 1: {says}"):
            check_record(value, fields, {"t", "person"}, "f line 1")


def test_loads_json_keeps_what_is_fine() -> None:
    assert loads_json('{"t": 1742756710.25, "n": -3, "s": "\\u001b"}', "x") == {
        "t": 1742756710.25,
        "n": -3,
        "s": "\x1b",
    }


# -- what carma prints -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("object_1", "object_1"),
        ("\x1b]0;pwned\x07obj", "\\x1b]0;pwned\\x07obj"),  # retitles the terminal
        ("\x1b[2J\x1b[Hclean", "\\x1b[2J\\x1b[Hclean"),  # clears the screen
        ("a\rb", "a\\rb"),  # overwrites the line
        ("evil\u202etxt.exe", "evil\\u202etxt.exe"),  # reverses what follows
        ("\x9b31m", "\\x9b31m"),  # an 8-bit CSI
        ("two\nlines\tand a tab", "two\nlines\tand a tab"),  # layout kept
        ("[bold]x[/bold]", "[bold]x[/bold]"),  # markup is text for printable (the console has markup off)
    ],
)
def test_printable(text: str, shown: str) -> None:
    assert printable(text) == shown


@pytest.mark.parametrize("hostile", ["\x1b]0;pwned\x07", "[/bold]", "[link=file:///etc/passwd]x[/link]", "\x1b[31m"])
def test_the_console_prints_ids_as_text(hostile: str, capsys: pytest.CaptureFixture[str]) -> None:
    from rich.table import Table

    from carma.cli.common import console

    table = Table(title=f"of {hostile}")
    table.add_column("id")
    table.add_row(f"obj{hostile}")
    out = console()
    out.print(table)
    out.print(f"held by {hostile}")
    printed = capsys.readouterr().out
    assert "\x1b" not in printed and "\x07" not in printed
    assert printed.count(printable(hostile)) == 3  # shown, not interpreted, not dropped


# -- reading a folder is never connecting ------------------------------------------------
@pytest.fixture
def tiny_run(tmp_path: Path) -> Path:
    from carma.config import Configuration, RunConfig
    from carma.pipeline import run_pipeline
    from fakes.hostile import make_scene

    out = tmp_path / "run"
    run_pipeline(RunConfig(scene=make_scene(tmp_path), configuration=Configuration.TRIGGER, reasoner="test", out=out))
    return out


@pytest.mark.parametrize("keep_db", [True, False], ids=["with-memory.db", "without-memory.db"])
def test_view_never_connects_to_the_memory_run_json_names(
    tiny_run: Path, keep_db: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    from carma.cli.main import cli

    with socket.create_server(("127.0.0.1", 0)) as listener:
        listener.setblocking(False)
        port = listener.getsockname()[1]
        run = json.loads((tiny_run / "run.json").read_text())
        run["config"]["memory"] = f"postgresql://carma:hunter2pw@127.0.0.1:{port}/carma"
        (tiny_run / "run.json").write_text(json.dumps(run))
        if not keep_db:
            for path in tiny_run.glob("memory.db*"):
                path.unlink()
        assert cli(["view", str(tiny_run)]) == 0
        with pytest.raises(BlockingIOError):
            listener.accept()  # nobody knocked: not even an SSLRequest was sent
    printed = capsys.readouterr().out
    assert f"127.0.0.1:{port}" in printed and "hunter2pw" not in printed
    assert ("shown: " in printed) == keep_db and ("not opened" in printed) != keep_db
    assert (tiny_run / "report.html").is_file()


def test_view_reads_the_memory_the_user_gives(tiny_run: Path, tmp_path: Path) -> None:
    from carma.view import load_run

    moved = tmp_path / "elsewhere.db"
    (tiny_run / "memory.db").rename(moved)
    view = load_run(tiny_run, memory=f"sqlite:///{moved}")
    assert view.memory is not None and view.memory.url == f"sqlite:///{moved}"


# -- carma ground --overwrite deletes only what it wrote ---------------------------------
@pytest.mark.dataset
def test_ground_overwrite_keeps_triplet_files_it_never_wrote(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from carma.cli.main import cli

    run = scene_dir / "runs" / "trigger-label-gpt-4o-0"
    out = tmp_path / "g"
    ground = ["ground", str(run), "--scene", str(scene_dir), "--out", str(out)]
    assert cli(ground) == 0
    first = sorted(p.name for p in out.glob("*_id_*.json"))
    assert first and cli([*ground, "--overwrite"]) == 0  # its own files: replaced
    assert sorted(p.name for p in out.glob("*_id_*.json")) == first
    theirs = out / "1742756709.61_id_someone.json"
    theirs.write_text("[]")
    capsys.readouterr()
    assert cli([*ground, "--overwrite"]) == 2
    assert "1 triplet files carma did not write (first: 1742756709.61_id_someone.json)" in capsys.readouterr().err
    assert theirs.read_text() == "[]"
    assert sorted(p.name for p in out.glob("*_id_*.json")) == sorted([*first, theirs.name])  # nothing lost


@pytest.mark.dataset
def test_ground_overwrite_of_a_folder_it_never_wrote(scene_dir: Path, tmp_path: Path) -> None:
    from carma.cli.main import cli

    out = tmp_path / "g"
    out.mkdir()
    (out / "1742756709.61_id_someone.json").write_text("[]")
    ground = ["ground", str(scene_dir / "runs" / "trigger-label-gpt-4o-0"), "--scene", str(scene_dir)]
    assert cli([*ground, "--out", str(out), "--overwrite"]) == 2
    assert [p.name for p in out.iterdir() if p.name != ".carma"] == ["1742756709.61_id_someone.json"]


# -- pixel budgets before decoding -------------------------------------------------------
def _webp_vp8x(width: int, height: int) -> bytes:
    body = b"VP8X" + (10).to_bytes(4, "little") + b"\0" * 4
    body += (width - 1).to_bytes(3, "little") + (height - 1).to_bytes(3, "little")
    return b"RIFF" + (4 + len(body)).to_bytes(4, "little") + b"WEBP" + body + b"\0" * 64


def _tiff(width: int, height: int, order: str = "<") -> bytes:
    import struct

    magic = b"II*\x00" if order == "<" else b"MM\x00*"
    entries = struct.pack(order + "HHII", 256, 4, 1, width) + struct.pack(order + "HHII", 257, 4, 1, height)
    return magic + struct.pack(order + "I", 8) + struct.pack(order + "H", 2) + entries + b"\0" * 4 + b"\0" * 64


def _bmp(width: int, height: int) -> bytes:
    import struct

    return b"BM" + b"\0" * 16 + struct.pack("<ii", width, -height) + b"\0" * 64


BOMBS: dict[str, bytes] = {
    "WebP 16383² (VP8X)": _webp_vp8x(16383, 16383),
    "TIFF 27000² (little-endian)": _tiff(27000, 27000),
    "TIFF 30000x20000 (big-endian)": _tiff(30000, 20000, ">"),
    "BMP 20000² (top-down)": _bmp(20000, 20000),
}


@pytest.mark.parametrize("data", BOMBS.values(), ids=BOMBS.keys())
def test_image_bombs_are_refused_from_their_header(data: bytes) -> None:
    from carma.untrusted import decode_image

    with pytest.raises(DatasetError, match=r"pixels is over the cap of 25000000 \(set CARMA_MAX_PIXELS"):
        decode_image(data, "frame.img")


@pytest.mark.parametrize("ext", [".png", ".jpg", ".webp", ".tiff", ".bmp"])
def test_real_images_have_their_size_read_and_decode(ext: str) -> None:
    import cv2
    import numpy as np

    from carma.untrusted import decode_image, image_size

    image = np.random.default_rng(0).integers(0, 255, (30, 50, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, image)
    assert ok and image_size(buf.tobytes()) == (50, 30)
    decoded = decode_image(buf.tobytes(), f"x{ext}")
    assert decoded is not None and decoded.shape == (30, 50, 3)


def test_an_image_without_a_header_carma_reads_is_never_decoded() -> None:
    from carma.untrusted import decode_image

    assert decode_image(b"P6\n30000 30000\n255\n" + b"\0" * 64, "x.ppm") is None  # PPM: no decoder sees it


def test_a_bag_compressed_image_bomb_is_one_line() -> None:
    from types import SimpleNamespace

    import numpy as np

    from carma.errors import PerceptionError
    from carma.perception.rosbag import COMPRESSED, decode_image
    from fakes.hostile import png_header

    msg = SimpleNamespace(format="png", data=np.frombuffer(png_header(30000, 30000), np.uint8))
    with pytest.raises(PerceptionError, match="30000x30000 pixels is over the cap"):
        decode_image(msg, COMPRESSED, "bag /camera message 3")


BRIDGE: dict[str, tuple[dict[str, object], str]] = {
    "height a string": ({"height": "x", "width": 2, "step": 6, "encoding": "bgr8"}, "positive integers"),
    "width negative": ({"height": 2, "width": -2, "step": 6, "encoding": "bgr8"}, "positive integers"),
    "a 30000² raw image": ({"height": 30000, "width": 30000, "step": 90000, "encoding": "bgr8"}, "over the cap"),
    "encoding unknown": ({"height": 2, "width": 2, "step": 6, "encoding": "\x1b[2J"}, "not supported"),
    "stamp a string": (
        {"height": 1, "width": 1, "step": 3, "encoding": "bgr8", "header": {"stamp": {"sec": "x"}}},
        "stamp is not a number",
    ),
    "compressed bomb": ({"format": "png", "png": True}, "over the cap"),
}


@pytest.mark.parametrize(("fields", "says"), BRIDGE.values(), ids=BRIDGE.keys())
def test_a_hostile_rosbridge_message_is_one_line(fields: dict[str, object], says: str) -> None:
    import base64

    from carma.errors import PerceptionError
    from carma.perception.rosbridge_source import message_image
    from fakes.hostile import png_header

    data = png_header(30000, 30000) if fields.pop("png", False) else b"\0" * 12
    msg = {**fields, "is_bigendian": 0, "data": base64.b64encode(data).decode()}
    with pytest.raises(PerceptionError, match=says) as err:
        message_image(msg, "rosbridge message 0")
    assert "\n" not in str(err.value)


# -- the discipline on raw-input side files: intrinsics.json and timestamps.txt ----------
INTRINSICS = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
SIDE_FILES: dict[str, tuple[str, Callable[[Path], None], str]] = {
    "intrinsics a FIFO": ("intrinsics.json", _fifo_file, "not a regular file"),
    "intrinsics nested 5000 deep": (
        "intrinsics.json",
        lambda p: p.write_text('{"fx": ' + "[" * 5000 + "]" * 5000 + "}"),
        "nested deeper",
    ),
    "intrinsics invalid UTF-8": ("intrinsics.json", lambda p: p.write_bytes(b'{"fx": "\xff"}'), "not UTF-8"),
    "intrinsics a 5000-digit width": (
        "intrinsics.json",
        lambda p: p.write_text(json.dumps(INTRINSICS)[:-1] + ', "width": ' + "9" * 5000 + "}"),
        "digits",
    ),
    "intrinsics fx 1e400": ("intrinsics.json", lambda p: p.write_text('{"fx": 1e400}'), "not a finite number"),
    "intrinsics fx a string": (
        "intrinsics.json",
        lambda p: p.write_text(json.dumps({**INTRINSICS, "fx": "600"})),
        "fx must be a number",
    ),
    "intrinsics width 640.5": (
        "intrinsics.json",
        lambda p: p.write_text(json.dumps({**INTRINSICS, "width": 640.5})),
        "width must be an integer",
    ),
    "intrinsics over 1 MiB": ("intrinsics.json", lambda p: p.write_text(" " * (2**20 + 1)), "over the limit"),
    "timestamps a FIFO": ("timestamps.txt", _fifo_file, "not a regular file"),
    "timestamps invalid UTF-8": ("timestamps.txt", lambda p: p.write_bytes(b"1.0\n\xff\n"), "not UTF-8"),
    "timestamps over 64 MiB": ("timestamps.txt", lambda p: (p.touch(), os.truncate(p, MAX_JSON_BYTES + 1)), "limit"),
    "timestamps 1e400": ("timestamps.txt", lambda p: p.write_text("1.0\n1e400\n"), "finite"),
}


@pytest.mark.parametrize(("name", "make", "says"), SIDE_FILES.values(), ids=SIDE_FILES.keys())
def test_raw_input_side_files_are_read_with_the_discipline(
    tmp_path: Path, name: str, make: Callable[[Path], None], says: str
) -> None:
    from carma.errors import PerceptionError
    from carma.perception.sources import Intrinsics, folder_clock

    path = tmp_path / name
    make(path)
    with pytest.raises(PerceptionError, match=says) as err:
        if name == "intrinsics.json":
            Intrinsics.load(path)
        else:
            folder_clock([tmp_path / "a.png", tmp_path / "b.png"], path, None, None)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_good_intrinsics_still_load(tmp_path: Path) -> None:
    from carma.perception.sources import Intrinsics

    (tmp_path / "intrinsics.json").write_text(json.dumps({**INTRINSICS, "depth_scale": 0.001}))
    assert Intrinsics.load(tmp_path / "intrinsics.json").width == 640


# -- pickles: what memo references would build is counted --------------------------------
_LOAD_IN_CHILD = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))  # a failing guard must not take the machine
from carma.datasets.safe_pickle import loads_restricted
from carma.errors import CarmaError
try:
    loads_restricted(sys.stdin.buffer.read(), "frame.pkl")
    print("built")
except CarmaError as e:
    print(str(e))
# this process's own peak (VmHWM, KiB): ru_maxrss would carry the forking parent's peak across exec
print(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM:")))
"""


def _memo_bombs() -> dict[str, bytes]:
    import collections
    import pickle

    import numpy as np

    from fakes.hostile import Reduce, _reconstruct

    big = b"x" * 1_000_000
    items = list(range(100_000))
    pairs = [(i, i) for i in items]
    swapped = (1, (250_000,), np.dtype(">u4"), False, big)  # byte-swapped: numpy must copy the buffer
    return {
        "bytearray(<memoised 1 MB>) x2500": pickle.dumps([Reduce(bytearray, (big,)) for _ in range(2500)], 4),
        "byte-swapped arrays on one buffer x2500": pickle.dumps(
            [Reduce(_reconstruct, (np.ndarray, (0,), b"b"), swapped) for _ in range(2500)], 4
        ),
        "set(<memoised list of 100000>) x1000": pickle.dumps([Reduce(set, (items,)) for _ in range(1000)], 4),
        "OrderedDict(<memoised pairs>) x300": pickle.dumps(
            [Reduce(collections.OrderedDict, (pairs,)) for _ in range(300)], 4
        ),
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", list(_memo_bombs()))
def test_memo_references_cannot_build_gigabytes(name: str) -> None:
    import subprocess
    import sys
    import time

    from fakes.hostile import SRC

    data = _memo_bombs()[name]
    assert len(data) < 3_000_000  # a small file
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", _LOAD_IN_CHILD],
        input=data,
        capture_output=True,
        timeout=30,
        env={**os.environ, "PYTHONPATH": str(SRC)},
    )
    elapsed = time.monotonic() - start
    message, rss_kib = proc.stdout.decode().strip().splitlines()
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    assert "frame.pkl: pickle too large for its size" in message and "memo references copied" in message
    assert int(rss_kib) < 1_000_000 and elapsed < 30


def test_an_ordinary_frame_is_within_the_copy_budget() -> None:
    import numpy as np

    from carma.datasets.safe_pickle import loads_restricted
    from fakes.hostile import T0, frame_pickle

    image = np.random.default_rng(1).integers(0, 255, (480, 360, 3), dtype=np.uint8)
    value = loads_restricted(frame_pickle(T0, image=image), "frame.pkl")
    assert np.array_equal(value["id_p1"][0]["image"], image)


# -- replay:DIR and the response cache holding FIFOs -------------------------------------
def test_replay_of_a_folder_holding_fifos(tmp_path: Path) -> None:
    from carma.reasoner import get_reasoner

    cache = tmp_path / "cache"
    (cache / "ab").mkdir(parents=True)
    entry = {"spec": "openai:gpt-4o", "model": "gpt-4o", "person": "p1", "t": T, "text": '{"action": "idle"}'}
    (cache / "ab" / ("ab" + "2" * 62 + ".json")).write_text(json.dumps(entry))
    os.mkfifo(cache / "ab" / ("ab" + "3" * 62 + ".json"))
    (cache / "ab" / ("ab" + "4" * 62 + ".json")).write_text('{"t": 1e400, "person": "p1", "text": "x"}')
    replay = get_reasoner(f"replay:{cache}")
    assert replay.lookup("p1", T) == '{"action": "idle"}'  # the good entry; the FIFO and 1e400 skipped

    results = tmp_path / "results"
    results.mkdir()
    os.mkfifo(results / f"{T!r}_id_p1.json")
    with pytest.raises(CarmaError, match="not a regular file"):
        get_reasoner(f"replay:{results}")


def test_a_fifo_in_the_response_cache_is_a_miss(tmp_path: Path) -> None:
    from carma.reasoner.cache import ResponseCache, cache_key
    from fakes.prompts import make_prompt

    cache = ResponseCache(tmp_path / "cache")
    prompt = make_prompt()
    path = cache.path(cache_key("openai:gpt-4o", "gpt-4o", prompt))
    path.parent.mkdir(parents=True)
    os.mkfifo(path)
    assert cache.get("openai:gpt-4o", "gpt-4o", prompt) is None


def test_a_20000x1_crop_makes_a_bounded_mosaic() -> None:
    import dataclasses

    import numpy as np

    from carma.reasoner.prompt import MAX_TILE_ASPECT, encode_image
    from fakes.prompts import make_prompt

    prompt = make_prompt()
    thin = encode_image(np.zeros((20000, 1, 3), np.uint8), 512, "image_0")
    prompt = dataclasses.replace(prompt, person_images=(*prompt.person_images[:-1], thin))
    mosaic = prompt.mosaic()
    assert mosaic.shape[0] <= MAX_TILE_ASPECT * 128 + 72  # was 2.56 million rows (5.66 GiB)


# -- the same discipline on two files the issue did not name ------------------------------
OTHER_FILES: dict[str, tuple[Callable[[Path], None], str]] = {
    "a FIFO": (_fifo_file, "not a regular file"),
    "1e400": (lambda p: p.write_text('{"processing_time": 1e400}'), "not a finite number"),
    "nested 100000 deep": (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "nested deeper than 100"),
    "over 64 MiB": (lambda p: (p.touch(), os.truncate(p, MAX_JSON_BYTES + 1)), "over the limit"),
}


@pytest.mark.parametrize(("make", "says"), OTHER_FILES.values(), ids=OTHER_FILES.keys())
def test_processing_time_json_of_a_run_folder(tmp_path: Path, make: Callable[[Path], None], says: str) -> None:
    from carma.datasets.carma import RunFolder

    make(tmp_path / "processing_time.json")
    with pytest.raises(DatasetError, match=says):
        _ = RunFolder("r", tmp_path).processing_time


@pytest.mark.parametrize(("make", "says"), OTHER_FILES.values(), ids=OTHER_FILES.keys())
def test_the_script_of_a_test_reasoner(tmp_path: Path, make: Callable[[Path], None], says: str) -> None:
    from carma.reasoner import get_reasoner

    make(tmp_path / "answers.json")
    with pytest.raises(CarmaError, match=says):
        get_reasoner(f"test:{tmp_path / 'answers.json'}")


# -- carma view of a folder someone sent you ---------------------------------------------
def _view_run_json(text: str) -> Callable[[Path], None]:
    return lambda run: (run / "run.json").write_text(text)


def _view_journal_only(text: str) -> Callable[[Path], None]:
    def make(run: Path) -> None:
        (run / "run.json").unlink()
        (run / "prompts.jsonl").write_text(text)

    return make


def _view_fifo(name: str) -> Callable[[Path], None]:
    def make(run: Path) -> None:
        (run / name).unlink(missing_ok=True)
        os.mkfifo(run / name)

    return make


def _view_mosaic_bomb(run: Path) -> None:
    from fakes.hostile import png_header

    prompt = json.loads((run / "run.json").read_text())["prompts"][0]
    (run / "prompts").mkdir(exist_ok=True)
    (run / "prompts" / f"{prompt['t']!r}_id_{prompt['person']}.jpg").write_bytes(png_header(30000, 30000))


# (what is planted, exit code, what the error or a note says)
VIEW_CASES: dict[str, tuple[Callable[[Path], None], int, str]] = {
    "run.json Infinity": (_view_run_json('{"prompts": [], "x": Infinity}'), 2, "not a finite number"),
    "run.json 1e400": (_view_run_json('{"prompts": [{"t": 1e400}]}'), 2, "not a finite number"),
    "run.json nested": (_view_run_json("[" * 5000 + "]" * 5000), 2, "nested deeper than 100"),
    "run.json a FIFO": (_view_fifo("run.json"), 2, "not a regular file"),
    "prompts.jsonl nested": (_view_journal_only(GOOD_LINE + "\n" + "[" * 5000 + "]" * 5000 + "\n"), 0, "nested"),
    "grounding.jsonl nested": (
        lambda run: (run / "grounding.jsonl").write_text("[" * 5000 + "]" * 5000 + "\n"),
        0,
        "grounding reasons are read up to there",
    ),
    "grounding.jsonl a FIFO": (_view_fifo("grounding.jsonl"), 0, "not a regular file"),
    "a 30000² mosaic of 2.6 MB": (_view_mosaic_bomb, 0, "over the cap"),
}


@pytest.mark.parametrize(("plant", "code", "says"), VIEW_CASES.values(), ids=VIEW_CASES.keys())
def test_view_of_a_hostile_folder(
    tiny_run: Path, capsys: pytest.CaptureFixture[str], plant: Callable[[Path], None], code: int, says: str
) -> None:
    import resource

    from carma.cli.main import cli

    plant(tiny_run)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert cli(["view", str(tiny_run)]) == code
    captured = capsys.readouterr()
    shown = captured.err if code else captured.out + (tiny_run / "report.html").read_text()  # notes, or the page
    assert says in shown, shown
    if code:
        assert len(captured.err.strip().splitlines()) == 1
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # KiB


def test_what_carma_writes_reads_back_under_the_discipline(tmp_path: Path) -> None:
    # a NaN in an answer's evidence must not make the run's own journal unreadable on --resume
    out = tmp_path / "out"
    with OutputFolder(out) as folder:
        folder.open("trigger")
        folder.journal({"t": T, "person": "p1", "frame": 1, "evidence": {"share": float("nan"), "d": [float("inf")]}})
    with OutputFolder(out, resume=True) as folder:
        (entry,) = folder.open("trigger")
    assert entry["evidence"] == {"share": None, "d": [None]}
