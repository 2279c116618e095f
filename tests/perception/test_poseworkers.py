"""Pose graphs in worker processes: the same landmarks as in-process, and failures told in one line."""

from __future__ import annotations

import multiprocessing
import os
import signal

import numpy as np
import pytest
from person_composites import compose

from carma.errors import PerceptionError
from carma.perception.posemodel import PoseModel
from carma.perception.poseworkers import PoseWorkers

pytestmark = [pytest.mark.dataset, pytest.mark.slow]


@pytest.fixture(scope="module")
def workers():
    pool = PoseWorkers(2).wait()
    yield pool
    pool.close()


def test_a_worker_graph_gives_the_in_process_landmarks_to_the_bit(scene_crops, workers):
    here = PoseModel(static_image_mode=False)
    there = workers.model(static_image_mode=False)
    static_here, static_there = PoseModel(), workers.model(static_image_mode=True)
    try:
        for step in range(0, 40, 4):  # a video graph follows its person from call to call
            image = compose(scene_crops, ["A"], step)
            a, b = here.landmarks(image, size=(640, 600)), there.landmarks(image, size=(640, 600))
            assert a is not None and b is not None
            assert np.array_equal(a, b)
            assert np.array_equal(static_here.landmarks(image), static_there.landmarks(image))
        nobody = np.full((300, 320, 3), 127, np.uint8)
        assert here.landmarks(nobody) is None and there.landmarks(nobody) is None
        assert (there.calls, there.detections) == (here.calls, here.detections)
        assert there.detections < there.calls  # it tracked between detections
    finally:
        here.close()
        static_here.close()


def test_new_graphs_go_to_the_worker_hosting_fewest(workers):
    models = [workers.model(static_image_mode=False) for _ in range(4)]
    assert sorted(workers.index(m) for m in models) == [0, 0, 1, 1]


def test_a_dead_worker_is_one_line_and_close_ends_them_all(scene_crops):
    pool = PoseWorkers(2).wait()
    pids = pool.pids()
    model = pool.model(static_image_mode=True, worker=0)
    os.kill(pids[0], signal.SIGKILL)
    with pytest.raises(PerceptionError, match="pose worker process ended") as err:
        model.landmarks(compose(scene_crops, ["A"], 0))
    assert "\n" not in str(err.value)
    pool.close()
    assert not [p for p in multiprocessing.active_children() if p.pid in pids]


def test_workers_must_be_at_least_one():
    with pytest.raises(ValueError, match="pose workers must be >= 1"):
        PoseWorkers(0)
