"""``carma.evaluation.prompts``: slicing the recorded prompt mosaics, the prompts built from
them, and scoring against the annotation and the published runs."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.errors import DatasetError
from carma.evaluation.prompts import is_correct, published_answers, recorded_prompts, score_prompts, slice_mosaic
from carma.reasoner import ObjectGallery, Prompt, build_prompt, encode_image
from carma.reasoner.base import Reasoner, ReasonerAnswer
from carma.types import Triplet

FOLDERS = ("False-False-True", "False-True-True", "False-True-False", "True-True-True")


def _tile(rng: np.random.Generator, h: int = 117, w: int = 128) -> np.ndarray:
    """A structured tile kept within 30..190, so no column is border-black or gap-white."""
    base = rng.integers(40, 120, size=(1, 1, 3)).astype(np.float32)
    ramp = np.linspace(0, 60, w, dtype=np.float32)[None, :, None]
    # Stripes every 8 px make a tile found 1 px off clearly worse than one found in place.
    stripes = 25 * ((np.arange(w) // 8) % 2)[None, :, None].astype(np.float32)
    return (base + ramp + stripes + rng.normal(0, 2, size=(h, w, 3))).clip(30, 190).astype(np.uint8)


def _dataset_layout(tiles: list[np.ndarray], caption_h: int = 60) -> np.ndarray:
    """Tiles in the dataset's layout: 2 px black border around each, white caption area."""
    h, w = tiles[0].shape[:2]
    canvas = np.full((h + 4 + caption_h, len(tiles) * (w + 4), 3), 255, np.uint8)
    canvas[: h + 4] = 0
    for i, tile in enumerate(tiles):
        x = i * (w + 4) + 2
        canvas[2 : 2 + h, x : x + w] = tile
        cv2.putText(canvas, f"object_{i}", (x, h + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1)
    return canvas


def _jpeg(image: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


# -- slicing -----------------------------------------------------------------------------


@pytest.mark.dataset
@pytest.mark.parametrize("folder", FOLDERS)
def test_every_recorded_mosaic_slices_into_objects_and_persons(scene_dir: Path, folder: str) -> None:
    scene = CarmaScene.open(scene_dir)
    frame_times = [f.timestamp for f in scene.frames]
    mosaics = sorted((scene_dir / "ground_truth" / folder).glob("*.jpg"))
    assert mosaics
    for path in mosaics:
        t = float(path.name.split("_id_")[0])
        # The window holds the last 4 crops; the scene's very first prompt has only its own.
        persons = min(4, 1 + sum(ft < t - 1e-4 for ft in frame_times))
        tiles = slice_mosaic(cv2.imread(str(path)), str(path))
        assert len(tiles) == len(scene.object_ids()) + persons, path.name
        # scene_009's tiles: 128 px wide, 117 px high (2 px black borders, 132 px per cell)
        assert {t.shape for t in tiles} == {(117, 128, 3)}, path.name


@pytest.mark.parametrize(
    ("layout", "dark_edge"),
    [
        ("dataset", False),  # black 2 px borders, captions below
        ("dataset", True),  # a tile whose right edge is as dark as the border (a dark jacket)
        ("carma", False),  # carma's own --save-prompts mosaic: white 4 px gaps
    ],
)
def test_composed_mosaic_round_trips(layout: str, dark_edge: bool) -> None:
    rng = np.random.default_rng(7)
    if layout == "dataset":
        tiles = [_tile(rng) for _ in range(9)]
        if dark_edge:
            tiles[6][:, -9:] = 5
        expected = tiles
        mosaic = _jpeg(_dataset_layout(tiles))
    else:
        gallery = ObjectGallery([(f"object_{i}", _tile(rng, 128, 128)) for i in range(1, 6)], width=128)
        crops = [encode_image(_tile(rng, 128, 128), 128, "image") for _ in range(4)]
        prompt = build_prompt(
            person_id="p",
            timestamp=1.0,
            configuration=Configuration.TRIGGER_LABEL_PREV,
            gallery=gallery,
            person_images=crops,
            previous=Triplet("hold", "object_1"),
            label="hold",
        )
        expected = [img.decode() for img in (*prompt.objects, *prompt.person_images)]
        mosaic = _jpeg(prompt.mosaic())
    got = slice_mosaic(mosaic, "composed")
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        assert a.shape == b.shape
        assert float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean()) < 3.0
        shifted = np.abs(a[:, 1:].astype(np.int16) - b[:, :-1].astype(np.int16)).mean()
        assert shifted > 3.0  # the test can tell a tile found 1 px off


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((50, 200, 3), np.uint8), "no tile row"),  # all black
        (np.full((50, 200, 3), 255, np.uint8), "no tile row"),  # all white
        (np.zeros((50, 200), np.uint8), "HxWx3"),  # grey image
    ],
)
def test_slicing_refuses_what_is_not_a_mosaic(image: np.ndarray, message: str) -> None:
    with pytest.raises(DatasetError, match=message):
        slice_mosaic(image, "x.jpg")


