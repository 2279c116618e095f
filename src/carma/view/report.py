"""``OUT/report.html``: one self-contained page about a run.

Everything is in the file: images are ``data:`` URIs, the style and the few lines of script
are inline, and a Content-Security-Policy forbids the page any other source, so it opens
offline and never asks the network for anything. It stays quick with thousands of prompts:
the timeline is one SVG per person, the prompt list shows small thumbnails that the browser
decodes lazily, and each prompt's mosaic and record sit in an inert ``<template>`` that is
only turned into page content when the prompt is clicked. The mosaic's object tiles, the same
in every prompt of a run, are kept once and joined to the prompt's person tiles on display.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.files import write_private
from carma.runfolder import PromptRecord
from carma.untrusted import decode_image, read_untrusted
from carma.view.run import MarkedEvent, RunView, load_run, section

logger = logging.getLogger(__name__)

REPORT_FILE = "report.html"
THUMB_HEIGHT = 44
#: Timeline scale of a long run (a short one fills the page width).
PX_PER_S = 16
#: The prompt mosaic's layout (``carma.reasoner.prompt.Prompt.mosaic``): tile width, gap, caption band.
_TILE, _GAP, _CAPTION = 128, 4, 72

#: Height of an object's picture beside its name, in pixels.
THUMB_PX = 24

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"

_OUTCOME_COLOURS = {
    "written": "#1b7f3b",
    "rejected": "#9aa0a6",
    "idle": "#c8ccd0",
    "unchanged": "#c8ccd0",
    "no-change": "#c8ccd0",
    "failed": "#d93025",
}
_STATUS_COLOURS = {"matched": "#1b7f3b", "false": "#d93025", "missed": "#e8710a", "unscored": "#5f6368"}

_STYLE = """
body{font:14px/1.4 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#202124;background:#fff}
main{max-width:1400px;margin:0 auto;padding:16px 24px}
h1{font-size:22px;margin:0 0 4px} h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #dadce0}
h3{font-size:15px;margin:8px 0}
.sub{color:#5f6368}
table{border-collapse:collapse} td,th{padding:2px 8px;text-align:left;vertical-align:top;border-bottom:1px solid #eee}
th{font-weight:600;color:#3c4043}
.scores td{font-size:16px}.scores .big{font-size:22px;font-weight:600}
.problems{background:#fef7e0;border:1px solid #f9ab00;padding:8px 12px 8px 28px;margin:12px 0}
.layout{display:flex;gap:16px;align-items:flex-start}
.left{flex:1 1 auto;min-width:0}
#detail{flex:0 0 520px;position:sticky;top:8px;max-height:96vh;overflow:auto;border:1px solid #dadce0;
 padding:8px 12px;background:#fafafa}
#detail img{max-width:100%}
.mosaic{display:flex;align-items:flex-start} .mosaic img{display:block} .mosaic span img{width:100%}
.tlbox{overflow-x:auto}
svg.tl{display:block;box-sizing:border-box;width:100%;height:auto;background:#fcfcfc;border:1px solid #eee}
svg.tl a{cursor:pointer} svg.tl .sel{stroke:#1a73e8;stroke-width:3}
.plist{max-height:420px;overflow:auto;border:1px solid #eee}
.plist tr.sel{background:#e8f0fe} .plist a{color:inherit;text-decoration:none}
.plist img{height:44px;display:block}
.tag{display:inline-block;padding:0 6px;border-radius:8px;color:#fff;font-size:12px}
.legend span{margin-right:14px}
pre{white-space:pre-wrap;word-break:break-word;background:#f1f3f4;padding:6px;font-size:12px}
.crop{height:64px}
.thumb{height:24px;vertical-align:middle;margin-right:4px;border-radius:3px}
.obj{white-space:nowrap;margin-right:8px}
table.triplets td,table.triplets th{padding:2px 8px;text-align:left}
"""

# Inline on purpose: a click shows the clicked item's <template> in the detail panel.
_SCRIPT = """
function show(id){var t=document.getElementById(id);if(!t||t.tagName!=='TEMPLATE')return;
var d=document.getElementById('detail');d.replaceChildren(t.content.cloneNode(true));d.dataset.shown=id;
d.querySelectorAll('[data-strip]').forEach(function(s){var k=document.getElementById(s.dataset.strip);
if(k){s.appendChild(k.content.cloneNode(true));}});
document.querySelectorAll('.sel').forEach(function(e){e.classList.remove('sel')});
document.querySelectorAll('[data-d="'+id+'"]').forEach(function(e){e.classList.add('sel')});}
document.addEventListener('click',function(e){var a=e.target.closest('[data-d]');if(a){show(a.dataset.d);}});
window.addEventListener('hashchange',function(){show(location.hash.slice(1))});
if(location.hash){show(location.hash.slice(1));}
"""


def build_report(out: str | Path, scene: str | Path | None = None, path: str | Path | None = None) -> Path:
    """Write ``OUT/report.html`` (or ``path``) for the run in ``out``; returns the file."""
    view = load_run(out, scene)
    return write_report(view, path or Path(out) / REPORT_FILE)


def write_report(view: RunView, path: str | Path) -> Path:
    started = time.perf_counter()
    path = Path(path)
    page = render(view)
    try:
        write_private(path, page.encode("utf-8"))
    except OSError as e:
        raise CarmaError(f"{path}: cannot write ({e.strerror or e})") from e
    logger.info("report %s: %.1f MiB in %.2f s", path, len(page) / 2**20, time.perf_counter() - started)
    return path


def render(view: RunView) -> str:
    """The report as one HTML string."""
    cutter = _MosaicCutter()
    images = {p.index: cutter.cut(p, view.mosaic(p)) for p in view.prompts}
    thumbs = _object_thumbs(view)
    parts = [
        "<!doctype html><html lang=en><head><meta charset=utf-8>",
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">',
        '<meta name="viewport" content="width=device-width,initial-scale=1">',
        f"<title>carma run {_e(view.name)}</title><style>{_STYLE}</style></head><body><main>",
        _header(view),
        _problems(view),
        _scores(view),
        '<div class="layout"><div class="left">',
        _timelines(view, images),
        "</div>",
        '<aside id="detail"><p class="sub">Click a prompt, a triplet or a ground-truth event '
        "to see it here.</p></aside>",
        "</div>",
        _triplet_table(view, thumbs),
        _memory(view),
        _configuration(view),
        "\n".join(cutter.templates()),
        "\n".join(_prompt_template(view, p, images[p.index]) for p in view.prompts),
        "\n".join(_event_template(view, i, m, "t", thumbs) for i, m in enumerate(view.triplets)),
        "\n".join(_event_template(view, i, m, "g", thumbs) for i, m in enumerate(view.ground_truth)),
        f"</main><script>{_SCRIPT}</script></body></html>\n",
    ]
    return "\n".join(parts)


# -- pieces -------------------------------------------------------------------------------


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _data_uri(jpeg: bytes, mime: str = "image/jpeg") -> str:
    return f"data:{mime};base64," + base64.b64encode(jpeg).decode("ascii")


def _tag(text: str, colour: str) -> str:
    return f'<span class="tag" style="background:{colour}">{_e(text)}</span>'


def _short(person: str) -> str:
    return person[:8]


def _header(view: RunView) -> str:
    info = view.info
    config = section(info, "config")
    scene = view.scene.name if view.scene is not None else info.get("scene", "?")
    t0, t1 = view.time_range
    bits = [
        f"scene {_e(scene)}",
        f"configuration {_e(config.get('configuration', '?'))}",
        f"backend {_e(info.get('backend', config.get('reasoner', '?')))}",
        f"detector {_e(info.get('detector', config.get('detector', '?')))}",
        f"{len(view.prompts)} prompts",
        f"{len(view.triplets)} triplets",
        f"{t1 - t0:.1f} s of recording",
    ]
    return f"<h1>carma run {_e(view.name)}</h1><div class=sub>{' · '.join(bits)}</div>"


def _problems(view: RunView) -> str:
    if not view.problems:
        return ""
    items = "".join(f"<li>{_e(p)}</li>" for p in view.problems)
    return f'<ul class="problems" id="problems">{items}</ul>'


def _scores(view: RunView) -> str:
    if view.events is None:
        return '<div id="scores" class="sub">Not scored: no ground-truth timeline for this run.</div>'
    c = view.events.counts
    roles = " ".join(f"{_e(r)} {rc.f1:.3f}" for r, rc in view.events.per_role.items())
    seq = f"{view.sequence_accuracy:.3f}" if view.sequence_accuracy is not None else "-"
    return (
        '<table class="scores" id="scores"><tr>'
        f'<td>event F1 <span class="big" id="f1">{c.f1:.3f}</span></td>'
        f"<td>precision {c.precision:.3f}</td><td>recall {c.recall:.3f}</td>"
        f"<td>tp {c.tp} · fp {c.fp} · fn {c.fn}</td><td>sequence accuracy {seq}</td></tr>"
        f'<tr><td colspan=5 class="sub">vs ground_truth.json, ±{view.events.tolerance:g} s as '
        f"<code>carma eval events</code> · F1 per role: {roles}</td></tr></table>"
    )


def _timelines(view: RunView, images: Mapping[int, _Images]) -> str:
    t0, t1 = view.time_range
    legend = (
        '<div class="legend sub">'
        + "".join(f"<span>{_tag(k, v)}</span>" for k, v in _OUTCOME_COLOURS.items() if k != "unchanged")
        + " prompts · triplets and ground truth: "
        + "".join(f"<span>{_tag(k, v)}</span>" for k, v in _STATUS_COLOURS.items())
        + "</div>"
    )
    sections = [legend]
    for person in view.persons:
        prompts = [p for p in view.prompts if p.person == person]
        trips = [(i, m) for i, m in enumerate(view.triplets) if m.event.actor == person]
        gts = [(i, m) for i, m in enumerate(view.ground_truth) if m.event.actor == person]
        held = ""
        if view.memory is not None:
            objs = view.memory.held_by(person)
            held = f" · holds {', '.join(objs)} at the end" if objs else " · holds nothing at the end"
        sections.append(
            f'<h2 id="person-{_e(person)}">person {_e(person)}</h2>'
            f'<div class="sub">{len(prompts)} prompts · {len(trips)} triplets · {len(gts)} ground-truth events'
            f"{_e(held)}</div>"
        )
        sections.append(_svg(view, prompts, trips, gts, t0, t1))
        sections.append(_prompt_list(view, prompts, images))
    return "\n".join(sections)


def _svg(
    view: RunView,
    prompts: list[PromptRecord],
    trips: list[tuple[int, MarkedEvent]],
    gts: list[tuple[int, MarkedEvent]],
    t0: float,
    t1: float,
) -> str:
    span = t1 - t0
    # Long runs get a wider timeline that scrolls, so marks a quarter second apart stay apart.
    width, left, right = max(1000, round(span * PX_PER_S)), 110, 12

    def x(t: float) -> float:
        return round(left + (t - t0) / span * (width - left - right), 1)

    rows = {"prompts": 30, "triplets": 70, "ground truth": 110}
    size = "" if width == 1000 else f' style="width:{width}px"'
    out = [
        f'<div class="tlbox"><svg class="tl" viewBox="0 0 {width} 150"{size} '
        'xmlns="http://www.w3.org/2000/svg" font-size="12">'
    ]
    for name, y in rows.items():
        out.append(f'<text x="4" y="{y + 4}">{name}</text>')
        out.append(f'<line x1="{left}" x2="{width - right}" y1="{y}" y2="{y}" stroke="#e0e0e0"/>')
    step = _tick_step(span)
    tick = 0.0
    while tick <= span + 1e-9:
        xt = x(t0 + tick)
        out.append(f'<line x1="{xt}" x2="{xt}" y1="128" y2="134" stroke="#888"/>')
        out.append(f'<text x="{xt}" y="146" text-anchor="middle" fill="#5f6368">{tick:g} s</text>')
        tick += step
    # matched pairs joined, so a late or early triplet shows how far off it was
    for _, g in gts:
        if g.other_t is not None:
            out.append(
                f'<line x1="{x(g.event.t)}" y1="{rows["ground truth"]}" x2="{x(g.other_t)}" '
                f'y2="{rows["triplets"]}" stroke="#1b7f3b" stroke-dasharray="3,2"/>'
            )
    for p in prompts:
        colour = _OUTCOME_COLOURS.get(p.outcome, "#5f6368")
        what = p.answer.describe() if p.answer else (p.error or "no answer")
        title = f"{p.t - t0:.2f} s prompt #{p.index}: {p.outcome} · {what}"
        out.append(
            f'<a href="#p{p.index}" data-d="p{p.index}" class="pm"><title>{_e(title)}</title>'
            f'<rect x="{x(p.t) - 2}" y="{rows["prompts"] - 10}" width="4" height="20" fill="{colour}"/></a>'
        )
    for i, m in trips:
        title = f"{m.event.t - t0:.2f} s triplet: {m.event.triplet.describe()} ({m.status})"
        out.append(
            f'<a href="#t{i}" data-d="t{i}" class="tm"><title>{_e(title)}</title>'
            f'<circle cx="{x(m.event.t)}" cy="{rows["triplets"]}" r="7" fill="{_STATUS_COLOURS[m.status]}"/></a>'
        )
        # neighbours alternate above and higher up, so that two close marks' labels do not overlap
        out.append(_mark_label(x(m.event.t), rows["triplets"] - (11 if i % 2 == 0 else 20), m, "mlt"))
    for i, m in gts:
        gx, gy = x(m.event.t), rows["ground truth"]
        title = f"{m.event.t - t0:.2f} s ground truth: {m.event.triplet.describe()} ({m.status})"
        out.append(
            f'<a href="#g{i}" data-d="g{i}" class="gm"><title>{_e(title)}</title>'
            f'<path d="M{gx} {gy - 8}L{gx + 8} {gy}L{gx} {gy + 8}L{gx - 8} {gy}Z" '
            f'fill="{_STATUS_COLOURS[m.status]}"/></a>'
        )
        out.append(_mark_label(gx, gy - 11 if i % 2 == 0 else gy + 15, m, "mlg"))
    out.append("</svg></div>")
    return "".join(out)


def _mark_label(x: float, y: float, m: MarkedEvent, kind: str) -> str:
    """A triplet's or event's mark says what it is without a hover: ``place_down o2→o5``."""
    tr = m.event.triplet

    def short(obj: str) -> str:
        return obj.replace("object_", "o")

    text = f"{tr.action} {short(tr.object)}" + (f"→{short(tr.on)}" if tr.on else "")
    return f'<text class="{kind}" x="{x}" y="{y}" text-anchor="middle" font-size="9" fill="#3c4043">{_e(text)}</text>'


def _object_thumbs(view: RunView) -> dict[str, str]:
    """A small picture of every known object (Memory's crop, else the scene's or the run's
    ``object_images/``), as a data URI, to show beside its name."""
    import cv2

    found: dict[str, bytes] = {}
    if view.memory is not None:
        found.update({o.object_id: o.crop_jpeg for o in view.memory.objects if o.crop_jpeg})
    folders = []
    if view.scene is not None:
        folders.append(view.scene.root / "object_images")
    config = view.info.get("config")
    if isinstance(config, dict) and config.get("objects"):
        folders.append(Path(str(config["objects"])))
    for folder in folders:
        if folder.is_dir():
            for path in sorted(folder.iterdir()):
                if path.suffix.lower() in (".jpg", ".jpeg", ".png") and path.is_file():
                    found.setdefault(path.stem, path.read_bytes())
    thumbs = {}
    for name, data in found.items():
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            continue
        h, w = image.shape[:2]
        small = cv2.resize(image, (max(1, round(w * THUMB_PX / h)), THUMB_PX), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if ok:
            thumbs[name] = _data_uri(buf.tobytes())
    return thumbs


def _named(obj: str, thumbs: Mapping[str, str]) -> str:
    """An object's name with its picture beside it."""
    if not obj:
        return ""
    img = f'<img class="thumb" alt="" src="{thumbs[obj]}">' if obj in thumbs else ""
    return f'<span class="obj">{img}{_e(obj)}</span>'


def _triplet_table(view: RunView, thumbs: Mapping[str, str]) -> str:
    """Every triplet of the run, in time order, in one plain table (as ``carma run`` prints it)."""
    t0 = view.time_range[0]
    rows = []
    for i, m in sorted(enumerate(view.triplets), key=lambda im: (im[1].event.t, im[0])):
        tt, tr = m.event, m.event.triplet
        on = f"{_e(tr.relation)} {_named(tr.on, thumbs)}" if tr.on else ""
        rows.append(
            f'<tr id="row-t{i}"><td><a href="#t{i}" data-d="t{i}">{tt.t - t0:.2f}</a></td><td>{_e(tt.t)}</td>'
            f"<td>{_e(tt.actor)}</td><td>{_e(tr.action)}</td><td>{_named(tr.object, thumbs)}</td><td>{on}</td>"
            f"<td>{_e(tr.receiver)}</td><td>{'yes' if tr.robot_interaction else ''}</td><td>{_e(m.status)}</td></tr>"
        )
    legend = " ".join(_named(name, thumbs) for name in sorted(thumbs))
    return (
        f'<h2 id="triplets">The run\'s triplets ({len(view.triplets)})</h2>'
        f'<div class="sub objects">objects: {legend or "-"}</div>'
        '<table class="triplets"><tr><th>t (s)</th><th>t (epoch s)</th><th>actor</th><th>action</th>'
        "<th>object</th><th>on / in</th><th>receiver</th><th>robot</th><th>vs ground truth</th></tr>"
        f"{''.join(rows)}</table>"
    )


def _tick_step(span: float) -> float:
    for step in (0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1200, 3600):
        if span / step <= 12:
            return float(step)
    return span / 10


def _prompt_list(view: RunView, prompts: list[PromptRecord], images: Mapping[int, _Images]) -> str:
    t0 = view.time_range[0]
    rows = []
    for p in prompts:
        thumb = images[p.index].thumb
        img = (
            f'<img loading="lazy" alt="image_{max(0, p.images - 1)}" src="{thumb}">'
            if thumb
            else '<span class="sub">no image</span>'
        )
        what = p.answer.describe() if p.answer else (p.error or "")
        rows.append(
            f'<tr data-d="p{p.index}"><td><a href="#p{p.index}">{p.t - t0:.2f} s</a></td><td>{img}</td>'
            f"<td>{_tag(p.outcome, _OUTCOME_COLOURS.get(p.outcome, '#5f6368'))}</td><td>{_e(what)}</td>"
            f"<td>{p.latency_s:.2f} s</td></tr>"
        )
    return (
        '<div class="plist"><table><tr><th>t</th><th>last image</th><th>outcome</th><th>answer</th>'
        f"<th>latency</th></tr>{''.join(rows)}</table></div>"
    )


@dataclass(frozen=True)
class _Images:
    """A prompt's pictures as the page carries them."""

    thumb: str | None = None  # data URI of the newest person crop, small
    person: str | None = None  # data URI of the mosaic's person tiles (or of the whole mosaic)
    strip: str | None = None  # id of the shared template with the object tiles, when split off
    widths: tuple[int, int] = (0, 0)  # natural widths of strip and person part
    problem: str | None = None


class _MosaicCutter:
    """Cuts each prompt mosaic into the object tiles, the same in every prompt of a run and so
    kept once in the page, and the person tiles, kept per prompt; and a thumbnail.

    A mosaic whose layout is not the pipeline's, or whose number of object tiles is unknown
    (a run that did not record captions), is kept whole.
    """

    def __init__(self) -> None:
        self.strips: list[tuple[np.ndarray, str, str]] = []  # (small grey copy, id, data URI)

    def templates(self) -> list[str]:
        return [
            f'<template id="{sid}"><img class="strip" alt="object tiles" src="{uri}"></template>'
            for _, sid, uri in self.strips
        ]

    def cut(self, p: PromptRecord, path: Path | None) -> _Images:
        import cv2

        if path is None:
            return _Images()
        try:  # a mosaic of 30000² must not decode to 2.7 GB: pixels checked from its header first
            raw = read_untrusted(path)
            image = decode_image(raw, path)
        except CarmaError as e:
            return _Images(problem=f"prompt image unreadable: {e}")
        if image is None:
            return _Images(problem=f"prompt image does not decode: {path}")
        h, w = image.shape[:2]
        laid_out = p.images > 0 and w == p.images * (_TILE + _GAP) and h > _CAPTION
        thumb = image
        if laid_out:
            x = (p.images - 1) * (_TILE + _GAP)
            thumb = image[: h - _CAPTION, x : x + _TILE]
        scale = THUMB_HEIGHT / thumb.shape[0]
        small = cv2.resize(thumb, (max(1, round(thumb.shape[1] * scale)), THUMB_HEIGHT), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 70])
        thumb_uri = _data_uri(buf.tobytes()) if ok else None
        objects = sum(1 for c in p.captions if not c.startswith("image_"))
        if not laid_out or not p.captions or not 0 < objects < p.images:
            return _Images(thumb=thumb_uri, person=_data_uri(raw), widths=(0, w))
        cut = objects * (_TILE + _GAP)
        strip_id = self._strip(image[:, :cut])
        ok, buf = cv2.imencode(".jpg", image[:, cut:], [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            return _Images(thumb=thumb_uri, person=_data_uri(raw), widths=(0, w))
        return _Images(thumb=thumb_uri, person=_data_uri(buf.tobytes()), strip=strip_id, widths=(cut, w - cut))

    def _strip(self, part: np.ndarray) -> str:
        """The id of a stored strip showing the same tiles as ``part`` (JPEG noise aside), or a new one."""
        import cv2

        grey = cv2.resize(cv2.cvtColor(part, cv2.COLOR_BGR2GRAY), None, fx=0.25, fy=0.25).astype(np.float32)
        for known, sid, _ in self.strips:
            if known.shape == grey.shape and float(np.abs(known - grey).mean()) < 3.0:
                return sid
        ok, buf = cv2.imencode(".jpg", part, [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            raise CarmaError("JPEG encoding of the object tiles failed")
        sid = f"s{len(self.strips)}"
        self.strips.append((grey, sid, _data_uri(buf.tobytes())))
        return sid


def _rows(pairs: Iterable[tuple[str, Any]]) -> str:
    return "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in pairs)


def _prompt_template(view: RunView, p: PromptRecord, images: _Images) -> str:
    t0 = view.time_range[0]
    if images.person is not None:
        total = sum(images.widths)
        strip = (
            f'<span data-strip="{images.strip}" style="width:{100 * images.widths[0] / total:.3f}%"></span>'
            if images.strip
            else ""
        )
        mosaic = (
            f'<div class="mosaic">{strip}<img class="person" alt="prompt mosaic" '
            f'style="width:{100 * images.widths[1] / total:.3f}%" src="{images.person}"></div>'
        )
    elif images.problem:
        mosaic = f'<p class="problems">{_e(images.problem)}</p>'
    else:
        mosaic = '<p class="sub missing">prompt image missing (--no-save-prompts, or the image budget was used up)</p>'
    written = [m for m in view.triplets if m.prompt == p.index]
    captions = (
        "<ol start=0>" + "".join(f"<li>{_e(c)}</li>" for c in p.captions) + "</ol>"
        if p.captions
        else '<span class="sub">not recorded by this run (the mosaic shows them)</span>'
    )
    confidence = f"{p.confidence:.3f}" if p.confidence is not None else "-"
    fields = [
        ("outcome", _tag(p.outcome, _OUTCOME_COLOURS.get(p.outcome, "#5f6368"))),
        ("answer", f'<span class="answer">{_e(p.answer.describe()) if p.answer else "-"}</span>'),
        ("confidence", _e(confidence)),
        ("reason", _e(p.evidence.get("reason", "-"))),
        ("grounding", _e(view.grounding(p) or ("accepted" if p.outcome == "written" else "-"))),
        (
            "written",
            ", ".join(f"{_e(m.event.triplet.describe())} {_tag(m.status, _STATUS_COLOURS[m.status])}" for m in written)
            or "-",
        ),
        ("latency", f"{p.latency_s:.3f} s"),
        ("tokens", f"{p.tokens_in} in · {p.tokens_out} out"),
        ("images", str(p.images)),
        ("attempts", f"{p.attempts}" + (" (cached)" if p.cached else "")),
        ("failure", f'<span class="error">{_e(p.error)}</span>' if p.error else "-"),
        ("frame", f"{p.frame} · t = {p.t:.3f} ({p.t - t0:.2f} s)"),
        ("content key", f"<code>{_e(p.key[:16])}</code>"),
    ]
    evidence = (
        f"<details open><summary>evidence</summary><pre>{_e(json.dumps(dict(p.evidence), indent=1))}</pre></details>"
        if p.evidence
        else ""
    )
    return (
        f'<template id="p{p.index}"><div class="prompt" data-prompt="{p.index}">'
        f"<h3>prompt #{p.index} · person {_e(_short(p.person))} · {p.t - t0:.2f} s</h3>{mosaic}"
        f"<table>{_rows(fields)}</table><h3>captions</h3>{captions}{evidence}</div></template>"
    )


def _event_template(view: RunView, i: int, m: MarkedEvent, kind: str, thumbs: Mapping[str, str]) -> str:
    t0 = view.time_range[0]
    what = "triplet" if kind == "t" else "ground-truth event"
    other = "ground truth" if kind == "t" else "triplet"
    fields = [
        ("event", _e(m.event.triplet.describe())),
        ("objects", " ".join(_named(o, thumbs) for o in (m.event.triplet.object, m.event.triplet.on) if o) or "-"),
        ("status", _tag(m.status, _STATUS_COLOURS[m.status])),
        ("time", f"{m.event.t:.3f} ({m.event.t - t0:.2f} s)"),
        (
            f"matched {other}",
            f"{m.other_t - t0:.2f} s (Δ {abs(m.other_t - m.event.t):.2f} s)" if m.other_t is not None else "-",
        ),
    ]
    links = []
    if m.prompt is not None:
        links.append(f'<a href="#p{m.prompt}" data-d="p{m.prompt}">the prompt that wrote it (#{m.prompt})</a>')
    else:
        near = [p for p in view.prompts if p.person == m.event.actor and abs(p.t - m.event.t) <= 5.0]
        if near:
            links.append(
                "prompts within ±5 s: "
                + " ".join(f'<a href="#p{p.index}" data-d="p{p.index}">{p.t - t0:.2f} s</a>' for p in near)
            )
    return (
        f'<template id="{kind}{i}"><div class="event"><h3>{what} · person {_e(_short(m.event.actor))}</h3>'
        f"<table>{_rows(fields)}</table><p>{' '.join(links)}</p></div></template>"
    )


def _memory(view: RunView) -> str:
    if view.memory is None:
        return '<h2 id="memory">Memory at the end</h2><p class="sub">Memory not available (see above).</p>'
    mem = view.memory
    rows = []
    for o in mem.objects:
        crop = f'<img class="crop" alt="{_e(o.object_id)}" src="{_data_uri(o.crop_jpeg)}">' if o.crop_jpeg else ""
        last = f"{_e(o.last.triplet.describe())} by {_e(_short(o.last.actor))}" if o.last else "-"
        rows.append(
            f'<tr class="object" data-object="{_e(o.object_id)}"><td>{crop}</td><td>{_e(o.object_id)}</td>'
            f"<td>{_e(o.holder or '-')}</td><td>{_e(o.support or '-')}</td><td>{last}</td></tr>"
        )
    persons = "".join(f"<li>{_e(p)}: holds {_e(', '.join(mem.held_by(p)) or 'nothing')}</li>" for p in mem.persons)
    return (
        f'<h2 id="memory">Memory at the end</h2><div class="sub">{_e(mem.url)} · {mem.triplets} triplets stored</div>'
        "<table><tr><th>crop</th><th>object</th><th>held by</th><th>on / in</th><th>because</th></tr>"
        f"{''.join(rows)}</table><ul>{persons}</ul>"
    )


def _configuration(view: RunView) -> str:
    info = view.info
    config = section(info, "config")
    top = [(k, _e(info[k])) for k in ("carma_version", "run_id", "scene", "backend", "detector") if k in info]
    top.append(("read from", _e(view.source)))
    counts: Mapping[str, Any] = section(info, "counts")
    timings = section(info, "timings")
    if not counts:
        outcomes: dict[str, int] = {}
        for p in view.prompts:
            outcomes[p.outcome] = outcomes.get(p.outcome, 0) + 1
        counts = {"prompts": len(view.prompts), **{f"outcome_{k}": v for k, v in sorted(outcomes.items())}}
    return (
        '<h2 id="configuration">Configuration, backend and counts</h2><div class="layout">'
        f"<table>{_rows(top)}{_rows((k, _e(v)) for k, v in config.items())}</table>"
        f'<table id="counts">{_rows((k, _e(v)) for k, v in counts.items())}</table>'
        f"<table>{_rows((k, _e(v)) for k, v in timings.items())}</table></div>"
    )
