"""The run as a rerun recording (``.rrd``, extra ``carma-hri[rerun]``): open it with ``rerun FILE.rrd``.

On the ``time`` timeline (the recording's clock) and the ``frame`` sequence: per person the
crop (``persons/<id>/crop``), its pose keypoints and skeleton
(``persons/<id>/crop/pose``, ``…/crop/skeleton``), the boxes of the objects the person holds
(``persons/<id>/crop/held``), and text logs of the prompts, the written triplets and the
ground-truth events with how event matching judged them (``persons/<id>/prompts``,
``…/triplets``, ``…/ground_truth``). The objects' reference crops are static under
``objects/<id>``, the scores under ``run``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.files import PRIVATE_MODE, create_private
from carma.view.frames import looks
from carma.view.run import RunView

logger = logging.getLogger(__name__)

TIMELINE = "time"
SEQUENCE = "frame"


def _rerun() -> Any:
    try:
        import rerun as rr
    except ImportError as e:
        raise CarmaError(f"--rerun needs rerun-sdk: pip install 'carma-hri[rerun]' ({e})") from e
    return rr


def _path(person: str) -> str:
    return f"persons/{person}"


def write_rerun(view: RunView, path: str | Path, progress: Callable[[int, int], None] | None = None) -> Path:
    """Write ``view`` as a rerun recording to ``path``; returns the path.

    ``progress(done, total)`` is called after each recorded frame.
    """
    import cv2

    rr = _rerun()
    from carma.perception.pose import POSE_CONNECTIONS

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        create_private(path)  # person images: 0600 as every such file carma writes
    except OSError as e:
        raise CarmaError(f"{path}: cannot write ({e.strerror or e})") from e
    rec = rr.RecordingStream("carma", recording_id=view.name)
    rec.save(str(path))
    summary = [f"# carma run {view.name}", ""]
    if view.events is not None:
        c = view.events.counts
        summary.append(f"event F1 {c.f1:.3f} (tp {c.tp}, fp {c.fp}, fn {c.fn}; ±{view.events.tolerance:g} s)")
    summary += [f"- {p}" for p in view.problems]
    rec.log("run", rr.TextDocument("\n".join(summary), media_type=rr.MediaType.MARKDOWN), static=True)
    if view.scene is not None:
        for obj in view.scene.objects:
            ok, buf = cv2.imencode(".jpg", obj.image)
            if ok:
                rec.log(
                    f"objects/{obj.id}", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"), static=True
                )

    def at(t: float, frame: int | None = None) -> None:
        rec.set_time(TIMELINE, timestamp=t)
        if frame is not None:
            rec.set_time(SEQUENCE, sequence=frame)

    if view.scene is not None and view.scene.frames:
        for look in looks(view, progress):
            at(look.frame.timestamp, look.frame.index)
            for person in look.persons:
                base = _path(person.view.person_id)
                ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(person.view.crop))
                if ok:
                    rec.log(f"{base}/crop", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))
                if person.keypoints is not None and person.visible is not None:
                    xy, seen = person.keypoints, person.visible
                    ids = np.flatnonzero(seen)
                    # uint16 arrays: rerun 0.23 on numpy 1 fails to convert plain ints
                    rec.log(f"{base}/crop/pose", rr.Points2D(xy[ids], keypoint_ids=ids.astype(np.uint16), radii=2.0))
                    # the skeleton as line segments: rerun 0.23's AnnotationContext needs numpy 2
                    bones = [[xy[a], xy[b]] for a, b in POSE_CONNECTIONS if seen[a] and seen[b]]
                    rec.log(f"{base}/crop/skeleton", rr.LineStrips2D(bones))
                else:
                    rec.log(f"{base}/crop/pose", rr.Clear(recursive=False))
                    rec.log(f"{base}/crop/skeleton", rr.Clear(recursive=False))
                boxes = {obj: box for obj, box in person.held.items() if box is not None}
                rec.log(
                    f"{base}/crop/held",
                    rr.Boxes2D(
                        array=np.array(list(boxes.values()), np.float32).reshape(-1, 4),
                        array_format=rr.Box2DFormat.XYXY,
                        labels=[f"{obj} held" for obj in boxes],
                    ),
                )
                rec.log(f"{base}/label", rr.TextLog(f"{person.view.label}{' TRIGGER' if person.view.trigger else ''}"))
    for p in view.prompts:
        at(p.t, p.frame)
        answer = p.answer.describe() if p.answer else (p.error or "no answer")
        level = rr.TextLogLevel.ERROR if p.outcome == "failed" else rr.TextLogLevel.INFO
        rec.log(f"{_path(p.person)}/prompts", rr.TextLog(f"prompt #{p.index}: {answer} ({p.outcome})", level=level))
    for m in view.triplets:
        at(m.event.t)
        level = rr.TextLogLevel.WARN if m.status == "false" else rr.TextLogLevel.INFO
        rec.log(
            f"{_path(m.event.actor)}/triplets", rr.TextLog(f"{m.event.triplet.describe()} ({m.status})", level=level)
        )
    for g in view.ground_truth:
        at(g.event.t)
        level = rr.TextLogLevel.WARN if g.status == "missed" else rr.TextLogLevel.INFO
        rec.log(
            f"{_path(g.event.actor)}/ground_truth",
            rr.TextLog(f"{g.event.triplet.describe()} ({g.status})", level=level),
        )
    rec.flush(blocking=True)
    rec.disconnect()
    os.chmod(path, PRIVATE_MODE)
    logger.info("rerun recording %s", path)
    return path