def test_tiles_of_unequal_width_are_refused() -> None:
    rng = np.random.default_rng(3)
    mosaic = _dataset_layout([_tile(rng) for _ in range(4)])
    mosaic[:121, 300:330] = 0  # a black bar splitting the third tile
    with pytest.raises(DatasetError, match=r"x\.jpg: tile \d at columns"):
        slice_mosaic(mosaic, "x.jpg")


# -- scoring -----------------------------------------------------------------------------

IDLE = Triplet.idle()


@pytest.mark.parametrize(
    ("answer", "truth", "match", "expected"),
    [
        (IDLE, [], "tsr", True),  # an empty annotation is idle
        (IDLE, [Triplet("idle", "object_1")], "tsr", True),  # idle is idle whatever it names
        (Triplet("grasp", "object_2"), [Triplet("pick_up", "object_2")], "tsr", True),  # synonym
        (Triplet("grasp", "object_2"), [Triplet("hold", "object_2")], "tsr", False),  # TSR: grasp != hold
        (Triplet("grasp", "object_2"), [Triplet("hold", "object_2")], "events", True),  # events: both hold
        (Triplet("place", "object_2", "object_5"), [Triplet("place_down", "object_2", "object_5")], "tsr", True),
        (Triplet("place_down", "object_2"), [Triplet("place_down", "object_2", "object_5")], "tsr", False),  # on
        (Triplet("hold", "object_1"), [Triplet("hold", "object_2")], "tsr", False),  # object
        (Triplet("hold", "object_1"), [Triplet("hold", "object_2"), Triplet("hold", "object_1")], "tsr", True),
        (Triplet("hold", "object_1"), [IDLE], "tsr", False),  # a non-idle answer to an idle prompt
        (None, [IDLE], "tsr", False),  # a failed backend is never right
    ],
)
def test_is_correct(answer: Triplet | None, truth: list[Triplet], match: str, expected: bool) -> None:
    assert is_correct(answer, truth, match) is expected  # type: ignore[arg-type]


class _Oracle(Reasoner):
    """A backend answering the annotation's first entry, recording what it was asked."""

    spec = "oracle"

    def __init__(self, truth: dict[float, Triplet]) -> None:
        self.truth = truth
        self.prompts: list[Prompt] = []

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        self.prompts.append(prompt)
        return ReasonerAnswer(triplet=self.truth[prompt.timestamp])


@pytest.mark.dataset
@pytest.mark.parametrize("folder", ["True-True-True", "False-True-False"])
def test_prompts_are_built_as_the_pipeline_builds_them(scene_dir: Path, folder: str) -> None:
    scene = CarmaScene.open(scene_dir)
    cfg = Configuration.parse(folder)
    recorded = recorded_prompts(scene, cfg)
    oracle = _Oracle({p.t: (p.truth[0] if p.truth else IDLE) for p in recorded})
    score = score_prompts(scene, cfg, oracle)
    assert score.correct == score.prompts == len(recorded) == len(oracle.prompts)
    assert [p.timestamp for p in oracle.prompts] == sorted(p.timestamp for p in oracle.prompts)
    written: list[Triplet] = []
    previous: Triplet | None = None
    for prompt, rec in zip(oracle.prompts, recorded, strict=True):
        assert prompt.object_ids == tuple(scene.object_ids())
        assert [img.caption for img in prompt.person_images][:-1] == [f"image_{i}" for i in range(3)]
        assert all(
            img.source is not None and img.source.shape == (117, 128, 3)
            for img in (*prompt.objects, *prompt.person_images)
        )
        last = prompt.person_images[-1].caption
        assert ("previous action was" in last) is (cfg.use_previous and previous is not None)
        # the label comes from person_actions/ (the first prompt's frame is missing there)
        assert ("person currently" in last) is (cfg.use_label and prompt.label is not None)
        assert [r.triplet for r in prompt.context["history"]] == written
        assert len(prompt.context["views"]) == len(prompt.person_images)
        answer = rec.truth[0] if rec.truth else IDLE
        if answer != previous:
            previous = answer
            if not answer.is_idle:
                written.append(answer)
    if cfg.use_label:
        labelled = [p.label for p in oracle.prompts]
        assert labelled[0] is None and labelled[1] == "place_down"  # 1742756709.61: the detector said place_down


