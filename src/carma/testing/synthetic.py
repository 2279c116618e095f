"""Synthetic table-top RGB-D scenes with exact ground truth, for tests, benchmarks and demos.

A ray caster (numpy, no GPU, no downloaded assets): a table plane and boxes, vertical
cylinders and spheres standing on it, seen by a pinhole camera looking down at the table
from ``distance`` metres. Depth gets the noise of a consumer structured-light/ToF camera:
Gaussian with ``sigma = noise * z**2`` (``noise = 0.0015`` m: 1.5 mm at 1 m, 3.4 mm at 1.5 m),
quantised to the sensor unit (1 mm), and a fraction of pixels without data (0).

Ground truth per object: its pixel mask and the **centroid of its visible surface**: the mean
of the noise-free 3D points of the pixels where that object is the nearest surface, in camera
coordinates. That is what any detector working from one depth image can at best recover (the
hidden back half is never seen), so detection errors are measured against it.

World frame: the table top is ``z = 0`` (z up); camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from carma.perception.sources import Intrinsics

DEFAULT_INTRINSICS = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480, depth_scale=0.001)

#: Distinct BGR colours (fruit-like and container-like), so appearance tells objects apart.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (30, 30, 200), (40, 200, 230), (40, 140, 250), (200, 120, 40), (60, 170, 60),
    (160, 60, 160), (30, 30, 30), (200, 200, 90),
)  # fmt: skip


@dataclass(frozen=True)
class Shape:
    """One object on the table: ``kind`` box (size = x, y, z extents, ``yaw`` about z),
    cylinder (size = diameter, diameter, height) or sphere (size = diameter x3)."""

    kind: str
    x: float
    y: float
    size: tuple[float, float, float]
    color: tuple[int, int, int]
    yaw: float = 0.0

    @property
    def footprint(self) -> float:
        """Radius of the circle around the object's footprint."""
        return 0.5 * math.hypot(self.size[0], self.size[1]) if self.kind == "box" else 0.5 * self.size[0]


@dataclass
class RenderedScene:
    """One rendered view: BGR image, depth (metres, noisy), labels (-1 table/none, k object k),
    ground-truth visible-surface centroids ``(n, 3)`` camera frame, and the shapes."""

    image: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    centroids: np.ndarray
    shapes: list[Shape]
    intrinsics: Intrinsics
    visible_pixels: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


