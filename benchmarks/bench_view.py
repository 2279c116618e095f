"""How ``carma view``'s report scales: a real run repeated to thousands of prompts.

    python benchmarks/bench_view.py --run out/demo                 # out/demo: carma run ... --save-prompts
    python benchmarks/bench_view.py --run out/demo --prompts 3000 --screenshot docs/view-report.png

The long run is the real one laid end to end (its prompts, mosaics, triplets and Memory,
shifted in time by the run's length per copy; mosaics are hard links, so nothing is
re-encoded). Measured: building the report (read + render + write), its size, and in
Debian's headless Chromium (network cut off, as in the tests) the time until the page has
loaded and the time from a click on a prompt to its mosaic being decoded. ``--screenshot``
saves the original run's report with a written prompt opened (the README's picture).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "view"))

from browser import offline_chromium, remote, requested_urls

from carma.runfolder import parse_result_name, result_name
from carma.view import load_run, write_report


def repeat_run(run: Path, target: Path, prompts: int) -> Path:
    """``run`` laid end to end until it has ``prompts`` prompts (see the module docstring)."""
    info = json.loads((run / "run.json").read_text())
    rows = info["prompts"]
    span = max(r["t"] for r in rows) - min(r["t"] for r in rows) + 5.0
    target.mkdir(parents=True)
    (target / "prompts").mkdir()
    for name in ("memory.db", "grounding.jsonl"):
        if (run / name).exists():
            shutil.copy2(run / name, target / name)
    out_rows = []
    copies = -(-prompts // len(rows))
    for k in range(copies):
        dt = k * span
        for r in rows:
            if len(out_rows) == prompts:
                break
            row = dict(r, t=r["t"] + dt)
            out_rows.append(row)
            src = run / "prompts" / result_name(r["t"], r["person"], "jpg")
            if src.exists():
                (target / "prompts" / result_name(row["t"], r["person"], "jpg")).hardlink_to(src)
        for path in run.glob("*_id_*.json"):
            t, person = parse_result_name(path.name)
            shutil.copy2(path, target / result_name(t + dt, person))
    info["prompts"] = out_rows
    info["config"]["out"] = str(target)
    (target / "run.json").write_text(json.dumps(info))
    return target


def measure(run: Path, profile: Path) -> dict[str, float]:
    from selenium.webdriver.common.by import By

    t = time.perf_counter()
    view = load_run(run)
    report = write_report(view, run / "report.html")
    build = time.perf_counter() - t
    index = next(p.index for p in reversed(view.prompts) if p.outcome == "written")
    with offline_chromium(profile) as driver:
        requested_urls(driver)
        t = time.perf_counter()
        driver.get(report.resolve().as_uri())
        load = time.perf_counter() - t
        t = time.perf_counter()
        driver.find_element(By.CSS_SELECTOR, f'svg a[data-d="p{index}"]').click()
        driver.execute_script(
            "var i=document.querySelector('#detail .mosaic img.person');return i.decode().then(()=>i.naturalWidth)"
        )
        click = time.perf_counter() - t
        leaks = remote(requested_urls(driver))
    if leaks:
        raise SystemExit(f"the report asked the network for {leaks}")
    return {
        "prompts": len(view.prompts),
        "build_s": build,
        "size_mib": report.stat().st_size / 2**20,
        "load_s": load,
        "click_s": click,
    }


def screenshot(run: Path, path: Path, profile: Path) -> None:
    from selenium.webdriver.common.by import By

    view = load_run(run)
    report = write_report(view, run / "report.html")
    index = next(p.index for p in view.prompts if p.outcome == "written")
    with offline_chromium(profile, width=1500, height=900) as driver:
        driver.get(report.resolve().as_uri())
        driver.find_element(By.CSS_SELECTOR, f'svg a[data-d="p{index}"]').click()
        driver.execute_script("return document.querySelector('#detail .mosaic img.person').decode()")
        path.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(path))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="a carma run folder made with --save-prompts")
    parser.add_argument("--prompts", type=int, nargs="+", default=[32, 1000, 3000])
    parser.add_argument("--screenshot", type=Path, help="also save a screenshot of the run's report here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print("| prompts | build (s) | report (MiB) | Chromium load (s) | click → mosaic (s) |")
        print("| --- | --- | --- | --- | --- |")
        for n in args.prompts:
            run = repeat_run(args.run, Path(tmp) / f"run{n}", n)
            m = measure(run, Path(tmp) / f"profile{n}")
            print(
                f"| {m['prompts']:.0f} | {m['build_s']:.2f} | {m['size_mib']:.1f} | {m['load_s']:.2f} | "
                f"{m['click_s']:.3f} |",
                flush=True,
            )
            shutil.rmtree(run)
        if args.screenshot:
            screenshot(args.run, args.screenshot, Path(tmp) / "profile-shot")
            print(f"screenshot {args.screenshot}")


if __name__ == "__main__":
    main()
