"""Body pose of every person in a full frame, with MediaPipe's bundled model (CPU, offline).

MediaPipe's legacy ``solutions.pose`` finds one person per image, and the wheel only bundles
the ``full`` landmark model (``model_complexity=1``; the ``lite``/``heavy`` ones would be
downloaded at run time, which carma never does). Several people are found in two passes:

1. *regions*: the boxes where people were last seen (the tracker passes them in) are cut out,
   enlarged, and the model runs on each cut-out; the pose it finds is mapped back to the frame;
2. *discovery*: every person found so far is painted out of a copy of the frame and the model
   runs on the whole copy, again and again, until it finds nobody or ``max_persons`` is reached.

Discovery costs at least one model call per frame even when nobody new is there, so it runs
every ``discover_every`` frames (and on every frame where a region lost its person): people
already being tracked are kept by the cheap region pass in between, and a newcomer waits at
most ``discover_every`` frames to be found.

Two modes (``MediaPipePose(mode=...)``, chosen by the person tracker's
:class:`~carma.perception.tracker.TrackerOptions`):

* ``"static"`` (:data:`STATIC`): MediaPipe's ``static_image_mode``, every call on its own, so
  person detection runs on every cut-out and a pose depends only on the pixels it was found
  in. Recordings (``carma run clip.mp4``, folders, bags) use it: a run gives bit-identical
  poses, ids and triggers every time, whatever the machine's load or the thread order.
* ``"video"`` (:data:`VIDEO`): each tracked person has a MediaPipe graph of its own in video
  mode, fed the same window of every frame (the static pass's cut-out of their region when
  they were last detected); the graph takes the person's region from the previous frame's
  landmarks and skips person detection (28 against 45 ms a call, measured
  on scene_009's crops). Detection runs again when the person is lost, when their pose nears
  the window's edge, and every :data:`REDETECT_EVERY` frames. A pose then depends on the
  frames before it, which is what a camera needs and a recording must not: the live loop
  (``--live``, ``camera:N``, ``rosbridge://``) uses it.

``workers`` > 1 runs the model calls that do not depend on each other (the discovery windows;
in video mode also the tracked persons) on that many threads: MediaPipe releases the GIL while
its graph runs. Static results do not change with ``workers`` (each call is a pure function of
its image).

Landmarks are in frame pixels: :class:`KeyPoints` ``xy (n, 33, 2)``, ``visibility (n, 33)``,
in MediaPipe's landmark order (:data:`LANDMARK_NAMES`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.posemodel import PoseModel

if TYPE_CHECKING:
    from carma.perception.poseworkers import PoseWorkers

logger = logging.getLogger(__name__)


#: The pose modes (see the module docstring).
STATIC, VIDEO = "static", "video"
MODES = (STATIC, VIDEO)

#: Video mode: a tracked person's region is re-detected (person detector on a fresh window)
#: at least this often, even while the landmarks keep them: the region follows the landmarks
#: only, so a person half-hidden by a neighbour can slowly drift onto them; 30 frames are
#: 2 s at 15 frames/s and cost one detection per person in 30 frames.
REDETECT_EVERY = 30

#: Video mode: when discovery looked for a person who was lost and did not find them, it
#: looks again only after this many frames. While someone stays hidden (behind a neighbour,
#: out of view) every frame would otherwise cost a whole discovery pass (measured: 3-4 model
#: calls, 200 ms); at 15 frames/s, 5 frames find them within a third of a second of their
#: return.
REDISCOVER_EVERY = 5

#: Video mode with ``model_every`` > 1: the Lucas-Kanade window (px) that carries a landmark
#: to the next frame; at 15 frames/s a hand moves at most about a third of a shoulder width
#: (20-30 px in a 960-px frame of three people) per frame, which 3 pyramid levels of a 21-px
#: window follow.
FLOW_WINDOW = 21
FLOW_LEVELS = 3

#: Video mode with ``model_every`` > 1: the pose model runs instead of the flow when fewer
#: than this share of a person's visible landmarks were followed (a fast turn, a hand
#: leaving the window, motion blur): half of them is still a pose, less is a guess.
MIN_FOLLOWED = 0.5


#: MediaPipe Pose's 33 landmarks, in its order.
LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
LANDMARK: dict[str, int] = {name: i for i, name in enumerate(LANDMARK_NAMES)}

#: Skeleton edges for drawing (MediaPipe's POSE_CONNECTIONS, copied so drawing needs no import).
POSE_CONNECTIONS: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (3, 7), (0, 4), (4, 5), (5, 6), (6, 8), (9, 10), (11, 12),
    (11, 13), (13, 15), (15, 17), (15, 19), (15, 21), (17, 19), (12, 14), (14, 16), (16, 18),
    (16, 20), (16, 22), (18, 20), (11, 23), (12, 24), (23, 24), (23, 25), (24, 26), (25, 27),
    (26, 28), (27, 29), (28, 30), (29, 31), (30, 32), (27, 31), (28, 32),
)  # fmt: skip

NUM_LANDMARKS = len(LANDMARK_NAMES)
_UPPER_BODY = [LANDMARK[n] for n in (
    "nose", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_index", "right_index", "left_hip", "right_hip",
)]  # fmt: skip


@dataclass
class KeyPoints:
    """Poses of ``n`` people: ``xy (n, 33, 2)`` frame pixels, ``visibility (n, 33)`` in 0..1.

    ``scores (n,)`` is a per-person confidence (mean visibility of the upper body);
    ``data`` holds extra per-person arrays that are indexed along with the rest.
    """

    xy: np.ndarray
    visibility: np.ndarray
    scores: np.ndarray | None = None
    data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=np.float32)
        if self.xy.ndim != 3 or self.xy.shape[2] != 2:
            raise ValueError(f"xy must be shape (_, _, 2), got {self.xy.shape}")
        self.visibility = np.asarray(self.visibility, dtype=np.float32)
        if self.visibility.shape != self.xy.shape[:2]:
            raise ValueError(f"visibility must be shape {self.xy.shape[:2]}, got {self.visibility.shape}")
        if self.scores is None:
            cols = [i for i in _UPPER_BODY if i < self.xy.shape[1]]
            self.scores = (
                self.visibility[:, cols].mean(axis=1) if cols and len(self) else np.zeros(len(self), np.float32)
            )
        self.scores = np.asarray(self.scores, dtype=np.float32)
        if self.scores.shape != (len(self),):
            raise ValueError(f"scores must be shape ({len(self)},), got {self.scores.shape}")
        for key, value in self.data.items():
            if len(value) != len(self):
                raise ValueError(f"data[{key!r}] must have length {len(self)}, got {len(value)}")

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def __getitem__(self, index: int | slice | Sequence[int] | np.ndarray) -> KeyPoints:
        """A new container with the selected people (an int keeps the person axis)."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        assert self.scores is not None
        return KeyPoints(
            xy=self.xy[index],
            visibility=self.visibility[index],
            scores=self.scores[index],
            data={k: np.asarray(v)[index] for k, v in self.data.items()},
        )

    @classmethod
    def empty(cls, num_landmarks: int = NUM_LANDMARKS) -> KeyPoints:
        return cls(xy=np.zeros((0, num_landmarks, 2), np.float32), visibility=np.zeros((0, num_landmarks), np.float32))

    @classmethod
    def merge(cls, items: Sequence[KeyPoints]) -> KeyPoints:
        items = [k for k in items if len(k)]
        if not items:
            return cls.empty()
        keys = set(items[0].data)
        return cls(
            xy=np.concatenate([k.xy for k in items]),
            visibility=np.concatenate([k.visibility for k in items]),
            scores=np.concatenate([np.asarray(k.scores) for k in items]),
            data={
                key: np.concatenate([k.data[key] for k in items]) for key in keys if all(key in k.data for k in items)
            },
        )

    def boxes(self, min_visibility: float = 0.3) -> np.ndarray:
        """``(n, 4)`` xyxy boxes around each person's visible upper-body landmarks."""
        out = np.zeros((len(self), 4), np.float32)
        for i in range(len(self)):
            pts = self.xy[i, _UPPER_BODY]
            ok = self.visibility[i, _UPPER_BODY] >= min_visibility
            pts = pts[ok] if ok.sum() >= 2 else pts
            out[i] = (*pts.min(axis=0), *pts.max(axis=0))
        return out

    def translate(self, dx: float, dy: float) -> KeyPoints:
        assert self.scores is not None
        shift = np.array([dx, dy], np.float32)
        return KeyPoints(self.xy + shift, self.visibility.copy(), self.scores.copy(), dict(self.data))


