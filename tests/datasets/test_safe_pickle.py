"""The restricted unpickler builds arrays and plain values and refuses everything else."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from carma.datasets import load_pickle, loads_restricted
from carma.errors import DatasetError, UnsafePickleError


class _RunsCode:
    """Unpickling this with plain pickle would call os.system."""

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, ("touch /tmp/carma-pwned",))


@pytest.mark.parametrize(
    "value",
    [
        # the dataset's shape: person id -> list of message dicts with a BGR crop
        {"id_1": [{"action": "idle", "image": np.zeros((4, 5, 3), np.uint8), "timestamp": 1.5, "trigger": False}]},
        # numpy scalars and several dtypes
        [np.float64(3.25), np.arange(6, dtype=np.int16).reshape(2, 3), np.ones(3, np.float32)],
        # plain containers
        {"a": (1, 2.0, "x", None, True), "b": {1, 2}, "c": frozenset({3}), "d": b"bytes", "e": complex(1, 2)},
    ],
)
def test_round_trips_arrays_and_plain_values(value: object) -> None:
    loaded = loads_restricted(pickle.dumps(value, protocol=4))
    assert pickle.dumps(loaded, protocol=4) == pickle.dumps(value, protocol=4)


def test_refuses_code_execution(tmp_path: Path) -> None:
    marker = Path("/tmp/carma-pwned")
    marker.unlink(missing_ok=True)
    path = tmp_path / "hostile.pkl"
    path.write_bytes(pickle.dumps({"id_x": [_RunsCode()]}))
    with pytest.raises(UnsafePickleError, match=r"hostile\.pkl: unsafe pickle, refusing to build (posix|os)\.system"):
        load_pickle(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"", "corrupt pickle"),  # empty file
        (b"\x80\x04garbage", "corrupt pickle"),  # truncated stream
        (pickle.dumps({"a": 1})[:-3], "corrupt pickle"),  # cut short
        (pickle.dumps(Path("/etc")), "unsafe pickle"),  # an innocent-looking class is still refused
    ],
)
def test_corrupt_or_foreign_pickles_are_one_line_errors(tmp_path: Path, payload: bytes, message: str) -> None:
    path = tmp_path / "bad.pkl"
    path.write_bytes(payload)
    with pytest.raises(DatasetError, match=message) as info:
        load_pickle(path)
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value)
