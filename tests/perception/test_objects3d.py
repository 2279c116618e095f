"""Object Detector on synthetic RGB-D table scenes with exact ground truth.

Ground truth centroid = centroid of each object's *visible surface* (noise-free points of the
pixels where it is the nearest surface; see carma.testing.synthetic): what one depth image
can reveal. Depth noise: sigma = 1.5 mm * z^2, 1 mm quantisation, 1 % dropouts.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from carma.errors import PerceptionError
from carma.perception.objects3d import ObjectDetector, fit_plane_ransac
from carma.testing.synthetic import TableScene
from carma.types import Frame

SEEDS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]


def _match(truth: np.ndarray, found: np.ndarray, gate: float = 0.03) -> list[tuple[int, int, float]]:
    if not len(truth) or not len(found):
        return []
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    rows, cols = linear_sum_assignment(d)
    return [(int(r), int(c), float(d[r, c])) for r, c in zip(rows, cols, strict=True) if d[r, c] < gate]


def _frame(rendered, t: float = 0.0) -> Frame:
    return Frame(timestamp=t, persons=(), image=rendered.image, depth=rendered.depth, source="synthetic")


@pytest.fixture(scope="module")
def results():
    """Per seed: (scene, rendered, detections)."""
    out = []
    for seed in SEEDS:
        scene = TableScene.random(seed)
        rendered = scene.render(seed)
        detector = ObjectDetector(intrinsics=rendered.intrinsics)
        out.append((scene, rendered, detector.update(_frame(rendered))))
    return out


def test_finds_at_least_95_percent_with_centroids_within_1cm_and_nothing_spurious(results):
    total = found = spurious = 0
    errors: list[float] = []
    for _scene, rendered, det in results:
        visible = np.flatnonzero(rendered.visible_pixels > 0)
        matches = _match(rendered.centroids[visible], det.centroids)
        total += len(visible)
        found += len(matches)
        spurious += len(det) - len(matches)
        errors += [e for _, _, e in matches]
    assert found / total >= 0.95, f"found {found}/{total}"
    assert spurious == 0
    assert max(errors) <= 0.01, f"worst centroid error {max(errors) * 1000:.1f} mm"


def test_detections_carry_boxes_crops_and_embeddings(results):
    _scene, _rendered, det = results[0]
    assert det.ids == [f"object_{i}" for i in range(1, len(det) + 1)]
    for i in range(len(det)):
        x0, y0, x1, y1 = det.boxes[i]
        assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 480
        assert det.crops[i].shape[:2] == (int(y1 - y0), int(x1 - x0))
        assert abs(float(np.linalg.norm(det.embeddings[i])) - 1) < 1e-4


@pytest.mark.parametrize("seed", [0, 3, 6])
def test_after_moving_one_object_the_others_keep_their_ids(seed):
    scene = TableScene.random(seed)
    first = scene.render(seed)
    detector = ObjectDetector(intrinsics=first.intrinsics)
    before = detector.update(_frame(first))
    truth_ids = {}
    for t, d, _ in _match(first.centroids, before.centroids):
        truth_ids[t] = before.ids[d]
    mover = 0
    x, y = scene.free_spot(mover, seed=seed)
    moved_scene = scene.moved(mover, x, y)
    second = moved_scene.render(seed + 100)
    after = detector.update(_frame(second, 1.0))
    matched = {t: after.ids[d] for t, d, _ in _match(second.centroids, after.centroids)}
    for t, oid in truth_ids.items():
        assert matched.get(t) == oid, f"object {t} was {oid}, now {matched.get(t)}"
    assert len(set(after.ids)) == len(after.ids)


def test_ids_survive_a_restart_through_memory(memory):
    scene = TableScene.random(2)
    rendered = scene.render(2)
    first = ObjectDetector(intrinsics=rendered.intrinsics, memory=memory).update(_frame(rendered))
    assert {i.id for i in memory.instances("object")} == set(first.ids)
    again = ObjectDetector(intrinsics=rendered.intrinsics, memory=memory).update(_frame(scene.render(7), 5.0))
    pairs = {first.ids[d1]: again.ids[d2] for d1, d2, _ in _match(first.centroids, again.centroids)}
    assert pairs and all(a == b for a, b in pairs.items())


def test_plane_fit_recovers_the_table():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (5000, 2))
    pts = np.column_stack([xy, 1.0 + 0.1 * xy[:, 0] + rng.normal(0, 0.001, 5000)])
    n, d = fit_plane_ransac(pts, 0.005)
    assert np.max(np.abs(pts @ n + d)) < 0.01 and d > 0


@pytest.mark.parametrize(
    ("depth_shape", "message"),
    [
        ((240, 320), "registered"),  # depth of another size than the colour image
        ((480,), "registered"),  # not an image at all
    ],
)
def test_bad_depth_is_a_clear_error(depth_shape, message):
    rendered = TableScene.random(1).render(1)
    detector = ObjectDetector(intrinsics=rendered.intrinsics)
    with pytest.raises(PerceptionError, match=message):
        detector.detect(rendered.image, np.zeros(depth_shape, np.float32))


def test_empty_table_gives_no_objects():
    rendered = TableScene(shapes=[]).render(0)
    det = ObjectDetector(intrinsics=rendered.intrinsics).update(_frame(rendered))
    assert len(det) == 0


def test_frame_without_depth_is_refused():
    with pytest.raises(PerceptionError, match="depth"):
        ObjectDetector().update(Frame(0.0, (), image=np.zeros((4, 4, 3), np.uint8)))
