"""Object Detector from RGB-D: table plane out, clusters in, one id per object instance.

Event-driven (the paper runs it at start-up and after an interaction, not per frame): call
:meth:`ObjectDetector.update` with a frame that has ``image`` and ``depth`` when the scene may
have changed. Steps:

1. back-project the depth image with the intrinsics to a point cloud (camera frame, metres);
2. find the table as the dominant plane (RANSAC on a random sample, then a least-squares
   refit on all inliers), oriented toward the camera;
3. keep points higher above the plane than the depth noise could explain (``3 sigma`` of
   ``noise * z**2``, at least ``min_height``) and lower than ``max_height``;
4. cluster them: voxel-grid downsampling then DBSCAN (scikit-learn) on the voxel centres, so
   the cost depends on the objects' surface, not the image size; tiny clusters are noise;
5. per cluster: pixel mask, box in the colour image, 3D centroid (mean of its points), crop,
   colour embedding (:func:`carma.perception.appearance.hsv_embedding` of the masked pixels);
6. ids: an instance that stayed (centroid within ``stay_distance``) keeps its id (Hungarian on
   3D distance); the rest are matched by appearance (moved objects); then, with a Memory store,
   by ``nearest_instance(kind="object")``; only then a new ``object_<n>``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.memory.identity import INFEASIBLE, InstanceIds, Sighting, assign
from carma.perception.appearance import EMBEDDING_SIZE, hsv_embedding
from carma.perception.sources import Intrinsics
from carma.types import Frame

logger = logging.getLogger(__name__)

EXTRA_HINT = "pip install 'carma-hri[perception]'"


@dataclass
class ObjectDetections:
    """Objects found in one RGB-D frame: parallel arrays, ``ids[i]`` owns row ``i``.

    ``boxes (n, 4)`` xyxy colour-image pixels; ``centroids (n, 3)`` camera frame metres;
    ``scores (n,)`` 0..1 (how many points support the cluster); ``crops`` BGR images;
    ``embeddings (n, 54)``; ``masks`` boolean full-image masks; ``data`` extra arrays.
    """

    ids: list[str]
    boxes: np.ndarray
    centroids: np.ndarray
    scores: np.ndarray
    crops: list[np.ndarray]
    embeddings: np.ndarray
    masks: list[np.ndarray] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.ids)
        self.boxes = np.asarray(self.boxes, np.float32).reshape(-1, 4)
        self.centroids = np.asarray(self.centroids, np.float64).reshape(-1, 3)
        self.scores = np.asarray(self.scores, np.float32).reshape(-1)
        self.embeddings = np.asarray(self.embeddings, np.float32).reshape(-1, EMBEDDING_SIZE)
        for name, arr, shape in (
            ("boxes", self.boxes, (n, 4)),
            ("centroids", self.centroids, (n, 3)),
            ("scores", self.scores, (n,)),
            ("embeddings", self.embeddings, (n, EMBEDDING_SIZE)),
        ):
            if arr.shape != shape:
                raise ValueError(f"{name} must be shape {shape}, got {arr.shape}")
        if len(self.crops) != n:
            raise ValueError(f"crops must hold {n} images, got {len(self.crops)}")
        if self.masks and len(self.masks) != n:
            raise ValueError(f"masks must hold {n} masks, got {len(self.masks)}")

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: Sequence[int] | np.ndarray) -> ObjectDetections:
        idx = np.arange(len(self))[np.asarray(index)]
        idx = np.atleast_1d(idx)
        return ObjectDetections(
            ids=[self.ids[i] for i in idx],
            boxes=self.boxes[idx],
            centroids=self.centroids[idx],
            scores=self.scores[idx],
            crops=[self.crops[i] for i in idx],
            embeddings=self.embeddings[idx],
            masks=[self.masks[i] for i in idx] if self.masks else [],
        )

    @classmethod
    def empty(cls) -> ObjectDetections:
        return cls([], np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), [], np.zeros((0, EMBEDDING_SIZE)))

    def get(self, object_id: str) -> int | None:
        """Row of ``object_id``, or ``None``."""
        return self.ids.index(object_id) if object_id in self.ids else None


def _box4(b: np.ndarray) -> tuple[float, float, float, float]:
    return (float(b[0]), float(b[1]), float(b[2]), float(b[3]))


def _pos3(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def backproject(depth: np.ndarray, k: Intrinsics, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(points (m, 3), pixel_index (m,))`` of the valid depth pixels (every ``stride``-th)."""
    h, w = depth.shape
    if stride > 1:
        vv, uu = np.mgrid[0:h:stride, 0:w:stride]
        z = depth[vv, uu].ravel()
        flat = (vv * w + uu).ravel()
    else:
        z = depth.ravel()
        flat = np.arange(h * w)
    ok = np.isfinite(z) & (z > 0)
    z, flat = z[ok].astype(np.float64), flat[ok]
    u = (flat % w).astype(np.float64)
    v = (flat // w).astype(np.float64)
    pts = np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], axis=1)
    return pts, flat