def workspace_box(
    xy: np.ndarray,
    visibility: np.ndarray,
    image_size: tuple[int, int] | None = None,
    min_visibility: float = 0.3,
    reach: float = 0.6,
) -> tuple[float, float, float, float]:
    """The person crop of one pose: upper body plus the hands' workspace in front of them.

    The scale is the shoulder width ``s``: the box spans head (``0.5 s`` above the highest of
    nose/ears/shoulders), arms and hips sideways (``0.35 s`` margin), and reaches ``reach * s``
    below the lowest wrist or hip, i.e. onto the table where the hands work. That matches the
    dataset's crops (head to table edge, the objects within arm's reach). Landmarks under
    ``min_visibility`` are ignored unless too few are left. ``image_size`` is ``(width,
    height)`` to clip to.
    """
    xy = np.asarray(xy, np.float32)
    vis = np.asarray(visibility, np.float32)
    ls, rs = LANDMARK["left_shoulder"], LANDMARK["right_shoulder"]
    s = float(np.linalg.norm(xy[ls] - xy[rs]))
    pts_idx = [i for i in _UPPER_BODY if vis[i] >= min_visibility]
    if len(pts_idx) < 3:
        pts_idx = list(_UPPER_BODY)
    pts = xy[pts_idx]
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    s = max(s, 0.15 * float(max(x1 - x0, y1 - y0)), 4.0)
    low_idx = [LANDMARK[n] for n in ("left_wrist", "right_wrist", "left_index", "right_index")]
    low = (
        max(float(xy[i, 1]) for i in low_idx if vis[i] >= min_visibility)
        if any(vis[i] >= min_visibility for i in low_idx)
        else float(y1)
    )
    box = (float(x0) - 0.35 * s, float(y0) - 0.5 * s, float(x1) + 0.35 * s, max(float(y1), low) + reach * s)
    if image_size is not None:
        w, h = image_size
        box = (max(0.0, box[0]), max(0.0, box[1]), min(float(w), box[2]), min(float(h), box[3]))
    return box


