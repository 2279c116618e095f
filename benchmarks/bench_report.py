"""Benchmark ``carma report`` over the whole public dataset (16 scenes x 9 run families).

    python benchmarks/bench_report.py [--data DIR] [--repeat N]

Measures (1) the library call alone: open the scenes, read every run folder and timeline,
score every (scene, run folder) pair at 5 s and 1 s, and aggregate per task group
(``carma.evaluation.report.score_dataset``), in a fresh process each time so nothing is
cached; (2) the whole command ``carma report DATA --json`` including Python start-up and
imports. Both pinned to one core (``taskset -c 0`` where available). Aim: < 10 s.
Writes benchmarks/results/report.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

LIBRARY = """
import sys, time
t0 = time.perf_counter()
from pathlib import Path
from carma.datasets import CarmaScene, find_scenes
from carma.evaluation.report import score_dataset
scenes = [CarmaScene.open(p, need_frames=False) for p in find_scenes(Path(sys.argv[1]))]
reports = score_dataset(scenes, (5.0, 1.0))
folders = sum(s.folders for s in reports[0].overall.values())
print(time.perf_counter() - t0, len(scenes), folders)
"""


def _one_core() -> list[str]:
    return ["taskset", "-c", "0"] if shutil.which("taskset") else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get("CARMA_DATA", "../shared/datasets/carma")))
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "report.md")
    args = parser.parse_args()
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    lib: list[float] = []
    scenes = folders = 0
    for _ in range(args.repeat):
        proc = subprocess.run(
            [*_one_core(), sys.executable, "-c", LIBRARY, str(args.data)],
            capture_output=True,
            text=True,
            check=True,
            env=env,
        )
        seconds, scenes_s, folders_s = proc.stdout.split()
        lib.append(float(seconds))
        scenes, folders = int(scenes_s), int(folders_s)
    cmd: list[float] = []
    for _ in range(args.repeat):
        start = time.perf_counter()
        subprocess.run(
            [*_one_core(), sys.executable, "-m", "carma", "-q", "report", str(args.data), "--json"],
            capture_output=True,
            check=True,
            env=env,
        )
        cmd.append(time.perf_counter() - start)
    rows = [
        ("score_dataset (read + score at 5 s and 1 s + groups)", lib),
        ("`carma report DATA --json` (whole command, start-up included)", cmd),
    ]
    lines = [
        f"Whole public dataset: {scenes} scenes, {folders} run folders (families x scenes), one core, "
        f"{args.repeat} fresh processes each.",
        "",
        "| measure | median | max | aim |",
        "| --- | --- | --- | --- |",
    ]
    lines += [f"| {name} | {statistics.median(v):.2f} s | {max(v):.2f} s | < 10 s |" for name, v in rows]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
