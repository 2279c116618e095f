"""The pipeline re-derives the paper by replaying the published GPT-4o answers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.cli import cli
from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.errors import ConfigError
from carma.evaluation import task_success_rate
from carma.pipeline import run_pipeline
from carma.runfolder import parse_result_name

PUBLISHED_TSR = {
    Configuration.SAMPLING_PREV: 0.529,
    Configuration.TRIGGER_PREV: 0.556,
    Configuration.TRIGGER: 0.667,
    Configuration.TRIGGER_LABEL_PREV: 0.455,
}


def _config(scene_dir: Path, cfg: Configuration, out: Path, **kw: object) -> RunConfig:
    return RunConfig(
        scene=scene_dir,
        configuration=cfg,
        reasoner=f"replay:{scene_dir / 'runs' / cfg.folder}",
        out=out,
        # the paper's write rule: what the published runs wrote
        **{"write_rule": "answer-changes", **kw},  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("cfg", list(Configuration))
def test_replay_reproduces_published_tsr_and_prompt_frames(scene_dir: Path, tmp_path: Path, cfg: Configuration) -> None:
    out = tmp_path / cfg.value
    result = run_pipeline(_config(scene_dir, cfg, out))
    tsr = task_success_rate(out, scene_dir / "ground_truth" / cfg.folder)
    assert abs(tsr.tsr - PUBLISHED_TSR[cfg]) <= 0.06
    # every published result frame that exists in this copy was prompted, and written
    existing = {round(f.timestamp, 6) for f in CarmaScene.open(scene_dir).frames}
    published = {round(parse_result_name(p.name)[0], 6) for p in (scene_dir / "runs" / cfg.folder).glob("*.json")}
    prompted = {round(p.t, 6) for p in result.prompts}
    written = {round(t.t, 6) for t in result.triplets}
    assert published & existing <= prompted
    assert written == published & existing
    # the prompts are exactly the configuration's frames: triggers, or every 4th frame
    frames = list(CarmaScene.open(scene_dir).iter_frames())
    if cfg.use_trigger:
        expected = {round(f.timestamp, 6) for f in frames if f.persons[0].trigger}
    else:
        expected = {round(f.timestamp, 6) for f in frames if f.index % 4 == 0}
    assert prompted == expected
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["configuration"] == cfg.value
    assert run["counts"]["prompts"] == len(result.prompts) == len(run["prompts"])
    assert {"t", "person", "latency_s", "tokens_in", "images", "outcome"} <= set(run["prompts"][0])


def test_prompt_carries_previous_and_label_as_configured(scene_dir: Path, tmp_path: Path) -> None:
    seen: dict[Configuration, list[str]] = {}
    from carma.reasoner.replay import ReplayReasoner

    class Recording(ReplayReasoner):
        def answer(self, prompt):  # type: ignore[no-untyped-def]
            seen.setdefault(prompt.configuration, []).append(prompt.person_images[-1].caption)
            assert len(prompt.person_images) <= 4 and [o.caption for o in prompt.objects][:2] == [
                "object_1",
                "object_2",
            ]
            return super().answer(prompt)

    for cfg in (Configuration.TRIGGER, Configuration.TRIGGER_LABEL_PREV):
        reasoner = Recording(scene_dir / "runs" / cfg.folder)
        run_pipeline(_config(scene_dir, cfg, tmp_path / cfg.value), reasoner=reasoner)
    assert all(
        c.startswith("image_") and "previous" not in c and "currently" not in c for c in seen[Configuration.TRIGGER]
    )
    later = seen[Configuration.TRIGGER_LABEL_PREV][5:]
    assert all("person currently" in c and "previous action was" in c for c in later)


def test_existing_out_is_not_overwritten_and_resume_completes(scene_dir: Path, tmp_path: Path) -> None:
    cfg = Configuration.TRIGGER_PREV
    out = tmp_path / "run"
    full = run_pipeline(_config(scene_dir, cfg, out))
    files = sorted(p.name for p in out.glob("*_id_*.json"))
    with pytest.raises(ConfigError, match="already holds a run"):
        run_pipeline(_config(scene_dir, cfg, out))
    # simulate an interrupted run: keep only the first half of the journal and results
    journal = (out / "prompts.jsonl").read_text().splitlines()
    (out / "prompts.jsonl").write_text("\n".join(journal[: len(journal) // 2]) + '\n{"torn')
    for name in files[len(files) // 2 :]:
        (out / name).unlink()
    resumed = run_pipeline(_config(scene_dir, cfg, out, resume=True))
    assert sorted(p.name for p in out.glob("*_id_*.json")) == files
    assert [t.triplet for t in resumed.triplets] == [t.triplet for t in full.triplets]
    assert len((out / "prompts.jsonl").read_text().splitlines()) == len(full.prompts)  # torn line dropped, none doubled
    with pytest.raises(ConfigError, match="configuration"):
        run_pipeline(_config(scene_dir, Configuration.TRIGGER, out, resume=True))


def test_cli_run_prints_triplets_and_score(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    replay = scene_dir / "runs" / "False-True-False"
    code = cli(
        [
            "run",
            str(scene_dir),
            "--config",
            "3",
            "--reasoner",
            f"replay:{replay}",
            "--out",
            str(tmp_path / "o"),
            "--write-rule",
            "answer-changes",  # TSR scores the answers as the paper's rule writes them
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["tsr"]["tsr"] == pytest.approx(0.667, abs=0.06)
    assert summary["events"]["tp"] == 5
    assert len(summary["triplets"]) == summary["counts"]["triplets"] == 17
