"""Typed, frozen configuration: building dataclass trees from mappings and YAML.

Every component of the project has one frozen dataclass of parameters with
defaults. This module turns a plain mapping (from YAML, from
``gymnasium.make(..., config={...})``) into such a tree, and rejects what a
misspelt or mistyped entry would otherwise silently do:

* an unknown key is a :class:`ConfigError` naming its full path
  (``controller.lookahed_dist``),
* a value of the wrong type, a NaN, or a value that a component's own
  ``__post_init__`` check refuses is a :class:`ConfigError` naming the path and
  the value.

Components validate themselves in ``__post_init__`` with the helpers
:func:`require_positive`, :func:`require_non_negative` and :func:`require_range`,
so a directly constructed dataclass is checked exactly like a loaded one.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, Union

import numpy as np

T = TypeVar("T")

__all__ = [
    "ConfigError",
    "from_mapping",
    "from_yaml",
    "read_yaml_mapping",
    "to_mapping",
    "override",
    "require_positive",
    "require_non_negative",
    "require_range",
    "require_finite",
    "yaml_problem",
]


class ConfigError(ValueError):
    """A configuration entry is unknown or invalid; ``key`` is its dotted path."""

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.reason = message
        super().__init__(f"{key}: {message}" if key else message)

    def under(self, prefix: str) -> "ConfigError":
        """The same error, with its key placed under ``prefix``."""
        if not prefix:
            return self
        return ConfigError(f"{prefix}.{self.key}" if self.key else prefix, self.reason)


# --- checks used by components' __post_init__ --------------------------------


def _bounds_text(low: float | None, high: float | None, unit: str) -> str:
    u = f" {unit}" if unit else ""
    if low is not None and high is not None:
        return f"[{low}, {high}]{u}"
    return f"<= {high}{u}"


def require_finite(key: str, value: float) -> None:
    """Raise ConfigError unless ``value`` is a finite number."""
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        raise ConfigError(key, "must be a finite number (got an integer beyond the float range)") from None
    if not finite:
        raise ConfigError(key, f"must be a finite number (got {value!r})")


def require_positive(key: str, value: float, high: float | None = None, unit: str = "") -> None:
    """Raise ConfigError unless ``value`` is finite and > 0 (and <= ``high`` [``unit``] when given)."""
    require_finite(key, value)
    if not value > 0:
        raise ConfigError(key, f"must be > 0 (got {value!r})")
    if high is not None and not value <= high:
        raise ConfigError(key, f"must be > 0 and {_bounds_text(None, high, unit)} (got {value!r})")


def require_non_negative(key: str, value: float, high: float | None = None, unit: str = "") -> None:
    """Raise ConfigError unless ``value`` is finite and >= 0 (and <= ``high`` [``unit``] when given)."""
    require_finite(key, value)
    if not value >= 0:
        raise ConfigError(key, f"must be >= 0 (got {value!r})")
    if high is not None and not value <= high:
        raise ConfigError(key, f"must be >= 0 and {_bounds_text(None, high, unit)} (got {value!r})")


def require_range(key: str, value: float, low: float, high: float, unit: str = "") -> None:
    """Raise ConfigError unless ``low <= value <= high``; ``unit`` is named in the message."""
    require_finite(key, value)
    if not low <= value <= high:
        raise ConfigError(key, f"must be in {_bounds_text(low, high, unit)} (got {value!r})")


# --- loading -----------------------------------------------------------------


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Convert ``value`` to annotation ``tp`` or raise ConfigError naming ``key``."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        others = [arg for arg in args if arg is not type(None)]
        if len(others) == 1:  # an optional field: the one type's own error, naming the key inside it
            return _convert(value, others[0], key)
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError:
                continue
        raise ConfigError(key, f"expected {_type_name(tp)} (got {value!r})")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        try:
            return allowed[allowed.index(value)]  # the declared option itself (a str, not an np.str_)
        except ValueError:  # not among them (or an array, whose comparison has no truth value)
            raise ConfigError(key, f"must be one of {list(allowed)} (got {value!r})") from None
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping of {tp.__name__} fields (got {value!r})")
        return _build(tp, value, key)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return value
        try:
            return tp(value)
        except ValueError:
            allowed = [m.value for m in tp]
            raise ConfigError(key, f"must be one of {allowed} (got {value!r})") from None
    # numpy scalars are numbers (np.float32(0.3), np.int64(50), np.bool_(True)); every
    # converted value is a plain Python one, so the frozen tree stays hashable and YAML-dumpable
    if tp is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(key, f"expected true or false (got {value!r})")
        return bool(value)
    if tp is int:
        if isinstance(value, (bool, np.bool_)):
            raise ConfigError(key, f"expected an integer (got {value!r})")
        if isinstance(value, (int, np.integer)):
            return int(value)
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            return int(value)
        raise ConfigError(key, f"expected an integer (got {value!r})")
    if tp is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ConfigError(key, f"expected a number (got {value!r})")
        try:
            value = float(value)
        except OverflowError:  # an int beyond the float range
            raise ConfigError(key, "must be a finite number (got an integer beyond the float range)") from None
        if math.isnan(value):
            raise ConfigError(key, "must not be NaN")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string (got {value!r})")
        return str(value)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping (got {value!r})")
        return dict(value)
    if origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, np.ndarray) and value.ndim >= 1:
            value = list(value)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list (got {value!r})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(key, f"expected a list of {len(args)} items (got {value!r})")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    raise ConfigError(key, f"unsupported field type {_type_name(tp)}")  # pragma: no cover


def _build(cls: type[T], data: Mapping[str, Any], prefix: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        path = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(path, f"unknown key (known keys: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(value, hints[name], key)
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise err.under(prefix) from None


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a (possibly partial) mapping.

    Missing keys keep their defaults; unknown keys and invalid values raise
    :class:`ConfigError` with the dotted key path, prefixed by ``prefix``.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(prefix, f"expected a mapping (got {type(data).__name__})")
    return _build(cls, data, prefix)


def to_mapping(config: Any) -> dict[str, Any]:
    """The plain-dict form of a config tree (enums as their values), for YAML/JSON."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)


