"""A restricted unpickler: numpy arrays and plain Python values, nothing else.

Pickle runs code on load (``__reduce__`` may name any callable). The CARMA dataset ships its
perception messages as pickles, so every load goes through :func:`load_pickle`, which only
resolves the handful of globals numpy needs to rebuild an array and refuses all others.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

from carma.errors import DatasetError, UnsafePickleError

# numpy 2 pickles name ``numpy._core``; numpy 1.x has ``numpy.core``. Both resolve to the
# same few constructors of the installed numpy.
_NUMPY_GLOBALS = {
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}
_PLAIN_GLOBALS = {
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "complex"),
    ("builtins", "bytearray"),
    ("collections", "OrderedDict"),
}


def _numpy_global(module: str, name: str) -> Any:
    import numpy as np

    if name == "ndarray":
        return np.ndarray
    if name == "dtype":
        return np.dtype
    try:
        from numpy._core import multiarray  # type: ignore[attr-defined,unused-ignore]
    except ImportError:  # numpy < 2
        from numpy.core import multiarray  # type: ignore[no-redef,unused-ignore]
    return getattr(multiarray, name)


class RestrictedUnpickler(pickle.Unpickler):
    """Builds numpy arrays, numpy scalars and plain values; refuses every other global."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS:
            return _numpy_global(module, name)
        if (module, name) in _PLAIN_GLOBALS:
            import builtins
            import collections

            return getattr(builtins if module == "builtins" else collections, name)
        raise UnsafePickleError(f"refusing to build {module}.{name}")


def loads_restricted(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with :class:`RestrictedUnpickler`; errors name ``source``."""
    try:
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except UnsafePickleError as e:
        raise UnsafePickleError(f"{source}: unsafe pickle, {e} (only numpy arrays and plain values are allowed)") from e
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        MemoryError,
    ) as e:
        raise DatasetError(f"{source}: corrupt pickle ({type(e).__name__}: {e})") from e


def load_pickle(path: Path) -> Any:
    """Read and safely unpickle one file."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e.strerror or e})") from e
    return loads_restricted(data, str(path))
