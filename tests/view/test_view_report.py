"""``carma view``'s HTML report of a real run: what it says and that it needs nothing else."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from html.parser import HTMLParser
from pathlib import Path

import pytest

from carma.datasets import CarmaScene, read_result_folder
from carma.evaluation import flatten_timeline, score_events
from carma.memory import open_memory
from carma.view import build_report, load_run

pytestmark = pytest.mark.dataset


class _Page(HTMLParser):
    """Every tag with its attributes, and whether it sits inside a <template>."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str], bool]] = []
        self.depth = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "template":
            self.depth += 1
        self.tags.append((tag, {k: v or "" for k, v in attrs}, self.depth > 0))

    def handle_endtag(self, tag: str) -> None:
        if tag == "template":
            self.depth -= 1


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def test_scores_and_marks_are_those_of_eval_events(demo_run: Path, scene_dir: Path) -> None:
    report = build_report(demo_run)
    text = report.read_text(encoding="utf-8")
    expected = score_events(flatten_timeline(CarmaScene.open(scene_dir).timeline), read_result_folder(demo_run))
    assert re.search(r'id="f1">([0-9.]+)<', text).group(1) == f"{expected.counts.f1:.3f}"
    assert f"tp {expected.counts.tp} · fp {expected.counts.fp} · fn {expected.counts.fn}" in text
    view = load_run(demo_run)
    statuses = [m.status for m in view.triplets]
    assert statuses.count("matched") == expected.counts.tp
    assert statuses.count("false") == expected.counts.fp
    assert [m.status for m in view.ground_truth].count("missed") == expected.counts.fn
    # one timeline mark per prompt, per written triplet, per non-idle ground-truth event
    run = json.loads((demo_run / "run.json").read_text())
    tags = _parse(report).tags
    marks = [a.get("class") for t, a, _ in tags if t == "a" and a.get("class") in ("pm", "tm", "gm")]
    assert marks.count("pm") == len(run["prompts"]) == run["counts"]["prompts"]
    assert marks.count("tm") == len(read_result_folder(demo_run))
    assert marks.count("gm") == expected.counts.tp + expected.counts.fn


def test_report_is_self_contained(demo_run: Path) -> None:
    report = build_report(demo_run)
    text = report.read_text(encoding="utf-8")
    tags = _parse(report).tags
    sources = [a["src"] for _, a, _ in tags if "src" in a]
    assert sources and all(s.startswith("data:image/") for s in sources)
    assert not [t for t, _, _ in tags if t in ("link", "iframe", "object", "embed", "base")]
    assert not [a for t, a, _ in tags if t == "script" and "src" in a]
    # links only within the page
    assert all(a["href"].startswith("#") for t, a, _ in tags if "href" in a)
    assert "url(" not in text and "@import" not in text
    csp = [a["content"] for t, a, _ in tags if t == "meta" and a.get("http-equiv") == "Content-Security-Policy"]
    assert csp and csp[0].startswith("default-src 'none'")


def test_mosaics_wait_in_templates_and_thumbnails_are_small(demo_run: Path) -> None:
    report = build_report(demo_run)
    tags = _parse(report).tags
    persons = [(a, inside) for t, a, inside in tags if t == "img" and a.get("class") == "person"]
    assert len(persons) == len(list((demo_run / "prompts").glob("*.jpg")))
    assert all(inside for _, inside in persons)
    # the object tiles are the same in every prompt of the run: kept once per mosaic height
    # (the tiles' height follows the person crops')
    import cv2

    heights = {cv2.imread(str(f)).shape[0] for f in (demo_run / "prompts").glob("*.jpg")}
    strips = [(a, inside) for t, a, inside in tags if t == "img" and a.get("class") == "strip"]
    assert 1 <= len(strips) <= len(heights) < len(persons) and all(inside for _, inside in strips)
    assert len([a for t, a, _ in tags if t == "span" and a.get("data-strip")]) == len(persons)
    thumbs = [a["src"] for t, a, inside in tags if t == "img" and not inside and a.get("loading") == "lazy"]
    assert len(thumbs) == len(persons)
    # a thumbnail is the newest crop, a few kB, not the mosaic again
    assert max(len(s) for s in thumbs) < min(len(a["src"]) for a, _ in persons) / 4