@dataclass
class TableScene:
    """A table with objects and a camera; :meth:`render` draws it, :meth:`moved` moves one."""

    shapes: list[Shape]
    distance: float = 1.1
    pitch_deg: float = 55.0
    intrinsics: Intrinsics = DEFAULT_INTRINSICS
    noise: float = 0.0015
    dropout: float = 0.01
    table_color: tuple[int, int, int] = (215, 220, 225)

    @classmethod
    def random(
        cls,
        seed: int,
        *,
        n_objects: int | None = None,
        distance: float | None = None,
        min_size: float = 0.03,
        max_size: float = 0.15,
        spread: float = 0.32,
        gap: float = 0.04,
    ) -> TableScene:
        """3-8 random boxes/cylinders/spheres of 3-15 cm, ``gap`` metres apart at least,
        within ``spread`` of the point the camera looks at, 0.8-1.5 m away."""
        rng = np.random.default_rng(seed)
        n = int(rng.integers(3, 9)) if n_objects is None else n_objects
        dist = float(rng.uniform(0.8, 1.5)) if distance is None else distance
        shapes: list[Shape] = []
        colors = list(PALETTE)
        rng.shuffle(colors)
        attempts = 0
        while len(shapes) < n and attempts < 5000:
            attempts += 1
            kind = str(rng.choice(["box", "cylinder", "sphere"]))
            size: tuple[float, float, float]
            if kind == "box":
                sx, sy, sz = (float(v) for v in rng.uniform(min_size, max_size, 3))
                size = (sx, sy, sz)
            elif kind == "cylinder":
                d = float(rng.uniform(min_size, max_size))
                size = (d, d, float(rng.uniform(min_size, max_size)))
            else:
                d = float(rng.uniform(min_size, max_size))
                size = (d, d, d)
            x, y = (float(v) for v in rng.uniform(-spread, spread, 2))
            shape = Shape(kind, x, y, size, colors[len(shapes) % len(colors)], yaw=float(rng.uniform(0, math.pi)))
            if all(math.hypot(x - s.x, y - s.y) > shape.footprint + s.footprint + gap for s in shapes):
                shapes.append(shape)
        return cls(shapes=shapes, distance=dist)

    def moved(self, index: int, x: float, y: float) -> TableScene:
        shapes = list(self.shapes)
        shapes[index] = replace(shapes[index], x=x, y=y)
        return replace(self, shapes=shapes)

    def free_spot(self, index: int, seed: int = 0, spread: float = 0.32, gap: float = 0.04) -> tuple[float, float]:
        """A place for shape ``index`` at least ``gap`` from every other shape (and >= 10 cm away
        from where it is now, so it really moves)."""
        rng = np.random.default_rng(seed)
        me = self.shapes[index]
        for _ in range(5000):
            x, y = (float(v) for v in rng.uniform(-spread, spread, 2))
            if math.hypot(x - me.x, y - me.y) < 0.1:
                continue
            if all(
                math.hypot(x - s.x, y - s.y) > me.footprint + s.footprint + gap
                for k, s in enumerate(self.shapes)
                if k != index
            ):
                return x, y
        raise RuntimeError("no free spot on the table")

    # -- rendering ---------------------------------------------------------------
    def camera(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R_wc, C)``: camera-to-world rotation (columns = camera axes) and centre."""
        p = math.radians(self.pitch_deg)
        z = np.array([0.0, math.cos(p), -math.sin(p)])
        x = np.array([1.0, 0.0, 0.0])
        y = np.cross(z, x)
        return np.stack([x, y, z], axis=1), -self.distance * z

    def render(self, seed: int = 0) -> RenderedScene:
        k = self.intrinsics
        rng = np.random.default_rng(seed)
        u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
        dirs_c = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        rot, centre = self.camera()
        dirs = dirs_c @ rot.T  # world directions; t along them is camera-frame z
        n = dirs.shape[0]
        best_t = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        label = np.full(n, -2, np.int32)  # -2 nothing, -1 table
        t_plane = np.where(dirs[:, 2] < -1e-9, -centre[2] / np.where(dirs[:, 2] < -1e-9, dirs[:, 2], -1.0), np.inf)
        hit = np.isfinite(t_plane) & (t_plane > 0)
        best_t[hit] = t_plane[hit]
        normal[hit] = (0.0, 0.0, 1.0)
        label[hit] = -1
        for index, shape in enumerate(self.shapes):
            t, nrm = _intersect(shape, centre, dirs)
            closer = t < best_t
            best_t[closer] = t[closer]
            normal[closer] = nrm[closer]
            label[closer] = index
        valid = np.isfinite(best_t)
        points_w = centre + dirs * np.where(valid, best_t, 0.0)[:, None]
        light = np.array([0.3, -0.5, 0.8])
        light /= np.linalg.norm(light)
        shade = 0.45 + 0.55 * np.clip(np.abs(normal @ light), 0, 1)
        colors = np.zeros((n, 3))
        colors[label == -1] = self.table_color
        for index, shape in enumerate(self.shapes):
            colors[label == index] = shape.color
        texture = rng.normal(0, 4.0, (n, 1))
        image = np.clip(colors * shade[:, None] + texture, 0, 255)
        image[~valid] = 60
        image = image.reshape(k.height, k.width, 3).astype(np.uint8)

        z = np.where(valid, best_t, 0.0)
        noisy = z + rng.normal(0.0, 1.0, n) * self.noise * z**2
        noisy = np.round(noisy / k.depth_scale) * k.depth_scale
        noisy[~valid | (rng.random(n) < self.dropout)] = 0.0
        depth = noisy.reshape(k.height, k.width).astype(np.float32)

        points_c = (points_w - centre) @ rot  # world -> camera
        centroids = np.zeros((len(self.shapes), 3))
        counts = np.zeros(len(self.shapes), int)
        for index in range(len(self.shapes)):
            mask = label == index
            counts[index] = int(mask.sum())
            if counts[index]:
                centroids[index] = points_c[mask].mean(axis=0)
        labels = np.where(label >= 0, label, -1).reshape(k.height, k.width)
        return RenderedScene(image, depth, labels, centroids, list(self.shapes), k, counts)


def _intersect(shape: Shape, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter of the first hit (inf for a miss) and the world normal there."""
    n = dirs.shape[0]
    t_out = np.full(n, np.inf)
    nrm = np.zeros((n, 3))
    if shape.kind == "sphere":
        r = shape.size[0] / 2
        c = np.array([shape.x, shape.y, r])
        oc = origin - c
        b = dirs @ oc
        a = np.einsum("ij,ij->i", dirs, dirs)
        disc = b**2 - a * (oc @ oc - r * r)
        ok = disc >= 0
        t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / a
        ok &= t > 0
        t_out[ok] = t[ok]
        p = origin + dirs * np.where(ok, t, 0)[:, None]
        nrm = (p - c) / r
        return t_out, nrm
    if shape.kind == "cylinder":
        r, h = shape.size[0] / 2, shape.size[2]
        ox, oy = origin[0] - shape.x, origin[1] - shape.y
        a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
        b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
        c = ox * ox + oy * oy - r * r
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (a > 1e-12)
        t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.where(a > 1e-12, 2 * a, 1.0)
        zh = origin[2] + t * dirs[:, 2]
        side = ok & (t > 0) & (zh >= 0) & (zh <= h)
        t_out[side] = t[side]
        px = ox + t * dirs[:, 0]
        py = oy + t * dirs[:, 1]
        nrm[side] = np.stack([px, py, np.zeros(n)], axis=1)[side] / r
        # top cap
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = (h - origin[2]) / dirs[:, 2]
        cx = ox + tc * dirs[:, 0]
        cy = oy + tc * dirs[:, 1]
        cap = np.isfinite(tc) & (tc > 0) & (cx * cx + cy * cy <= r * r) & (tc < t_out)
        t_out[cap] = tc[cap]
        nrm[cap] = (0.0, 0.0, 1.0)
        return t_out, nrm
    # box: slab test in the box frame (rotated by yaw about z)
    cyaw, syaw = math.cos(shape.yaw), math.sin(shape.yaw)
    rot = np.array([[cyaw, -syaw, 0.0], [syaw, cyaw, 0.0], [0.0, 0.0, 1.0]])
    half = np.array(shape.size) / 2
    centre = np.array([shape.x, shape.y, half[2]])
    o = (origin - centre) @ rot
    d = dirs @ rot
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-half - o) * inv
        t2 = (half - o) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tmin = np.nan_to_num(tmin, nan=-np.inf)
    tmax = np.nan_to_num(tmax, nan=np.inf)
    t_near = tmin.max(axis=1)
    t_far = tmax.min(axis=1)
    ok = (t_near <= t_far) & (t_near > 0)
    t_out[ok] = t_near[ok]
    axis = tmin.argmax(axis=1)
    local = np.zeros((n, 3))
    local[np.arange(n), axis] = -np.sign(d[np.arange(n), axis])
    nrm = local @ rot.T
    return t_out, nrm
