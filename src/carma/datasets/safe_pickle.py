"""A restricted unpickler: numpy arrays and plain Python values, nothing else.

Pickle runs code on load (``__reduce__`` may name any callable). The CARMA dataset ships its
perception messages as pickles, so every load goes through :func:`load_pickle`, which only
resolves the handful of globals numpy needs to rebuild an array and refuses all others.

A tiny hostile file must not be able to take the machine's memory or stack either:

- memory: an array (or ``bytearray``, or numpy scalar) is only built if the pickle's own bytes
  can fill it: allocations not backed by data in the file (``_reconstruct`` with a shape,
  ``bytearray(n)``) draw on a budget of the file's size, and an array's state must carry
  exactly its bytes; object-dtype arrays are refused (their elements are not bounded);
- copies: what memo references make the unpickler copy (a memoised 1 MB ``bytes`` turned
  into a ``bytearray`` 2500 times, one shared buffer as the data of 2500 byte-swapped arrays,
  a ``set`` of one memoised list built 1000 times) counts against :data:`MAX_BUILT_BYTES` in
  total, and building stops after :data:`MAX_SECONDS`;
- stack: the nesting depth of the objects is bounded (:data:`MAX_DEPTH`) by a linear scan of
  the opcodes before anything is built, and checked again on the result, iteratively;
- a path that is not a regular file (a FIFO named ``*.pkl``) is refused without blocking.
"""

from __future__ import annotations

import io
import operator
import pickle
import pickletools
import time
from pathlib import Path
from typing import Any, ClassVar

from carma.errors import DatasetError, UnsafePickleError

#: Deepest nesting of containers a pickle may build (the dataset's messages nest about 5 deep).
MAX_DEPTH = 100
#: Most bytes one pickle may have copied into arrays, ``bytearray``s and sets, memo
#: references included (a dataset frame builds about its own size, well under 1 MB).
MAX_BUILT_BYTES = 256 * 2**20
#: Longest one pickle may take to build (a dataset frame takes milliseconds).
MAX_SECONDS = 10.0
#: What one element of a set, frozenset or OrderedDict costs at least (hash slot, entry).
_ITEM_BYTES = 64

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


class _TooLarge(UnsafePickleError):
    """An allocation the pickle's bytes cannot fill."""


#: The pure-Python unpickler (its opcode table can be amended); untyped in the stubs.
_PyUnpickler: Any = pickle._Unpickler