def override(config: T, changes: Mapping[str, Any] | None, prefix: str = "") -> T:
    """A copy of ``config`` with the nested ``changes`` applied and validated."""
    if not changes:
        return config
    merged = _deep_merge(to_mapping(config), changes, prefix)
    return from_mapping(type(config), merged, prefix)


def _deep_merge(base: dict[str, Any], changes: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    if not isinstance(changes, Mapping):
        raise ConfigError(prefix, f"expected a mapping (got {changes!r})")
    out = dict(base)
    for key, value in changes.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if key not in out:
            raise ConfigError(path, f"unknown key (known keys: {', '.join(sorted(out))})")
        if isinstance(out[key], dict) and isinstance(value, Mapping):
            out[key] = _deep_merge(out[key], value, path)
        else:
            out[key] = value
    return out


def from_yaml(cls: type[T], path: str | Path) -> T:
    """Load ``cls`` from a YAML file; file problems are ConfigErrors naming the file."""
    return from_mapping(cls, read_yaml_mapping(path))


def yaml_problem(err: Exception) -> str:
    """Where and why PyYAML refused a text, without quoting the text.

    PyYAML's own message prints the offending line; this gives the line and
    column and the parser's description, any quoted excerpt of more than 3
    characters replaced by '...', so an error never echoes a file's contents.
    """
    import re

    mark = getattr(err, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "position unknown"
    problem = getattr(err, "problem", None)
    if not problem:
        return where

    def mask(m: re.Match) -> str:
        inner = m.group(0)[1:-1]
        return m.group(0) if len(inner) <= 3 and inner.isascii() and inner.isprintable() else "'...'"

    quoted = re.compile(r"'[^']*'|\"[^\"]*\"")
    return f"{where}: {quoted.sub(mask, str(problem))[:120]}"


MAX_CONFIG_BYTES = 1 << 20
"""The largest config file read [bytes] (1 MiB; the full tree dumps to a few kB)."""


def read_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """The top-level mapping of a YAML file; a missing, empty or malformed file is a ConfigError.

    Only a regular file of at most :data:`MAX_CONFIG_BYTES` is read (a FIFO or a
    device such as /dev/zero is refused without reading); text that is not
    UTF-8, or not valid YAML, is refused without echoing the file's bytes.
    """
    import os
    import stat

    import yaml  # local import: only the loaders need PyYAML

    path = Path(path)
    name = repr(str(path))
    try:
        st = os.stat(path)  # before opening: opening a FIFO for reading would block
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError("", f"config file {name} is not a regular file")
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError("", f"config file {name} is {st.st_size} bytes, more than the "
                                  f"{MAX_CONFIG_BYTES} a config file may have")
        flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
        with os.fdopen(os.open(path, flags), "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):  # replaced since the stat
                raise ConfigError("", f"config file {name} is not a regular file")
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as err:
        raise ConfigError("", f"cannot read config file {name}: {err.strerror}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError("", f"config file {name} is more than the {MAX_CONFIG_BYTES} bytes a config file may have")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError("", f"config file {name} is not UTF-8 text (byte {err.start} is not)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError("", f"config file {name} is not valid YAML ({yaml_problem(err)})") from None
    except RecursionError:
        raise ConfigError("", f"config file {name} nests too deeply to be read") from None
    if data is None:
        raise ConfigError("", f"config file {name} is empty")
    if not isinstance(data, Mapping):
        raise ConfigError("", f"config file {name} must hold a mapping at the top level")
    return dict(data)
