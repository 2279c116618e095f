"""Readers for the CARMA dataset: scenes, frames, objects, ground truth and runs."""

from carma.datasets.carma import (
    CarmaScene,
    FrameRef,
    ObjectInstance,
    RunFolder,
    correct_entry,
    read_image,
    read_json,
    read_result_folder,
    read_timeline,
    read_triplet_file,
)
from carma.datasets.paths import ENV_VAR, cache_dir, data_root, find_scenes, is_dataset_scene, resolve_scene
from carma.datasets.safe_pickle import RestrictedUnpickler, load_pickle, loads_restricted

__all__ = [
    "ENV_VAR",
    "CarmaScene",
    "FrameRef",
    "ObjectInstance",
    "RestrictedUnpickler",
    "RunFolder",
    "cache_dir",
    "correct_entry",
    "data_root",
    "find_scenes",
    "is_dataset_scene",
    "load_pickle",
    "loads_restricted",
    "read_image",
    "read_json",
    "read_result_folder",
    "read_timeline",
    "read_triplet_file",
    "resolve_scene",
]