class RestrictedUnpickler(_PyUnpickler):
    """Builds numpy arrays, numpy scalars and plain values; refuses every other global.

    The pure-Python unpickler, so that array construction (``REDUCE``, ``NEWOBJ``, ``BUILD``)
    can be checked before numpy allocates: ``budget`` bytes (default: the stream's size) is
    all that may be allocated beyond the data the stream carries itself.
    """

    dispatch: ClassVar[dict[int, Any]] = dict(_PyUnpickler.dispatch)

    def __init__(self, file: Any, *, budget: int | None = None) -> None:
        super().__init__(file)
        if budget is None:
            try:
                budget = len(file.getbuffer())
            except AttributeError:
                budget = 0
        self.budget = budget
        self.built = 0
        self._deadline = time.monotonic() + MAX_SECONDS

    # -- allocation accounting ------------------------------------------------------
    def _spend(self, nbytes: int, what: str) -> None:
        if nbytes > self.budget:
            raise _TooLarge(f"refusing to allocate {what} of {nbytes} bytes (the pickle's data cannot fill it)")
        self.budget -= nbytes

    def _copy(self, nbytes: int, what: str) -> None:
        """Count a copy (of data the stream may spell once and reference many times)."""
        self.built += nbytes
        if self.built > MAX_BUILT_BYTES:
            raise _TooLarge(
                f"refusing to build {what}: over {MAX_BUILT_BYTES} bytes built in all (memo references copied)"
            )
        if time.monotonic() > self._deadline:
            raise _TooLarge(f"refusing to build on: over {MAX_SECONDS:g} s")

    def find_class(self, module: str, name: str) -> Any:
        import numpy as np

        if (module, name) in _NUMPY_GLOBALS:
            found = _numpy_global(module, name)
            if name == "_reconstruct":
                return self._reconstruct
            if name == "scalar":
                return self._scalar
            if name == "dtype":
                return self._dtype
            assert found is np.ndarray
            return found
        if (module, name) in _PLAIN_GLOBALS:
            import builtins
            import collections

            if (module, name) == ("builtins", "bytearray"):
                return self._bytearray
            found = getattr(builtins if module == "builtins" else collections, name)
            return found if found is complex else self._collection(found)
        raise UnsafePickleError(f"refusing to build {module}.{name}")

    def _reconstruct(self, subtype: Any, shape: Any, dtype: Any) -> Any:
        import numpy as np

        if subtype is not np.ndarray:
            raise UnsafePickleError(f"refusing to reconstruct {getattr(subtype, '__name__', type(subtype).__name__)}")
        dims = _shape(shape)
        self._spend(_count(dims) * np.dtype(_plain_dtype(dtype)).itemsize, f"an array of shape {dims}")
        return _numpy_global("numpy._core.multiarray", "_reconstruct")(np.ndarray, dims, _plain_dtype(dtype))

    def _scalar(self, dtype: Any, *args: Any) -> Any:
        import numpy as np

        if not isinstance(dtype, np.dtype) or dtype.hasobject:
            raise UnsafePickleError("refusing to build an object-dtype numpy scalar")
        if not args or not isinstance(args[0], bytes):
            raise UnsafePickleError("refusing a numpy scalar without its bytes")
        if len(args[0]) != dtype.itemsize:
            raise DatasetError(f"numpy scalar of {dtype} needs {dtype.itemsize} bytes, got {len(args[0])}")
        return _numpy_global("numpy._core.multiarray", "scalar")(dtype, args[0])

    def _dtype(self, spec: Any, *args: Any) -> Any:
        import numpy as np

        result = np.dtype(_plain_dtype(spec), *args)
        if result.hasobject:
            raise UnsafePickleError("refusing an object dtype (only arrays of plain numbers)")
        return result

    def _bytearray(self, *args: Any) -> bytearray:
        if args:
            try:
                n = operator.index(args[0])
            except TypeError:
                self._copy(_size_of(args[0]), "a bytearray")
            else:
                self._spend(max(n, 0), "a bytearray")
        return bytearray(*args)

    def _collection(self, kind: type) -> Any:
        """``set``/``frozenset``/``OrderedDict`` whose items are counted before they are copied."""

        def build(*args: Any) -> Any:
            if args:
                self._copy(_size_of(args[0], _ITEM_BYTES), f"a {kind.__name__}")
            return kind(*args)

        return build

    # -- opcodes that would build an array without the checks above ----------------
    def load_reduce(self) -> None:
        _refuse_array_type(self.stack[-2])
        super().load_reduce()

    dispatch[pickle.REDUCE[0]] = load_reduce

    def load_newobj(self) -> None:
        _refuse_array_type(self.stack[-2])
        super().load_newobj()

    dispatch[pickle.NEWOBJ[0]] = load_newobj

    def load_newobj_ex(self) -> None:
        _refuse_array_type(self.stack[-3])
        super().load_newobj_ex()

    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex

    def load_build(self) -> None:
        import numpy as np

        state, inst = self.stack[-1], self.stack[-2]
        if isinstance(inst, np.ndarray):
            _check_array_state(state)
            self._copy(len(state[-1]), "array data")
        else:
            self._copy(0, "an object")  # the deadline
        super().load_build()
        if isinstance(inst, np.dtype) and inst.hasobject:
            raise UnsafePickleError("refusing an object dtype (only arrays of plain numbers)")

    dispatch[pickle.BUILD[0]] = load_build

    def load_additems(self) -> None:
        self._copy(0, "a set")  # items are references; the deadline still holds
        super().load_additems()

    dispatch[pickle.ADDITEMS[0]] = load_additems


def _size_of(value: Any, per_item: int = 1) -> int:
    """What copying ``value`` costs: its bytes, or ``per_item`` per element."""
    try:
        return len(value) * per_item
    except TypeError:
        return 0


