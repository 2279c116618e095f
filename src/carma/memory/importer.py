"""Put a CARMA dataset scene (and its published runs) into Memory, under the dataset's own ids.

Example::

    from carma.datasets import CarmaScene
    from carma.memory import open_memory
    from carma.memory.importer import import_run, import_scene

    scene = CarmaScene.open("../shared/datasets/carma/scene_009_PsortO")
    with open_memory("sqlite:///out/memory.db") as store:
        import_scene(store, scene)
        run_id = import_run(store, scene, "False-True-False")
        print(store.object_state("object_3", run_id=run_id))

Both are idempotent: importing twice stores nothing twice.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from carma.datasets.carma import CarmaScene, read_image
from carma.errors import DatasetError
from carma.memory.base import Instance, MemoryStore, Observation, RunRecord
from carma.types import ROBOT_HAND, TimedTriplet

logger = logging.getLogger(__name__)


def _jpeg_file(path: Path) -> bytes:
    """A reference image as JPEG bytes: a JPEG file as it is, anything else re-encoded."""
    if path.suffix.lower() in (".jpg", ".jpeg"):
        try:
            return path.read_bytes()
        except OSError as e:
            raise DatasetError(f"{path}: cannot read ({e.strerror or e})") from e
    return encode_jpeg(read_image(path))


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """BGR uint8 image to JPEG bytes."""
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DatasetError(f"cannot encode an image of shape {image.shape} as JPEG")
    return bytes(buf.tobytes())


def scene_persons(scene: CarmaScene) -> dict[str, np.ndarray | None]:
    """Person ids of a scene (timeline first, then the first frame) with a first-frame crop each."""
    persons: dict[str, np.ndarray | None] = {}
    if (scene.root / "ground_truth.json").exists():
        for pid in scene.timeline:
            persons[pid] = None
    if scene.frames:
        first = scene.frames[0].load()
        for view in first.persons:
            persons[view.person_id] = view.crop
    return persons


def import_scene(store: MemoryStore, scene: CarmaScene) -> int:
    """Store a scene's objects (reference crops), persons and robot hand; returns how many instances.

    Objects keep the dataset's ids (``object_1`` …, kind ``object``), persons the ids of the
    timeline and the first frame (kind ``person``, the first frame's crop as observation),
    and ``robot_hand`` becomes kind ``robot`` where the scene has one.
    """
    t0 = scene.frames[0].timestamp if scene.frames else time.time()
    t1 = scene.frames[-1].timestamp if scene.frames else t0
    source = f"{scene.name}/reference"
    observations: list[Observation] = []
    count = 0
    for obj in scene.objects:
        kind = "robot" if obj.id == ROBOT_HAND else "object"
        store.upsert_instance(
            Instance(
                obj.id,
                kind,
                obj.id,
                first_seen=t0,
                last_seen=t0,
                meta={"scene": scene.name, "reference": obj.path.name},
            )
        )
        observations.append(Observation(obj.id, t0, source=source, crop_jpeg=_jpeg_file(obj.path)))
        count += 1
    hand = scene.robot_hand
    if hand is not None and all(o.id != ROBOT_HAND for o in scene.objects):
        store.upsert_instance(
            Instance(
                ROBOT_HAND,
                "robot",
                ROBOT_HAND,
                first_seen=t0,
                last_seen=t0,
                meta={"scene": scene.name, "reference": hand.name},
            )
        )
        observations.append(Observation(ROBOT_HAND, t0, source=source, crop_jpeg=_jpeg_file(hand)))
        count += 1
    for pid, crop in scene_persons(scene).items():
        store.upsert_instance(Instance(pid, "person", pid, first_seen=t0, last_seen=t1, meta={"scene": scene.name}))
        if crop is not None:
            observations.append(
                Observation(pid, t0, source=f"{scene.name}/person_actions", crop_jpeg=encode_jpeg(crop))
            )
        count += 1
    new = store.add_observations(observations)
    logger.info("%s: %d instances in memory (%d new reference crops)", scene.name, count, new)
    return count


def run_id_for(scene: CarmaScene, run_name: str) -> str:
    """The Memory run id of a published run: ``<scene>/<run>``."""
    return f"{scene.name}/{run_name}"


def import_run(store: MemoryStore, scene: CarmaScene, run_name: str) -> str:
    """Store a published run's triplets (``runs/<run_name>``) as a Memory run; returns its id."""
    folder = scene.run(run_name)
    results = folder.results
    configuration = folder.configuration.value if folder.configuration is not None else run_name
    run_id = run_id_for(scene, run_name)
    started = results[0].t if results else (scene.frames[0].timestamp if scene.frames else time.time())
    store.start_run(
        RunRecord(
            id=run_id,
            configuration=configuration,
            backend=f"published:{run_name}",
            started=started,
            meta={"scene": scene.name, "run": run_name, "source": "dataset"},
        )
    )
    known = {i.id for i in store.instances()}
    for actor in sorted({r.actor for r in results} - known):
        store.upsert_instance(Instance(actor, "person", actor, meta={"scene": scene.name}))
    triplets = [
        TimedTriplet(
            t=r.t,
            actor=r.actor,
            triplet=r.triplet,
            meta={
                **r.meta,
                "configuration": configuration,
                "reasoner": f"published:{run_name}",
                "prompt": str(r.meta.get("file", "")),
            },
        )
        for r in results
    ]
    new = store.add_triplets(run_id, triplets)
    timings = dict(folder.processing_time or {})
    store.finish_run(run_id, counts={"triplets": len(triplets)}, timings=timings)
    logger.info("%s: run %s imported (%d triplets, %d new)", scene.name, run_name, len(triplets), new)
    return run_id