def test_a_mosaic_without_captions_is_kept_whole(run_copy: Callable[[], Path], tmp_path: Path) -> None:
    run = run_copy()
    info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    for row in info["prompts"]:
        row.pop("captions")  # as a run from before captions were recorded
    (run / "run.json").write_text(json.dumps(info), encoding="utf-8")
    tags = _parse(build_report(run, path=tmp_path / "r.html")).tags
    assert not [a for t, a, _ in tags if t == "img" and a.get("class") == "strip"]
    whole = [a["src"] for t, a, _ in tags if t == "img" and a.get("class") == "person"]
    mosaic = sorted((run / "prompts").glob("*.jpg"))[0].read_bytes()
    assert _data_uri_bytes(whole[0]) == mosaic  # the file's bytes as they are


def _data_uri_bytes(uri: str) -> bytes:
    import base64

    return base64.b64decode(uri.split(",", 1)[1])


def test_memory_at_the_end_is_memorys_answer(demo_run: Path) -> None:
    view = load_run(demo_run)
    assert view.memory is not None
    run_id = json.loads((demo_run / "run.json").read_text())["run_id"]
    with open_memory(f"sqlite:///{demo_run / 'memory.db'}", create=False) as store:
        for obj in view.memory.objects:
            state = store.object_state(obj.object_id, run_id=run_id)
            assert (obj.holder, obj.support) == (state.holder, state.support)
            assert obj.crop_jpeg and obj.crop_jpeg[:2] == b"\xff\xd8"
    text = build_report(demo_run).read_text(encoding="utf-8")
    placed = [o for o in view.memory.objects if o.support]
    assert placed  # the demo run puts fruit on the plate and in the bowl
    for obj in placed:
        row = re.search(rf'<tr class="object" data-object="{obj.object_id}">(.*?)</tr>', text).group(1)
        assert f"<td>{obj.support}</td>" in row


def test_prompt_details_carry_the_record(demo_run: Path) -> None:
    view = load_run(demo_run)
    text = build_report(demo_run).read_text(encoding="utf-8")
    written = next(p for p in view.prompts if p.outcome == "written")
    template = re.search(rf'<template id="p{written.index}">(.*?)</template>', text, re.S).group(1)
    assert written.answer is not None and written.answer.describe() in template
    assert f"{written.latency_s:.3f} s" in template
    assert written.confidence is not None and f"{written.confidence:.3f}" in template
    assert str(written.evidence["reason"]) in template
    assert written.captions and all(f"<li>{c}</li>" in template for c in written.captions)
    rejected = next(p for p in view.prompts if p.outcome == "rejected")
    reason = view.grounding(rejected)
    assert reason and reason.split(": ", 1)[1] in text


def test_a_failed_prompt_shows_its_failure(run_copy: Callable[[], Path], tmp_path: Path) -> None:
    run = run_copy()
    info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    row = info["prompts"][3]
    row.update(outcome="failed", answer=None, attempts=3, error="answer is not JSON: 'I think the person'")
    (run / "run.json").write_text(json.dumps(info), encoding="utf-8")
    text = build_report(run, path=tmp_path / "r.html").read_text(encoding="utf-8")
    template = re.search(r'<template id="p3">(.*?)</template>', text, re.S).group(1)
    assert '<span class="error">answer is not JSON: &#x27;I think the person&#x27;</span>' in template
    assert "<th>attempts</th><td>3</td>" in template
    # the timeline mark of a failure is red
    mark = re.search(r'<a href="#p3" data-d="p3" class="pm">.*?</a>', text).group(0)
    assert 'fill="#d93025"' in mark
