"""See a run: an HTML report, a timeline picture, an annotated video, a rerun recording.

Example::

    from carma.view import build_report, load_run, timeline_png, write_rerun, write_video

    report = build_report("out/demo")                 # out/demo/report.html
    view = load_run("out/demo")
    timeline_png(view, "timeline.png")
    write_video(view, "run.mp4")                      # extra carma-hri[view]
    write_rerun(view, "run.rrd")                      # extra carma-hri[rerun]

``carma view OUT [--scene SCENE_DIR] [--video FILE.mp4] [--rerun FILE.rrd] [--png FILE.png]``
is the same from the shell.
"""

from carma.runfolder import PromptRecord
from carma.view.recording import write_rerun
from carma.view.report import REPORT_FILE, build_report, render, write_report
from carma.view.run import MarkedEvent, MemoryEnd, ObjectEnd, RunView, load_run
from carma.view.timeline import timeline_png
from carma.view.video import write_video

__all__ = [
    "REPORT_FILE",
    "MarkedEvent",
    "MemoryEnd",
    "ObjectEnd",
    "PromptRecord",
    "RunView",
    "build_report",
    "load_run",
    "render",
    "timeline_png",
    "write_report",
    "write_rerun",
    "write_video",
]