@pytest.mark.dataset
def test_tile_transforms_change_what_is_asked(scene_dir: Path) -> None:
    # The person tiles and the object tiles each get their own transform, nothing else does.
    scene = CarmaScene.open(scene_dir)
    recorded = recorded_prompts(scene, "True-True-True")
    plain = _Oracle({p.t: IDLE for p in recorded})
    score_prompts(scene, "True-True-True", plain)
    turned = _Oracle({p.t: IDLE for p in recorded})
    score_prompts(scene, "True-True-True", turned, person_transform=lambda im: im[::-1].copy())
    flipped = _Oracle({p.t: IDLE for p in recorded})
    score_prompts(scene, "True-True-True", flipped, reference_transform=lambda im: 255 - im)
    for a, b, c in zip(plain.prompts, turned.prompts, flipped.prompts, strict=True):
        assert all(
            np.array_equal(x.source, y.source[::-1]) for x, y in zip(a.person_images, b.person_images, strict=True)
        )
        assert all(np.array_equal(x.source, y.source) for x, y in zip(a.objects, b.objects, strict=True))
        assert all(np.array_equal(255 - x.source, y.source) for x, y in zip(a.objects, c.objects, strict=True))
        assert all(np.array_equal(x.source, y.source) for x, y in zip(a.person_images, c.person_images, strict=True))


@pytest.mark.dataset
@pytest.mark.parametrize(
    ("folder", "correct"),
    [
        ("False-False-True", 9),
        ("False-True-True", 9),
        ("False-True-False", 11),
        ("True-True-True", 10),
    ],
)
def test_replaying_a_published_run_reproduces_its_own_count(scene_dir: Path, folder: str, correct: int) -> None:
    score = score_prompts(scene_dir, folder, f"replay:runs/{folder}", match="tsr")  # TSR matching
    own = score.runs[folder]
    assert (score.correct, own.correct, own.answered) == (correct, correct, score.prompts)
    assert all(r.outcome == "answered" for r in score.rows)
    # The other paper configurations asked other captions at the same frames: not listed.
    assert not set(score.runs) & (set(FOLDERS) - {folder})


@pytest.mark.dataset
def test_event_matching_gives_the_issue_count(scene_dir: Path) -> None:
    # The issue's 11/22 for GPT-4o counts grasp as hold (1742756725.61: truth hold, answer grasp)
    score = score_prompts(scene_dir, "True-True-True", "replay:runs/True-True-True", match="events")
    assert (score.prompts, score.correct) == (22, 11)


@pytest.mark.dataset
def test_a_run_without_a_file_keeps_its_previous_answer(scene_dir: Path, tmp_path: Path) -> None:
    scene = tmp_path / scene_dir.name
    shutil.copytree(scene_dir, scene, ignore=shutil.ignore_patterns("person_actions", "runs"))
    run = scene / "runs" / "True-True-True"
    shutil.copytree(scene_dir / "runs" / "True-True-True", run)
    dropped = sorted(run.glob("*.json"))[2:5]  # 709.88, 710.41, 710.94: answered "unchanged"
    for path in dropped:
        path.unlink()
    opened = CarmaScene.open(scene, need_frames=False)
    prompts = recorded_prompts(opened, "True-True-True")
    answers = published_answers(opened, Configuration.TRIGGER_LABEL_PREV, prompts)["True-True-True"]
    carried = [a for a in answers.values() if a.carried]
    before = Triplet("place_down", "object_2")  # the run's file at 1742756709.61
    assert [a.triplet for a in carried] == [before] * 3
    # Replay answers "no change" there, and keeps its previous answer: the same count.
    score = score_prompts(opened, "True-True-True", f"replay:{run}")
    assert [r.outcome for r in score.rows].count("no-change") == 3
    assert score.correct == score.runs["True-True-True"].correct


@pytest.mark.dataset
def test_wrong_tile_count_names_the_file(scene_dir: Path, tmp_path: Path) -> None:
    scene = tmp_path / "scene"
    shutil.copytree(scene_dir / "object_images", scene / "object_images")
    folder = scene / "ground_truth" / "True-True-True"
    folder.mkdir(parents=True)
    name = "1742756709.610319_id_p"
    cv2.imwrite(str(folder / f"{name}.jpg"), _dataset_layout([_tile(np.random.default_rng(1)) for _ in range(3)]))
    (folder / f"{name}.json").write_text('[{"action": "idle", "robot_interaction": false}]')
    (scene / "runs").mkdir()
    with pytest.raises(DatasetError, match=rf"{name}\.jpg: 3 tiles, expected 5 objects"):
        score_prompts(scene, "4", _Oracle({}))