def fit_plane_ransac(
    points: np.ndarray, threshold: float, iterations: int = 200, sample: int = 4000, seed: int = 0
) -> tuple[np.ndarray, float]:
    """The dominant plane ``n . p + d = 0`` (``n`` unit, pointing toward the camera origin).

    Hypotheses from random triples are scored all at once on a random subset; the winner's
    inliers among all points are refitted by least squares (SVD).
    """
    rng = np.random.default_rng(seed)
    if len(points) < 3:
        raise PerceptionError(f"too few depth points ({len(points)}) to find the table plane")
    sub = points[rng.choice(len(points), min(sample, len(points)), replace=False)]
    tri = sub[rng.integers(0, len(sub), (iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    good = norm > 1e-9
    normals, tri = normals[good] / norm[good, None], tri[good]
    if not len(normals):
        raise PerceptionError("depth points are degenerate (collinear): no table plane")
    d = -np.einsum("ij,ij->i", normals, tri[:, 0])
    counts = (np.abs(sub @ normals.T + d) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, dd = normals[best], d[best]
    for _ in range(2):
        inliers = points[np.abs(points @ n + dd) < threshold]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers[:: max(1, len(inliers) // 20000)] - centre, full_matrices=False)
        n = vt[2]
        dd = -float(n @ centre)
    if dd < 0:  # the camera (origin) is on the positive side: heights above the table are > 0
        n, dd = -n, -dd
    return n, float(dd)


@dataclass
class _Instance:
    id: str
    centroid: np.ndarray
    embedding: np.ndarray
    first_t: float


class ObjectDetector:
    """Table-top object instances from RGB-D frames, ids kept across calls (see module doc).

    Args:
        intrinsics: camera intrinsics (also accepted per call).
        memory: a :mod:`carma.memory` store: instances and observations are written to it,
            and unmatched clusters are re-identified through it.
        noise: depth noise coefficient (``sigma = noise * z**2``, metres).
        min_height: points closer to the table than this are table (plus ``3 sigma``).
        max_height: points higher than this above the table are not objects (arms, people).
        voxel: voxel size for downsampling before clustering (metres).
        eps: DBSCAN neighbourhood radius (metres); objects closer than this merge.
        min_points: clusters with fewer depth pixels are dropped as noise.
        stay_distance: a centroid that moved less than this is the same instance.
        app_gate: the largest appearance distance at which a moved object keeps its id.
    """

    def __init__(
        self,
        *,
        intrinsics: Intrinsics | None = None,
        memory: Any = None,
        noise: float = 0.0015,
        min_height: float = 0.006,
        max_height: float = 0.5,
        voxel: float = 0.005,
        eps: float = 0.012,
        min_points: int = 40,
        stay_distance: float = 0.03,
        app_gate: float = 0.5,
        plane_iterations: int = 200,
        store_crops: bool = True,
        source: str = "object_detector",
        seed: int = 0,
    ) -> None:
        self.intrinsics = intrinsics
        self.memory = memory
        self.noise = noise
        self.min_height = min_height
        self.max_height = max_height
        self.voxel = voxel
        self.eps = eps
        self.min_points = min_points
        self.stay_distance = stay_distance
        self.app_gate = app_gate
        self.plane_iterations = plane_iterations
        self.store_crops = store_crops
        self.source = source
        self.seed = seed
        self._known: list[_Instance] = []
        self.ids = InstanceIds(memory, "object", "object_", source, jpeg_quality=90)
        self.plane: tuple[np.ndarray, float] | None = None
        self.last: ObjectDetections = ObjectDetections.empty()

    def reset(self) -> None:
        """Forget the instances (Memory, if any, keeps them)."""
        self._known = []
        self.plane = None
        self.last = ObjectDetections.empty()

    # -- detection ------------------------------------------------------------------
    def detect(self, image: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics | None = None) -> ObjectDetections:
        """Clusters of one RGB-D pair, without ids (``ids`` are ``""``)."""
        k = intrinsics or self.intrinsics
        if k is None:
            raise PerceptionError("object detection needs camera intrinsics")
        depth = np.asarray(depth)
        if image is None or depth.ndim != 2 or image.shape[:2] != depth.shape:
            raise PerceptionError(
                f"depth {getattr(depth, 'shape', None)} and colour {getattr(image, 'shape', None)} must be registered "
                "(same height and width)"
            )
        if depth.shape != (k.height, k.width):
            raise PerceptionError(f"depth is {depth.shape[1]}x{depth.shape[0]}, intrinsics say {k.width}x{k.height}")
        try:
            from sklearn.cluster import DBSCAN
        except ImportError as e:
            raise PerceptionError(f"scikit-learn is not installed (needed for object clustering): {EXTRA_HINT}") from e

        points, flat = backproject(depth, k)
        if len(points) < 100:
            logger.warning("depth image has %d valid pixels: no objects detected", len(points))
            return ObjectDetections.empty()
        z = points[:, 2]
        sigma = self.noise * z**2
        plane_threshold = max(self.min_height, 3 * self.noise * float(np.median(z)) ** 2)
        n, d = fit_plane_ransac(points, plane_threshold, self.plane_iterations, seed=self.seed)
        self.plane = (n, d)
        height = points @ n + d
        above = (height > np.maximum(self.min_height, 3 * sigma)) & (height < self.max_height)
        pts, pix = points[above], flat[above]
        if len(pts) < self.min_points:
            return ObjectDetections.empty()
        keys = np.floor(pts / self.voxel).astype(np.int64)
        uniq, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        sums = np.zeros((len(uniq), 3))
        np.add.at(sums, inverse, pts)
        centres = sums / counts[:, None]
        # a voxel holding a single noisy point next to nothing is noise, not an object
        labels_v = DBSCAN(eps=self.eps, min_samples=3).fit_predict(centres)
        labels = labels_v[inverse]
        h, w = depth.shape
        ids: list[str] = []
        boxes, cents, scores, crops, embs, masks = [], [], [], [], [], []
        for lab in np.unique(labels):
            if lab < 0:
                continue
            sel = labels == lab
            if int(sel.sum()) < self.min_points:
                continue
            p = pix[sel]
            u, v = p % w, p // w
            x0, y0, x1, y1 = int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1
            mask = np.zeros((h, w), bool)
            mask[v, u] = True
            ids.append("")
            boxes.append((x0, y0, x1, y1))
            cents.append(pts[sel].mean(axis=0))
            scores.append(1.0 - np.exp(-int(sel.sum()) / 200.0))
            crops.append(np.ascontiguousarray(image[y0:y1, x0:x1]))
            embs.append(hsv_embedding(image[y0:y1, x0:x1], mask[y0:y1, x0:x1].astype(np.uint8)))
            masks.append(mask)
        if not ids:
            return ObjectDetections.empty()
        return ObjectDetections(ids, np.array(boxes), np.array(cents), np.array(scores), crops, np.array(embs), masks)

    # -- ids --------------------------------------------------------------------------
    def update(self, frame: Frame, intrinsics: Intrinsics | None = None) -> ObjectDetections:
        """Detect in ``frame`` (``image`` + ``depth``) and give every cluster an instance id."""
        if frame.depth is None or frame.image is None:
            raise PerceptionError(f"frame {frame.index}: object detection needs a colour image and a depth image")
        found = self.detect(frame.image, frame.depth, intrinsics)
        n = len(found)
        assigned: dict[int, str] = {}
        known = list(self._known)
        if n and known:
            dist = np.linalg.norm(np.array([o.centroid for o in known])[:, None] - found.centroids[None], axis=2)
            for r, c in assign(np.where(dist <= self.stay_distance, dist, INFEASIBLE)):
                assigned[c] = known[r].id
            rest_k = [o for o in known if o.id not in assigned.values()]
            rest_d = [j for j in range(n) if j not in assigned]
            if rest_k and rest_d:
                app = np.linalg.norm(
                    np.array([o.embedding for o in rest_k])[:, None] - found.embeddings[rest_d][None], axis=2
                )
                for r, c in assign(np.where(app <= self.app_gate, app, INFEASIBLE)):
                    assigned[rest_d[c]] = rest_k[r].id
                    logger.info("frame %d: %s moved", frame.index, rest_k[r].id)
        taken = set(assigned.values())
        for j in range(n):
            if j in assigned:
                continue
            oid = self._from_memory(found, j, taken)
            if oid is None:
                oid = self.ids.new(taken | {o.id for o in self._known})
            assigned[j] = oid
            taken.add(oid)
        found.ids = [assigned[j] for j in range(n)]
        by_id = {o.id: o for o in self._known}
        for j, oid in enumerate(found.ids):
            prev = by_id.get(oid)
            first_t = prev.first_t if prev else frame.timestamp
            by_id[oid] = _Instance(oid, found.centroids[j], found.embeddings[j], first_t)
        self._known = list(by_id.values())
        if self.memory is not None and n:
            self._write(found, frame)
        self.last = found
        return found

    def _from_memory(self, found: ObjectDetections, j: int, taken: set[str]) -> str | None:
        # Memory ranks by cosine distance (half the squared Euclidean one of unit vectors) plus
        # metres: first an instance that is still where it was, then one that looks the same
        emb = found.embeddings[j]
        position = _pos3(found.centroids[j])
        cos_gate = self.app_gate**2 / 2
        oid = self.ids.reidentify(emb, taken, cos_gate + self.stay_distance, position=position)
        if oid is None:
            oid = self.ids.reidentify(emb, taken, cos_gate)
        if oid is not None:
            logger.info("re-identified %s through Memory", oid)
        return oid

    def _write(self, found: ObjectDetections, frame: Frame) -> None:
        first = {o.id: o.first_t for o in self._known}
        sightings = [
            Sighting(
                oid,
                first.get(oid, frame.timestamp),
                _box4(found.boxes[j]),
                found.embeddings[j],
                found.crops[j] if self.store_crops else None,
                position=_pos3(found.centroids[j]),
            )
            for j, oid in enumerate(found.ids)
        ]
        self.ids.record(frame.timestamp, sightings)