def _refuse_array_type(func: Any) -> None:
    import numpy as np

    if func is np.ndarray:
        raise UnsafePickleError("refusing to call numpy.ndarray directly")


def _plain_dtype(spec: Any) -> Any:
    """A dtype spec as numpy's own pickles give it: a type string or a dtype object."""
    import numpy as np

    if isinstance(spec, (str, bytes)):
        spec = spec.decode("ascii", "replace") if isinstance(spec, bytes) else spec
        if np.dtype(spec).hasobject:
            raise UnsafePickleError("refusing an object dtype (only arrays of plain numbers)")
        return spec
    if isinstance(spec, np.dtype):
        if spec.hasobject:
            raise UnsafePickleError("refusing an object dtype (only arrays of plain numbers)")
        return spec
    raise UnsafePickleError(f"refusing a dtype given as {type(spec).__name__}")


def _shape(shape: Any) -> tuple[int, ...]:
    if not isinstance(shape, tuple) or len(shape) > 32 or not all(type(d) is int and d >= 0 for d in shape):
        raise DatasetError(f"bad array shape {shape!r:.60}")
    return shape


def _count(dims: tuple[int, ...]) -> int:
    n = 1
    for d in dims:
        n *= d
    return n


def _check_array_state(state: Any) -> None:
    """``ndarray.__setstate__``'s argument: ``(version, shape, dtype, fortran, rawdata)``,
    the data being exactly the array's bytes."""
    import numpy as np

    if not isinstance(state, tuple) or len(state) not in (4, 5):
        raise DatasetError("bad array state")
    shape, dtype, raw = state[-4], state[-3], state[-1]
    dims = _shape(shape)
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise UnsafePickleError("refusing an object-dtype array (only arrays of plain numbers)")
    if not isinstance(raw, (bytes, bytearray)):
        raise UnsafePickleError(f"refusing array data given as {type(raw).__name__}")
    if _count(dims) * dtype.itemsize != len(raw):
        raise DatasetError(
            f"array of shape {dims} and dtype {dtype} needs {_count(dims) * dtype.itemsize} bytes, got {len(raw)}"
        )


# -- nesting depth -----------------------------------------------------------------
class _Node:
    __slots__ = ("depth",)

    def __init__(self, depth: int) -> None:
        self.depth = depth


_MARK = None  # a mark on the simulated stack
_MUTATORS = {"APPEND", "APPENDS", "SETITEM", "SETITEMS", "ADDITEMS", "BUILD"}
_PUT = {"PUT", "BINPUT", "LONG_BINPUT"}
_GET = {"GET", "BINGET", "LONG_BINGET"}


