"""See a run: an HTML report, a timeline picture, an annotated video, a rerun recording.

Example::

    from carma.view import build_report, load_run, timeline_png

    report = build_report("out/demo")                 # out/demo/report.html
    timeline_png(load_run("out/demo"), "timeline.png")

``carma view OUT [--scene SCENE_DIR] [--video FILE.mp4] [--rerun FILE.rrd] [--png FILE.png]``
is the same from the shell.
"""

from carma.view.report import REPORT_FILE, build_report, render, write_report
from carma.view.run import MarkedEvent, MemoryEnd, ObjectEnd, PromptEntry, RunView, load_run

__all__ = [
    "REPORT_FILE",
    "MarkedEvent",
    "MemoryEnd",
    "ObjectEnd",
    "PromptEntry",
    "RunView",
    "build_report",
    "load_run",
    "render",
    "write_report",
]
