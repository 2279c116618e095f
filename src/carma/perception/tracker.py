"""Person Tracker: a stable id per person across frames, occlusions and re-entry.

Two layers, each ``update(...)`` + ``reset()``:

* :class:`PoseTracker` associates poses with tracks. Per frame it builds one cost matrix
  between every known track (seen now or lost recently) and every pose: box overlap of the
  person crops (only for tracks seen within ``max_gap`` frames: older positions say little)
  plus appearance distance (an HSV colour histogram of the torso, :func:`torso_embedding`).
  Hungarian assignment (scipy) solves it. A pair is allowed only when its appearance is
  close enough (``app_gate``) *and* either the boxes overlap or the appearance alone is very
  close (``reid_gate``): so two people who swap places swap their boxes, not their ids, and a
  person coming back after an occlusion is recognised by the torso colours. Poses left over
  are looked up in Memory (``nearest_instance(kind="person")``) when a store is given, which
  carries re-identification across a tracker reset or a restart; only then a new id is made.
* :class:`PersonTracker` is the pipeline component: ``update(frame) -> frame`` runs the pose
  model (looking first where tracks were), the tracker, and cuts each person's crop from the
  projected pose (upper body plus the hands' workspace, :func:`carma.perception.pose.workspace_box`),
  returned as :class:`carma.types.PersonView` s in the frame. Ids and observations go to
  Memory when a store is given.

:class:`TrackerOptions` is the one object that says how poses are found: ``mode`` is
:data:`~carma.perception.pose.STATIC` for recordings (every pose from its own pixels, so a
run is bit-identical each time) and :data:`~carma.perception.pose.VIDEO` for the live loop
(a tracked person's pose from the previous frame's region, person detection only when they
are lost or every :data:`~carma.perception.pose.REDETECT_EVERY` frames); see
:mod:`carma.perception.pose`. ``PersonTracker.update`` is :meth:`PersonTracker.poses`
followed by :meth:`PersonTracker.track`: the first needs only the frames before (it looks
where its own last poses were), so :mod:`carma.perception.stages` runs the two on
different threads.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.memory.identity import INFEASIBLE, InstanceIds, Sighting, assign
from carma.perception.appearance import EMBEDDING_SIZE, hsv_embedding
from carma.perception.pose import LANDMARK, MODES, STATIC, VIDEO, KeyPoints, MediaPipePose, iou_matrix, workspace_box
from carma.types import Frame, PersonView

logger = logging.getLogger(__name__)


def torso_embedding(image: np.ndarray, xy: np.ndarray, visibility: np.ndarray | None = None) -> np.ndarray:
    """Appearance of one person: :func:`carma.perception.appearance.hsv_embedding` of the chest.

    The chest (between the shoulders, from just below them down ``0.8`` shoulder widths, or to
    the hips if those are visible and higher; at a table the hips are hidden and guessed) is
    what stays visible and keeps its colours while arms move and objects pass. Returns
    ``float32 (54,)``; zeros when the torso is outside the image.
    """
    h, w = image.shape[:2]
    ls, rs = xy[LANDMARK["left_shoulder"]], xy[LANDMARK["right_shoulder"]]
    lh, rh = xy[LANDMARK["left_hip"]], xy[LANDMARK["right_hip"]]
    s = float(np.linalg.norm(ls - rs))
    x0, x1 = sorted((float(ls[0]), float(rs[0])))
    inset = 0.2 * (x1 - x0)
    x0, x1 = x0 + inset, x1 - inset
    y0 = min(float(ls[1]), float(rs[1])) + 0.15 * s
    y1 = y0 + 0.8 * s
    hips_seen = visibility is not None and min(float(visibility[LANDMARK[k]]) for k in ("left_hip", "right_hip")) > 0.5
    if hips_seen:
        y1 = min(y1, max(float(lh[1]), float(rh[1])))
    ix0, iy0, ix1, iy1 = max(0, int(x0)), max(0, int(y0)), min(w, int(x1)), min(h, int(y1))
    if ix1 - ix0 < 3 or iy1 - iy0 < 3:
        return np.zeros(EMBEDDING_SIZE, np.float32)
    return hsv_embedding(image[iy0:iy1, ix0:ix1])


@dataclass
class TrackedPersons:
    """The tracker's output: ``ids[i]`` owns ``keypoints[i]``, ``boxes[i]`` (crop, xyxy) and
    ``embeddings[i]``; ``reidentified[i]`` says the id came back from a lost track or Memory."""

    ids: list[str]
    keypoints: KeyPoints
    boxes: np.ndarray
    embeddings: np.ndarray
    reidentified: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.ids)
        if len(self.keypoints) != n:
            raise ValueError(f"keypoints must hold {n} poses, got {len(self.keypoints)}")
        self.boxes = np.asarray(self.boxes, np.float32).reshape(-1, 4)
        if self.boxes.shape != (n, 4):
            raise ValueError(f"boxes must be shape ({n}, 4), got {self.boxes.shape}")
        if len(self.embeddings) != n:
            raise ValueError(f"embeddings must hold {n} rows, got {len(self.embeddings)}")
        if not self.reidentified:
            self.reidentified = [False] * n

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def empty(cls) -> TrackedPersons:
        return cls([], KeyPoints.empty(), np.zeros((0, 4), np.float32), np.zeros((0, EMBEDDING_SIZE), np.float32))


@dataclass
class _Track:
    id: str
    box: np.ndarray
    embedding: np.ndarray
    last_frame: int
    first_t: float
    hits: int = 1
    gallery: list[np.ndarray] = field(default_factory=list)

    def distance(self, embeddings: np.ndarray) -> np.ndarray:
        """Smallest distance of each embedding to the track's recent appearances: one odd
        frame (a leaning torso, an arm across it) does not make the person a stranger."""
        gallery = np.array(self.gallery or [self.embedding], np.float32)
        return np.linalg.norm(gallery[:, None, :] - embeddings[None, :, :], axis=2).min(axis=0)

    def add(self, embedding: np.ndarray, size: int) -> None:
        if float(np.linalg.norm(embedding)) == 0:
            return
        self.embedding = embedding
        self.gallery.append(embedding)
        del self.gallery[:-size]


class PoseTracker:
    """Hungarian association of poses to person ids by crop overlap and torso appearance.

    Args:
        memory: a :mod:`carma.memory` store; person ids and observations are written to it
            and poses no track claims are re-identified through ``nearest_instance``.
        max_gap: a track's box is used for overlap only this many frames after it was seen.
        max_lost: a track not seen for this many frames is forgotten (Memory still knows it).
        min_iou: boxes overlapping less than this do not count as "same place".
        app_gate: appearance distances above this never match (a different person).
        reid_gate: appearance distances below this match even without overlap (re-entry, swaps).
        gallery_size: a track remembers this many recent torso embeddings; its distance to a
            pose is the smallest over them.
        memory_gate: the largest cosine distance (Memory's measure) at which Memory's nearest
            person is taken to be this one.
        store_crops: also write each observation's crop as JPEG into Memory.
        id_prefix: new ids are ``f"{id_prefix}{n}"``, ``n`` after the highest already in Memory.
    """

    def __init__(
        self,
        memory: Any = None,
        *,
        max_gap: int = 5,
        max_lost: int = 300,
        min_iou: float = 0.2,
        app_gate: float = 0.8,
        reid_gate: float = 0.55,
        gallery_size: int = 30,
        memory_gate: float = 0.3,
        w_position: float = 1.0,
        w_appearance: float = 2.0,
        store_crops: bool = True,
        id_prefix: str = "person_",
        source: str = "person_tracker",
    ) -> None:
        self.memory = memory
        self.max_gap = max_gap
        self.max_lost = max_lost
        self.min_iou = min_iou
        self.app_gate = app_gate
        self.reid_gate = reid_gate
        self.gallery_size = gallery_size
        self.memory_gate = memory_gate
        self.w_position = w_position
        self.w_appearance = w_appearance
        self.store_crops = store_crops
        self.id_prefix = id_prefix
        self.source = source
        self._tracks: list[_Track] = []
        self._frame = -1
        self.ids = InstanceIds(memory, "person", id_prefix, source)

    def reset(self) -> None:
        """Forget every track (Memory, if any, keeps them for re-identification)."""
        self._tracks = []
        self._frame = -1

    @property
    def tracks(self) -> list[str]:
        return [t.id for t in self._tracks]

    def update(self, poses: KeyPoints, frame: Frame) -> TrackedPersons:
        """Assign an id to each pose of ``frame`` (whose ``image`` the poses were found in)."""
        self._frame += 1
        image = frame.image
        if image is None:
            raise PerceptionError(f"frame {frame.index}: the person tracker needs the full image")
        h, w = image.shape[:2]
        n = len(poses)
        boxes = np.array([workspace_box(poses.xy[i], poses.visibility[i], (w, h)) for i in range(n)], np.float32)
        boxes = boxes.reshape(-1, 4)
        emb = np.array([torso_embedding(image, poses.xy[i], poses.visibility[i]) for i in range(n)], np.float32)
        emb = emb.reshape(n, -1) if n else np.zeros((0, EMBEDDING_SIZE), np.float32)

        tracks = self._tracks
        assigned: dict[int, _Track] = {}
        reid = [False] * n
        if tracks and n:
            iou = iou_matrix(np.array([t.box for t in tracks]), boxes)
            app = np.array([t.distance(emb) for t in tracks])
            recent = np.array([self._frame - t.last_frame <= self.max_gap for t in tracks])[:, None]
            near = recent & (iou >= self.min_iou)
            cost = self.w_appearance * app + self.w_position * (1.0 - np.where(recent, iou, 0.0))
            feasible = (app <= self.app_gate) & (near | (app <= self.reid_gate))
            cost = np.where(feasible, cost, INFEASIBLE)
            if logger.isEnabledFor(logging.DEBUG):
                logger.debug(
                    "frame %d: tracks %s\niou\n%s\nappearance\n%s",
                    frame.index,
                    [t.id for t in tracks],
                    np.round(iou, 2),
                    np.round(app, 2),
                )
            for r, c in assign(cost):
                assigned[c] = tracks[r]
                reid[c] = self._frame - tracks[r].last_frame > 1
        taken = {t.id for t in assigned.values()}
        ids: list[str] = []
        new_tracks: list[_Track] = []
        for j in range(n):
            track = assigned.get(j)
            if track is None:
                # Memory ranks by cosine distance to an instance's mean appearance (steadier than
                # one frame's, so a looser gate than ``reid_gate``: different people measured >= 0.38)
                found = self.ids.reidentify(emb[j], taken, self.memory_gate)
                if found is not None:
                    reid[j] = True
                    logger.info("frame %d: re-identified %s through Memory", frame.index, found)
                    track = _Track(found, boxes[j], emb[j], self._frame, frame.timestamp)
                    # a lost local track with that id is the same person: replace it
                    self._tracks = [t for t in self._tracks if t.id != found]
                else:
                    track = _Track(self.ids.new(), boxes[j], emb[j], self._frame, frame.timestamp)
                    logger.debug("frame %d: new person %s", frame.index, track.id)
                track.add(emb[j], self.gallery_size)
                new_tracks.append(track)
                taken.add(track.id)
            else:
                track.box = boxes[j]
                track.add(emb[j], self.gallery_size)
                track.last_frame = self._frame
                track.hits += 1
            ids.append(track.id)
        self._tracks = [t for t in self._tracks if self._frame - t.last_frame <= self.max_lost] + new_tracks
        out = TrackedPersons(ids=ids, keypoints=poses, boxes=boxes, embeddings=emb, reidentified=reid)
        if self.memory is not None and n:
            self._write(out, frame)
        return out

    def _write(self, persons: TrackedPersons, frame: Frame) -> None:
        image = frame.image
        assert image is not None
        sightings = []
        for i, pid in enumerate(persons.ids):
            track = next(t for t in self._tracks if t.id == pid)
            x0, y0, x1, y1 = (float(v) for v in persons.boxes[i])
            crop = image[int(y0) : int(np.ceil(y1)), int(x0) : int(np.ceil(x1))] if self.store_crops else None
            sightings.append(Sighting(pid, track.first_t, (x0, y0, x1, y1), persons.embeddings[i], crop))
        self.ids.record(frame.timestamp, sightings)


#: Frames between two discovery passes (the search for newcomers over the whole frame) by
#: mode: a recording keeps the 5 it was tuned with; on a camera at 15 frames/s, 15 frames
#: (a newcomer found within 1 s) keep discovery's 1-7 model calls off most frames.
DISCOVER_EVERY = {STATIC: 5, VIDEO: 15}


@dataclass(frozen=True)
class TrackerOptions:
    """How :class:`PersonTracker` finds poses (see the module docstring).

    Args:
        mode: ``"static"`` (recordings: deterministic) or ``"video"`` (live: faster).
        max_persons: at most this many people per frame.
        discover_every: frames between discovery passes; ``None``: :data:`DISCOVER_EVERY` of the mode.
        workers: threads (or processes) for the pose model calls that can run at once (1: all
            in the caller's).
        processes: the pose graphs live in ``workers`` processes of their own, at a lower
            priority than the caller's (:mod:`carma.perception.poseworkers`), with the same
            results. The live loop uses them, so that the reasoner is served first.
        model_every: video mode: each tracked person's pose model runs on one frame in this
            many, their landmarks carried by optical flow in between
            (:class:`~carma.perception.pose.MediaPipePose`); 1: the model on every frame.
        min_crop: a person crop smaller than this (px) on a side is not passed on.
    """

    mode: str = STATIC
    max_persons: int = 4
    discover_every: int | None = None
    workers: int = 1
    processes: bool = False
    model_every: int = 1
    min_crop: int = 16

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"tracker mode must be one of {', '.join(MODES)}, got {self.mode!r}")

    def pose_model(self) -> MediaPipePose:
        every = self.discover_every if self.discover_every is not None else DISCOVER_EVERY[self.mode]
        return MediaPipePose(
            max_persons=self.max_persons,
            discover_every=every,
            mode=self.mode,
            workers=self.workers,
            processes=self.processes,
            model_every=self.model_every,
        )


class PersonTracker:
    """Pipeline component: full frame in, the same frame with one :class:`PersonView` per person out.

    ``pose`` is any object with ``detect(image, regions) -> KeyPoints`` (default: the
    :class:`MediaPipePose` that ``options`` describe); ``tracker`` a :class:`PoseTracker`
    (built with ``memory`` if not given). A frame without an image (dataset frames that carry
    crops already) passes through unchanged. A frame with nobody in it comes back with no persons.

    Each view's ``keypoints`` is a one-person :class:`KeyPoints` in crop pixels; ``box`` is the
    crop's box in the frame.
    """

    def __init__(
        self,
        pose: Any = None,
        *,
        tracker: PoseTracker | None = None,
        memory: Any = None,
        options: TrackerOptions | None = None,
    ) -> None:
        self.options = options or TrackerOptions()
        self.pose = pose if pose is not None else self.options.pose_model()
        self.tracker = tracker if tracker is not None else PoseTracker(memory=memory)
        self.min_crop = self.options.min_crop
        self.last: TrackedPersons = TrackedPersons.empty()
        self._regions: list[np.ndarray] = []
        self._warned_no_image = False

    def reset(self) -> None:
        self.tracker.reset()
        self.last = TrackedPersons.empty()
        self._regions = []
        reset = getattr(self.pose, "reset", None)
        if callable(reset):
            reset()

    def close(self) -> None:
        close = getattr(self.pose, "close", None)
        if callable(close):
            close()

    def __enter__(self) -> PersonTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, frame: Frame) -> Frame:
        """The frame with its persons (a frame without an image passes unchanged)."""
        return self.track(frame, self.poses(frame))

    def poses(self, frame: Frame) -> KeyPoints | None:
        """The pose stage: the frame's poses, looked for first where the last frame's were
        (their workspace boxes, the regions the tracker would pass); ``None`` without an image.
        Uses no state of :meth:`track`, so the two can run on different threads."""
        image = frame.image
        if image is None:
            return None
        poses = self.pose.detect(image, self._regions)
        h, w = image.shape[:2]
        # the same boxes PoseTracker.update makes of these poses (float32, clipped)
        boxes = np.array(
            [workspace_box(poses.xy[i], poses.visibility[i], (w, h)) for i in range(len(poses))], np.float32
        )
        self._regions = list(boxes.reshape(-1, 4))
        return poses

    def track(self, frame: Frame, poses: KeyPoints | None) -> Frame:
        """The tracking stage: ids for ``poses`` (from :meth:`poses` of this frame) and the
        frame with one :class:`PersonView` per person (Memory written here)."""
        image = frame.image
        if image is None or poses is None:
            if not self._warned_no_image:
                logger.info("frames without a full image (e.g. dataset crops) pass the person tracker unchanged")
                self._warned_no_image = True
            return frame
        tracked = self.tracker.update(poses, frame)
        self.last = tracked
        views: list[PersonView] = []
        for i, pid in enumerate(tracked.ids):
            x0, y0, x1, y1 = (float(v) for v in tracked.boxes[i])
            ix0, iy0, ix1, iy1 = int(x0), int(y0), int(np.ceil(x1)), int(np.ceil(y1))
            if ix1 - ix0 < self.min_crop or iy1 - iy0 < self.min_crop:
                logger.debug("frame %d: crop of %s too small, skipped", frame.index, pid)
                continue
            crop = np.ascontiguousarray(image[iy0:iy1, ix0:ix1])
            kp = tracked.keypoints[i].translate(-ix0, -iy0)
            views.append(
                PersonView(person_id=pid, timestamp=frame.timestamp, crop=crop, box=(x0, y0, x1, y1), keypoints=kp)
            )
        if not views:
            logger.debug("frame %d: nobody in view", frame.index)
        return replace(frame, persons=tuple(views))