#: Video mode: discovery skips a tile when the tracked persons' extents cover this much of it.
MAX_COVERED = 0.5


@dataclass
class _Slot:
    """Video mode: one tracked person's graph, the window of the frame it sees, and where
    the person was last (``box``: the workspace box the tracker passes back as a region)."""

    model: Any  # a PoseModel, or a RemotePoseModel in a worker process
    window: tuple[int, int, int, int] = (0, 0, 0, 0)
    box: np.ndarray = field(default_factory=lambda: np.zeros(4, np.float32))
    extent: np.ndarray | None = None
    age: int = 0  # calls since the last detection
    fresh: bool = True  # the next call must detect (new window, lost, or the period)
    last: KeyPoints | None = None  # the pose given for the previous frame (what the flow carries)


class MediaPipePose:
    """Multi-person pose on full frames with MediaPipe's bundled ``full`` model.

    Args:
        max_persons: at most this many people per frame.
        min_detection_confidence: MediaPipe's person-detector threshold.
        min_score: a pose whose upper-body mean visibility is lower is dropped (false finds
            in clutter have low visibility everywhere).
        discover_every: run the full-frame discovery pass every this many frames (1 = always);
            it also runs whenever no region was given or none yielded a pose.
        region_margin: a region is enlarged by this fraction of its size on each side before
            the model sees it, so a person who moved a little is still inside.
        min_size: images (cut-outs or frames) whose shorter side is smaller are upscaled to it:
            the model works at 256 px and loses small people otherwise.
        min_shoulder: a pose whose shoulder width is below this fraction of the image it was
            found in is dropped (fragments: an arm, a chair back).
        min_region_iou: a pose found in a region must overlap the region's box this much.
        tiles: in discovery, also look in square windows of an elongated frame (see ``_windows``).
        mode: :data:`STATIC` or :data:`VIDEO` (see the module docstring).
        workers: threads (or processes) for the model calls that do not depend on each other.
        processes: host every graph in ``workers`` processes of a
            :class:`~carma.perception.poseworkers.PoseWorkers` pool instead of this one, at a
            lower priority (see that module); the results are the same to the bit.
        redetect_every: video mode: re-detect a tracked person at least this often (frames).
        model_every: video mode: a tracked person's pose graph runs on one frame in this many
            (everyone on the same frames, their calls at once on the workers: a frame waits
            for its slowest call, so persons taking turns would make every frame wait for
            one; three persons on two cores, measured: 15-17 -> 18-21 frames/s); on the
            frames between, their landmarks are carried from the previous frame by optical
            flow (a millisecond against 30 ms a call). The model still runs whenever the flow
            loses the landmarks, the person is new or lost, or detection is due. 1: the model
            on every frame.
    """

    def __init__(
        self,
        *,
        max_persons: int = 4,
        min_detection_confidence: float = 0.5,
        min_score: float = 0.35,
        discover_every: int = 1,
        region_margin: float = 0.25,
        min_size: int = 256,
        tiles: bool = True,
        min_shoulder: float = 0.08,
        min_region_iou: float = 0.3,
        mode: str = STATIC,
        workers: int = 1,
        redetect_every: int = REDETECT_EVERY,
        processes: bool = False,
        model_every: int = 1,
    ) -> None:
        if max_persons < 1:
            raise ValueError(f"max_persons must be >= 1, got {max_persons}")
        if discover_every < 1:
            raise ValueError(f"discover_every must be >= 1, got {discover_every}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if workers < 1 or redetect_every < 1 or model_every < 1:
            raise ValueError(
                f"workers, redetect_every and model_every must be >= 1, got {workers}, {redetect_every}, {model_every}"
            )
        self.max_persons = max_persons
        self.min_score = min_score
        self.discover_every = discover_every
        self.region_margin = region_margin
        self.min_size = min_size
        self.tiles = tiles
        self.min_shoulder = min_shoulder
        self.min_region_iou = min_region_iou
        self.mode = mode
        self.workers = workers
        self.redetect_every = redetect_every
        self.model_every = model_every
        self.flowed = 0  # poses carried by optical flow instead of a model call, for benchmarks
        self._gray: tuple[np.ndarray, np.ndarray] | None = None  # (previous, this) frame, grey
        self._confidence = min_detection_confidence
        self._workers: PoseWorkers | None = None
        self._models: list[Any]
        if processes:
            from carma.perception.poseworkers import PoseWorkers

            self._workers = PoseWorkers(workers, min_detection_confidence=min_detection_confidence).wait()
            # one static graph per worker process for discovery
            self._models = [self._workers.model(static_image_mode=True, worker=k) for k in range(workers)]
        else:
            # one static graph per worker (a graph runs one image at a time)
            self._models = [
                PoseModel(model_complexity=1, min_detection_confidence=min_detection_confidence) for _ in range(workers)
            ]
        self.model = self._models[0].check()
        # with processes, a thread per person waits on its worker, so every call is in flight
        threads = max(workers, max_persons) if processes else workers
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="carma-pose") if threads > 1 else None
        self._slots: list[_Slot] = []
        self._spare: list[Any] = []
        self._frames = 0
        self._hidden_until = 0  # video mode: no discovery for the lost before this frame

    @property
    def calls(self) -> int:
        """Model invocations, for benchmarks."""
        return sum(m.calls for m in self._all_models())

    @property
    def detections(self) -> int:
        """Model invocations that ran the person detector."""
        return sum(m.detections for m in self._all_models())

    def _all_models(self) -> list[PoseModel]:
        return [*self._models, *(s.model for s in self._slots), *self._spare]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        for model in self._all_models():
            model.close()
        if self._workers is not None:
            self._workers.close()

    def __enter__(self) -> MediaPipePose:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self) -> None:
        self._frames = 0
        self._hidden_until = 0
        self._gray = None
        for slot in self._slots:
            self._release(slot)
        self._slots = []

    def _map(self, fn: Callable[..., Any], jobs: Sequence[Any]) -> list[Any]:
        """``[fn(job) for job in jobs]``, on the worker threads when there are several."""
        if self._pool is None or len(jobs) < 2:
            return [fn(job) for job in jobs]
        return list(self._pool.map(fn, jobs))

    def _run(self, image: np.ndarray, model: PoseModel | None = None) -> KeyPoints:
        """One model call on a BGR image: zero or one pose, in that image's pixels."""
        import cv2

        h, w = image.shape[:2]
        scale = 1.0
        if min(h, w) < self.min_size:
            scale = self.min_size / min(h, w)
            image = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_LINEAR)
        kp = (model or self.model).landmarks(image, size=(w, h))
        if kp is None:
            return KeyPoints.empty()
        return KeyPoints(xy=kp[None, :, :2].astype(np.float32), visibility=kp[None, :, 2].astype(np.float32))

    def _cut(self, region: Any, margin: float, w: int, h: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = (float(v) for v in region)
        mx, my = (x1 - x0) * margin, (y1 - y0) * margin
        return max(0, int(x0 - mx)), max(0, int(y0 - my)), min(w, int(np.ceil(x1 + mx))), min(h, int(np.ceil(y1 + my)))

    def detect(self, image: np.ndarray, regions: Sequence[Sequence[float]] | Sequence[np.ndarray] = ()) -> KeyPoints:
        """Poses of everyone in a BGR frame; ``regions`` are xyxy boxes to look in first."""
        if image is None or getattr(image, "ndim", 0) != 3 or image.shape[2] != 3:
            raise PerceptionError(f"pose needs a BGR HxWx3 image, got shape {getattr(image, 'shape', None)}")
        h, w = image.shape[:2]
        boxes: list[Any] = list(regions[: self.max_persons])
        found: list[KeyPoints] = []
        if self.mode == VIDEO:
            self._track(image, boxes, found)
        else:
            for region in boxes:
                ix0, iy0, ix1, iy1 = self._cut(region, self.region_margin, w, h)
                if ix1 - ix0 < 16 or iy1 - iy0 < 16:
                    continue
                cut = image[iy0:iy1, ix0:ix1]
                if found:  # paint out people already found, so one region does not yield them twice
                    offset = np.array([ix0, iy0, ix0, iy0], np.float32)
                    cut = _paint_out(cut.copy(), [self._extent(k) - offset for k in found])
                kp = self._run(cut).translate(ix0, iy0)
                # the person moves little between frames: a pose far from the region's box is a
                # part of someone (or something) else; discovery below gets another chance
                if len(kp) and box_iou(self._extent(kp, reach=0.6), region) >= self.min_region_iou:
                    self._accept(kp, found, (ix1 - ix0, iy1 - iy0))
        lost_one = len(found) < len(boxes)
        if lost_one and self.mode == VIDEO and self._frames < self._hidden_until:
            lost_one = False  # discovery did not find them a moment ago (see REDISCOVER_EVERY)
        discover = lost_one or not boxes or self._frames % self.discover_every == 0
        self._frames += 1
        tracked = len(found)
        if discover and len(found) < self.max_persons:
            # one call per window, best first: painting people out and asking again would
            # make the model find fragments of them (an arm on the table, a chair); the
            # windows are independent, so they run on the workers (each on its own graph)
            windows = self._windows(w, h)
            if self.mode == VIDEO and found:
                # a newcomer is where nobody is tracked: skip the tiles the tracked persons
                # fill (they would only find those again); the whole frame is always asked
                extents = [self._extent(k) for k in found]
                windows = windows[:1] + [
                    win for win in windows[1:] if sum(box_overlap(win, e) for e in extents) < MAX_COVERED
                ]
            chunks = [windows[i :: len(self._models)] for i in range(len(self._models))]

            def run_chunk(job: tuple[PoseModel, list[tuple[int, int, int, int]]]) -> list[KeyPoints]:
                model, chunk = job
                return [self._run(image[y0:y1, x0:x1], model).translate(x0, y0) for x0, y0, x1, y1 in chunk]

            results: dict[tuple[int, int, int, int], KeyPoints] = {}
            for chunk, kps in zip(
                chunks, self._map(run_chunk, list(zip(self._models, chunks, strict=True))), strict=True
            ):
                results.update(zip(chunk, kps, strict=True))
            candidates = []
            for x0, y0, x1, y1 in windows:  # in the windows' order, as one thread would
                kp = results[(x0, y0, x1, y1)]
                if len(kp):
                    candidates.append((float(np.asarray(kp.scores)[0]), kp, (x1 - x0, y1 - y0)))
            for _, kp, size in sorted(candidates, key=lambda c: -c[0]):
                if len(found) >= self.max_persons:
                    break
                self._accept(kp, found, size)
            if lost_one and len(found) == tracked:  # looked for the lost and did not find them
                self._hidden_until = self._frames - 1 + REDISCOVER_EVERY
        return KeyPoints.merge(found)

    # -- video mode -------------------------------------------------------------------------
    def _release(self, slot: _Slot) -> None:
        slot.model.forget()
        self._spare.append(slot.model)

    def _slot_model(self, taken: list[Any]) -> Any:
        """A video graph for a newly tracked person: a spare one, or a new one. With worker
        processes, one on the worker that follows the fewest of ``taken`` (the persons'
        graphs), so the persons' calls run at once."""
        if self._workers is None:
            if self._spare:
                return self._spare.pop()
            return PoseModel(min_detection_confidence=self._confidence, static_image_mode=False)
        load = [0] * len(self._workers)
        for model in taken:
            load[self._workers.index(model)] += 1
        k = min(range(len(load)), key=load.__getitem__)
        for model in self._spare:
            if self._workers.index(model) == k:
                self._spare.remove(model)
                return model
        return self._workers.model(static_image_mode=False, worker=k)

    def _track(self, image: np.ndarray, regions: list[Any], found: list[KeyPoints]) -> None:
        """Video mode: each region's person from a graph of their own, on the workers."""
        h, w = image.shape[:2]
        slots: list[_Slot] = []
        free = list(self._slots)
        for region in regions:
            box = np.asarray(region, np.float32)
            best = max(free, key=lambda s: box_iou(s.box, box), default=None)
            if best is not None and box_iou(best.box, box) >= 0.5:
                free.remove(best)
                slot = best
            else:  # a person found anew (by discovery): a graph of their own
                slot = _Slot(self._slot_model([s.model for s in (*slots, *free)]))
            slot.box = box
            slots.append(slot)
        for slot in free:  # persons the tracker no longer passes
            self._release(slot)
        self._slots = slots
        extents = [s.extent for s in slots]
        if self.model_every > 1:
            import cv2

            grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            self._gray = (self._gray[1] if self._gray is not None else grey, grey)

        def follow(k: int) -> KeyPoints:
            slot, region = slots[k], regions[k]
            detect = slot.fresh or slot.age >= self.redetect_every
            # between the model's frames (the same for everyone) the flow carries the pose
            if not detect and self._frames % self.model_every:
                kp = self._flow(slot)
                if kp is not None and box_iou(self._extent(kp, reach=0.6), region) >= self.min_region_iou:
                    slot.age += 1  # the re-detection period counts frames, flowed or not
                    slot.last = kp
                    slot.extent = self._extent(kp)
                    return kp
            # the landmarks' region first; if it lost the person, a detection in the region's
            # cut-out; if that finds someone else, one with the other persons painted out
            for step in ("track", "detect", "paint")[1 if detect else 0 :]:
                if step != "track":
                    slot.model.forget()
                    slot.window = self._cut(region, self.region_margin, w, h)
                    slot.age = 0
                x0, y0, x1, y1 = slot.window
                if x1 - x0 < 16 or y1 - y0 < 16:
                    break
                cut = image[y0:y1, x0:x1]
                if step == "paint":
                    others = [e for j, e in enumerate(extents) if j != k and e is not None]
                    if not others:
                        break
                    offset = np.array([x0, y0, x0, y0], np.float32)
                    cut = _paint_out(cut.copy(), [e - offset for e in others])
                kp = self._run(cut, slot.model).translate(x0, y0)
                slot.age += 1
                if len(kp) and box_iou(self._extent(kp, reach=0.6), region) >= self.min_region_iou:
                    slot.extent = self._extent(kp)
                    slot.fresh = _near_edge(slot.extent, slot.window, w, h)  # re-centre the window
                    slot.last = kp
                    return kp
            slot.fresh = True  # lost here: discovery looks again
            slot.last = None
            return KeyPoints.empty()

        for slot, kp in zip(slots, self._map(follow, list(range(len(slots)))), strict=True):
            if len(kp):
                x0, y0, x1, y1 = slot.window
                self._accept(kp, found, (x1 - x0, y1 - y0))

    def _flow(self, slot: _Slot) -> KeyPoints | None:
        """The slot's previous pose carried to this frame by pyramidal Lucas-Kanade flow, within
        its window; ``None`` when there is none or the flow lost too many landmarks."""
        import cv2

        if slot.last is None or self._gray is None or not len(slot.last):
            return None
        x0, y0, x1, y1 = slot.window
        before, now = (g[y0:y1, x0:x1] for g in self._gray)
        if min(before.shape) < FLOW_WINDOW:
            return None
        xy = slot.last.xy[0]
        inside = (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)
        seen = inside & (slot.last.visibility[0] >= 0.5)
        if not seen.any():
            return None
        start = (xy[seen] - (x0, y0)).astype(np.float32).reshape(-1, 1, 2)
        moved, status, _ = cv2.calcOpticalFlowPyrLK(
            before, now, start, start.copy(), winSize=(FLOW_WINDOW, FLOW_WINDOW), maxLevel=FLOW_LEVELS
        )
        ok = status.reshape(-1).astype(bool)
        if ok.sum() < MIN_FOLLOWED * len(ok):
            return None
        step = (moved - start).reshape(-1, 2)
        # landmarks the flow did not follow (hidden, guessed) move with the person's median
        out = xy + np.median(step[ok], axis=0)
        out[np.flatnonzero(seen)[ok]] = xy[seen][ok] + step[ok]
        self.flowed += 1
        return KeyPoints(xy=out[None].astype(np.float32), visibility=slot.last.visibility.copy())

    def _windows(self, w: int, h: int) -> list[tuple[int, int, int, int]]:
        """The whole frame, then square windows (side = the shorter side, half overlap) when
        the frame is elongated: the model letterboxes to a square, so people in a wide frame
        of several become too small for it."""
        out = [(0, 0, w, h)]
        side = min(w, h)
        if not self.tiles or max(w, h) < 1.3 * side:
            return out
        step = side // 2
        span = max(w, h)
        starts = list(range(0, span - side + 1, step))
        if starts[-1] != span - side:
            starts.append(span - side)
        for s in starts:
            out.append((s, 0, s + side, h) if w >= h else (0, s, w, s + side))
        return out

    def _accept(self, kp: KeyPoints, found: list[KeyPoints], window: tuple[int, int]) -> bool:
        """Keep a pose that looks like a whole person and is not someone already found."""
        if not len(kp) or float(np.asarray(kp.scores)[0]) < self.min_score:
            return False
        vis = kp.visibility[0]
        core = [LANDMARK["nose"], LANDMARK["left_shoulder"], LANDMARK["right_shoulder"]]
        if float(vis[core].min()) < 0.5:
            return False
        xy = kp.xy[0]
        shoulders = float(np.linalg.norm(xy[LANDMARK["left_shoulder"]] - xy[LANDMARK["right_shoulder"]]))
        if shoulders < self.min_shoulder * min(window):
            return False
        # a head: face landmarks close together, the nose above the shoulders
        face_spread = float(np.ptp(xy[:11], axis=0).max())
        neck = (xy[LANDMARK["left_shoulder"]] + xy[LANDMARK["right_shoulder"]]) / 2
        if face_spread > 1.0 * shoulders or float(neck[1] - xy[LANDMARK["nose"], 1]) < 0.1 * shoulders:
            return False
        box = kp.boxes()[0]
        for other in found:
            ob = other.boxes()[0]
            if box_overlap(box, ob) > 0.3 or box_overlap(ob, box) > 0.3:
                return False
        found.append(kp)
        return True

    @staticmethod
    def _extent(kp: KeyPoints, reach: float = 0.2) -> np.ndarray:
        """The area a found person covers: their workspace box (arms and hands included)."""
        return np.array(workspace_box(kp.xy[0], kp.visibility[0], reach=reach), np.float32)


def _near_edge(extent: np.ndarray, window: tuple[int, int, int, int], w: int, h: int, pad: float = 0.05) -> bool:
    """Whether a pose's extent comes within ``pad`` (of the window's size) of one of the
    window's edges that is not the frame's: the person is moving out of the window."""
    x0, y0, x1, y1 = window
    px, py = pad * (x1 - x0), pad * (y1 - y0)
    return bool(
        (x0 > 0 and extent[0] < x0 + px)
        or (y0 > 0 and extent[1] < y0 + py)
        or (x1 < w and extent[2] > x1 - px)
        or (y1 < h and extent[3] > y1 - py)
    )


def _paint_out(image: np.ndarray, boxes: Sequence[np.ndarray], pad: float = 0.05) -> np.ndarray:
    """Fill each (slightly enlarged) box with flat grey: the detector then ignores that person."""
    h, w = image.shape[:2]
    for b in boxes:
        x0, y0, x1, y1 = (float(v) for v in b)
        px, py = (x1 - x0) * pad, (y1 - y0) * pad
        ix0, iy0 = max(0, int(x0 - px)), max(0, int(y0 - py))
        ix1, iy1 = min(w, int(x1 + px) + 1), min(h, int(y1 + py) + 1)
        if ix1 > ix0 and iy1 > iy0:
            image[iy0:iy1, ix0:ix1] = 127
    return image


def box_iou(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """Intersection over union of two xyxy boxes (0 when either is empty)."""
    ix = max(0.0, min(float(a[2]), float(b[2])) - max(float(a[0]), float(b[0])))
    iy = max(0.0, min(float(a[3]), float(b[3])) - max(float(a[1]), float(b[1])))
    inter = ix * iy
    ua = max(0.0, float(a[2]) - float(a[0])) * max(0.0, float(a[3]) - float(a[1]))
    ub = max(0.0, float(b[2]) - float(b[0])) * max(0.0, float(b[3]) - float(b[1]))
    union = ua + ub - inter
    return inter / union if union > 0 else 0.0


def box_overlap(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """Intersection over the area of ``a``: how much of ``a`` lies inside ``b``."""
    ix = max(0.0, min(float(a[2]), float(b[2])) - max(float(a[0]), float(b[0])))
    iy = max(0.0, min(float(a[3]), float(b[3])) - max(float(a[1]), float(b[1])))
    area = max(0.0, float(a[2]) - float(a[0])) * max(0.0, float(a[3]) - float(a[1]))
    return ix * iy / area if area > 0 else 1.0


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of ``(n, 4)`` and ``(m, 4)`` xyxy boxes."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)
