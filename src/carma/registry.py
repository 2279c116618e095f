"""One registry shape for every kind of backend: reasoners, Memory stores, action detectors, frame sources.

A backend registers a factory under a name, with the dataclass of the options it takes::

    from dataclasses import dataclass
    from carma.reasoner import REASONERS, Reasoner

    @dataclass(frozen=True)
    class EchoOptions:
        temperature: float = 0.0

    @REASONERS.register("echo", options=EchoOptions)
    def _echo(arg: str, options: EchoOptions) -> Reasoner: ...

    REASONERS.create("echo", temperature="0.5")   # a string (from the command line) is converted
    REASONERS.create("echo", temprature=0.5)      # ConfigError: reasoner echo: unknown option 'temprature'; ...

Built-in backends are listed by module and imported only when chosen, so that an unused
backend's dependencies (MediaPipe, a database driver) are never imported. An unknown name is
a one-line :class:`~carma.errors.ConfigError` listing what is registered; so is an unknown
option or a value that does not convert to the option's type.

Options are what a user chooses and are checked strictly (a field with
``metadata={"internal": True}``, e.g. a test's clock, is accepted from code and not listed).
``context`` is what the caller knows of the run (the scene, the cache folder): a backend gets
the context values its options declare and nothing else, so a backend that has no use for the
scene never sees it.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from carma.errors import ConfigError

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class NoOptions:
    """The options of a backend that takes none."""


@dataclass(frozen=True)
class Entry:
    """One registered backend: its factory ``(arg, options) -> backend``, its options' dataclass,
    and its ``traits``: what the name means before anything is built (a frame source's
    recogniser and whether it is live; a reasoner's remoteness), a dataclass of the kind's own."""

    name: str
    factory: Callable[[str, Any], Any]
    options: type
    traits: Any = None

    def option_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.options))


class Registry(Generic[T]):
    """Backends of one ``kind`` by name (see the module docstring).

    ``builtin`` maps a name to the module that registers it (imported on first use);
    ``usage`` is how a name is written where it takes an argument (``openai:MODEL``), for
    error messages.
    """

    def __init__(
        self, kind: str, builtin: Mapping[str, str] | None = None, usage: Mapping[str, str] | None = None
    ) -> None:
        self.kind = kind
        self._builtin = dict(builtin or {})
        self._usage = dict(usage or {})
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, options: type = NoOptions, traits: Any = None) -> Callable[[F], F]:
        """Decorate a factory ``(arg: str, options) -> backend`` to register it as ``name``
        (with the kind's ``traits``, see :class:`Entry`)."""
        if not dataclasses.is_dataclass(options):
            raise TypeError(f"{self.kind} {name}: options must be a dataclass, got {options!r}")

        def decorate(factory: F) -> F:
            self._entries[name] = Entry(name, factory, options, traits)
            return factory

        return decorate

    def entries(self) -> tuple[Entry, ...]:
        """Every entry, the built-ins' modules imported (to ask each what a name means)."""
        return tuple(self.entry(name) for name in self.names())

    def names(self) -> tuple[str, ...]:
        """Every name that may be chosen: the built-ins and those registered."""
        return tuple(sorted({*self._builtin, *self._entries}))

    def usages(self) -> tuple[str, ...]:
        """The names as a user writes them (``openai:MODEL``), for help texts and messages."""
        return tuple(self._usage.get(n, n) for n in self.names())

    def known(self) -> str:
        """The names as a user writes them, for messages."""
        return ", ".join(self.usages())

    def entry(self, name: str) -> Entry:
        """The backend registered as ``name``, its module imported if it is a built-in."""
        if name not in self._entries and name in self._builtin:
            importlib.import_module(self._builtin[name])
        found = self._entries.get(name)
        if found is None:
            raise ConfigError(f"unknown {self.kind} {name!r}; expected one of {self.known()}")
        return found

    def options(
        self, name: str, given: Mapping[str, Any] | None = None, context: Mapping[str, Any] | None = None
    ) -> Any:
        """``name``'s options dataclass built from ``given`` (strict) and ``context`` (what it declares)."""
        entry = self.entry(name)
        return build_options(entry.options, given or {}, context or {}, f"{self.kind} {name}")

    def create(self, name: str, arg: str = "", /, context: Mapping[str, Any] | None = None, **options: Any) -> T:
        """Build backend ``name`` with ``arg`` (the part of a spec after ``:``) and its options."""
        entry = self.entry(name)
        built: T = entry.factory(arg, build_options(entry.options, options, context or {}, f"{self.kind} {name}"))
        return built

    def accepts(self, name: str, option: str) -> bool:
        """Whether backend ``name`` takes ``option`` (for settings that only some backends have)."""
        return option in self.entry(name).option_names()


def build_options(cls: type, given: Mapping[str, Any], context: Mapping[str, Any], where: str) -> Any:
    """An instance of dataclass ``cls``: every key of ``given`` must be one of its fields (``None``
    means the default), each converted to the field's type; ``context`` fills the fields it
    names that ``given`` does not."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(k for k in given if k not in fields)
    if unknown:
        names = ", ".join(n for n, f in fields.items() if not f.metadata.get("internal")) or "none"
        raise ConfigError(f"{where}: unknown option {', '.join(map(repr, unknown))}; its options: {names}")
    try:
        hints = typing.get_type_hints(cls)
    except NameError:  # an annotation imported only for type checking: values pass unconverted
        hints = {}
    values: dict[str, Any] = {k: v for k, v in context.items() if k in fields and v is not None}
    for key, value in given.items():
        if fields[key].metadata.get("internal") and isinstance(value, str):
            # Internal fields (a clock, a shared budget, a retry policy) are objects from code:
            # text is what a command line gives, and the command line does not reach them.
            names = ", ".join(n for n, f in fields.items() if not f.metadata.get("internal")) or "none"
            raise ConfigError(f"{where}: unknown option {key!r}; its options: {names}")
        if value is not None:
            values[key] = convert(value, hints.get(key, Any), f"{where}: option {key}")
    return cls(**values)


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def convert(value: Any, hint: Any, where: str) -> Any:
    """``value`` as type ``hint`` where that is a plain type (bool, int, float, str, Path, or one
    of them or ``None``); strings, as a command line gives them, are parsed. Other types pass."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
        hint = args[0]
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in _TRUE or text in _FALSE:
                return text in _TRUE
            raise ValueError(value)
        if hint is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(value)
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise ValueError(value)
            number = float(value)
            if not math.isfinite(number):  # nan, inf, 1e400: no option means them
                raise ConfigError(f"{where}: expected a finite number, got {value!r}")
            return number
        if hint is str:
            if not isinstance(value, (str, Path)):
                raise ValueError(value)
            return str(value)
        if hint is Path:
            return Path(value)
    except (TypeError, ValueError):
        name = getattr(hint, "__name__", str(hint))
        raise ConfigError(f"{where}: expected {name}, got {value!r}") from None
    return value


def as_kwargs(options: Any) -> dict[str, Any]:
    """A backend's options as keyword arguments, those left ``None`` (the backend's default) out."""
    return {
        f.name: getattr(options, f.name) for f in dataclasses.fields(options) if getattr(options, f.name) is not None
    }


def parse_option_pairs(pairs: list[str] | tuple[str, ...], flag: str) -> dict[str, str]:
    """``["temperature=0.2", "max_tokens=300"]`` (a repeated ``--flag KEY=VALUE``) as a dict."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise ConfigError(f"{flag} {pair!r}: expected KEY=VALUE")
        out[key] = value.strip()
    return out