def check_pickle_depth(data: bytes, limit: int = MAX_DEPTH) -> None:
    """Raise :class:`DatasetError` if ``data`` would build objects nested deeper than ``limit``.

    Simulates the pickle machine's stack over the opcodes (linear, builds nothing): each
    stack item carries the nesting depth of the object it stands for.
    """
    stack: list[_Node | None] = []
    memo: dict[Any, _Node | None] = {}

    def pop_mark() -> list[_Node]:
        items: list[_Node] = []
        while stack:
            top = stack.pop()
            if top is _MARK:
                return items
            items.append(top)
        raise DatasetError("pickle MARK missing")

    def pop(n: int) -> list[_Node]:
        if n > len(stack):
            raise DatasetError("pickle stack underflow")
        items = stack[len(stack) - n :]
        del stack[len(stack) - n :]
        if any(i is _MARK for i in items):
            raise DatasetError("pickle MARK in the wrong place")
        return items  # type: ignore[return-value]

    def deeper(items: list[_Node]) -> int:
        depth = 1 + max((i.depth for i in items), default=0)
        if depth > limit:
            raise DatasetError(f"objects nested deeper than {limit} levels")
        return depth

    try:
        for op, arg, _pos in pickletools.genops(data):
            name = op.name
            if name in ("PROTO", "FRAME", "STOP"):
                continue
            if name == "MARK":
                stack.append(_MARK)
            elif name in _PUT:
                memo[arg] = stack[-1]
            elif name == "MEMOIZE":
                memo[len(memo)] = stack[-1]
            elif name in _GET:
                if arg not in memo:
                    raise DatasetError(f"pickle memo key {arg} missing")
                stack.append(memo[arg])
            elif name == "DUP":
                stack.append(stack[-1])
            elif name == "POP":
                pop(1) if stack and stack[-1] is not _MARK else pop_mark()
            elif name == "POP_MARK":
                pop_mark()
            elif name in _MUTATORS:
                sliced = op.stack_before[-1] is pickletools.stackslice
                items = pop_mark() if sliced else pop(1 if name in ("APPEND", "BUILD") else 2)
                target = stack[-1] if stack else _MARK
                if target is _MARK:
                    raise DatasetError("pickle stack underflow")
                target.depth = max(target.depth, deeper(items))
            else:
                before = op.stack_before
                if before and before[-1] is pickletools.stackslice:
                    items = pop_mark()
                    items += pop(len(before) - 2)
                else:
                    items = pop(len(before))
                for _ in op.stack_after:
                    stack.append(_Node(deeper(items) if items else 0))
    except DatasetError:
        raise
    except (ValueError, IndexError, KeyError) as e:
        raise DatasetError(f"corrupt pickle ({type(e).__name__}: {e})") from e


def check_depth(value: Any, limit: int = MAX_DEPTH) -> None:
    """Raise :class:`DatasetError` if containers in ``value`` nest deeper than ``limit`` or
    form a cycle; iterative, so any depth is safe to check."""
    import numpy as np

    containers = (dict, list, tuple, set, frozenset)
    height: dict[int, int] = {}
    open_: set[int] = set()
    work: list[tuple[Any, bool]] = [(value, False)]
    while work:
        obj, done = work.pop()
        if isinstance(obj, np.ndarray) and obj.dtype.hasobject:
            raise UnsafePickleError("refusing an object-dtype array (only arrays of plain numbers)")
        if not isinstance(obj, containers):
            continue
        key = id(obj)
        items = [*obj.keys(), *obj.values()] if isinstance(obj, dict) else list(obj)
        if done:
            open_.discard(key)
            h = 1 + max((height.get(id(i), 0) for i in items if isinstance(i, containers)), default=0)
            if h > limit:
                raise DatasetError(f"objects nested deeper than {limit} levels")
            height[key] = h
            continue
        if key in height:
            continue
        if key in open_:
            raise DatasetError("objects refer to themselves (a cycle)")
        open_.add(key)
        if len(open_) > limit:
            raise DatasetError(f"objects nested deeper than {limit} levels")
        work.append((obj, True))
        work.extend((i, False) for i in items)


def loads_restricted(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with :class:`RestrictedUnpickler`; errors name ``source``."""
    try:
        check_pickle_depth(data)
        value = RestrictedUnpickler(io.BytesIO(data)).load()
        check_depth(value)
        return value
    except _TooLarge as e:
        raise DatasetError(f"{source}: pickle too large for its size, {e}") from e
    except DatasetError as e:
        if isinstance(e, UnsafePickleError):
            raise UnsafePickleError(
                f"{source}: unsafe pickle, {e} (only numpy arrays and plain values are allowed)"
            ) from e
        raise DatasetError(f"{source}: corrupt pickle ({e})") from e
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
    except RecursionError as e:  # a structure that slipped past both depth checks
        raise DatasetError(f"{source}: corrupt pickle (nested too deep)") from e


def read_regular_file(path: Path) -> bytes:
    """The bytes of ``path``; anything but a regular file (a FIFO, a device) or a file over
    :data:`~carma.untrusted.MAX_FILE_BYTES` is a :class:`DatasetError`, found without
    blocking on it or reading it."""
    from carma.untrusted import read_untrusted

    return read_untrusted(Path(path))


def load_pickle(path: Path) -> Any:
    """Read and safely unpickle one file."""
    return loads_restricted(read_regular_file(Path(path)), str(path))
