"""Strict conversion of plain mappings (parsed YAML, CLI overrides) into frozen dataclasses.

Every config object of the project is a frozen dataclass whose fields carry their limits in
``field(metadata=...)`` (see :func:`spec`).  :func:`build` turns a mapping into such an object and
rejects, with a :class:`ConfigError` that names the file, the key path, the value and what is
allowed:

- a key the dataclass does not have (a misspelled limit silently ignored is a safety bug),
- a value of the wrong type (``bool`` is never accepted as a number, a number never as a bool),
- a value outside its range or not among its choices,
- a sequence of the wrong length.

Supported field types: ``bool``, ``int``, ``float``, ``str``, ``Literal[...]``, ``tuple[T, ...]``,
``tuple[T1, T2, ...]``, ``dict[str, T]``, ``T | None`` and nested dataclasses.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

T = TypeVar("T")

_MISSING = dataclasses.MISSING


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    Attributes: ``source`` (file name or "<defaults>"), ``key`` (dotted key path), ``value``,
    ``allowed`` (a human description of what would have been accepted) and ``line`` (1-based line
    of ``key`` in the file ``source``, when known: see ``config.files.located``).  The message is
    ``source[:line]: key = value: allowed``; a mapping or list value is shown by its size only
    (printing a whole section hides the one wrong entry).
    """

    def __init__(self, source: str, key: str, value: Any, allowed: str, line: int | None = None) -> None:
        self.source, self.key, self.value, self.allowed, self.line = source, key, value, allowed, line
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {key or '<top>'} = {shown_value(value)}: {allowed}")

    def __reduce__(self) -> tuple:
        # Pickle by the constructor's arguments: the default (type, self.args) would call
        # ConfigError(message), and a process pool's parent then dies unpickling a worker's error.
        return type(self), (self.source, self.key, self.value, self.allowed, self.line), self.__dict__

    def with_source(self, source: str, key: str | None = None, line: int | None = None) -> "ConfigError":
        """The same error told about another origin (an option, a variable, a file and line)."""
        return ConfigError(source, self.key if key is None else key, self.value, self.allowed, line)


def shown_value(value: Any) -> str:
    """``value`` for an error message: a scalar's repr (cut at 80 characters), a mapping's keys,
    a list's length."""
    if isinstance(value, Mapping):
        keys = ", ".join(str(k) for k in list(value)[:6]) + (", ..." if len(value) > 6 else "")
        return f"{{a mapping of {len(value)} keys: {keys}}}"
    if isinstance(value, (list, tuple)) and len(value) > 6:
        return f"[a list of {len(value)} values]"
    shown = repr(value)
    return shown if len(shown) <= 80 else shown[:77] + "..."


class FieldValueError(ValueError):
    """Raised by a config dataclass's ``__post_init__`` for one field: the error then names that
    field's key and value, not the whole section."""

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        super().__init__(allowed)
        self.name, self.value, self.allowed = name, value, allowed

    def __reduce__(self) -> tuple:   # pickle by the constructor's arguments, as ConfigError
        return type(self), (self.name, self.value, self.allowed), self.__dict__


def spec(default: Any = _MISSING, *, ge: float | None = None, gt: float | None = None,
         le: float | None = None, lt: float | None = None, doc: str = "",
         default_factory: Any = _MISSING) -> Any:
    """A dataclass field with numeric limits (applied to every element of a tuple) and a doc line."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "doc": doc}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def build(cls: type[T], data: Any, *, source: str = "<config>", key: str = "") -> T:
    """Build dataclass ``cls`` from mapping ``data``; missing keys take the field defaults.

    Raises:
        ConfigError: on any unknown key, wrong type, wrong length or out-of-range value.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(source, key, data, f"expected a mapping of {cls.__name__} settings")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted((k for k in data if not isinstance(k, str) or k not in fields), key=str)
    if unknown:  # keys need not be strings in YAML (``5: x``); name the original key
        raise ConfigError(source, _join(key, str(unknown[0])), data[unknown[0]],
                          f"unknown key; allowed keys: {', '.join(sorted(fields))}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        path = _join(key, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], source, path, f.metadata)
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(source, path, None, "required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except FieldValueError as exc:          # a one-field check in __post_init__
        raise ConfigError(source, _join(key, exc.name), exc.value, exc.allowed) from exc
    except (ValueError, TypeError) as exc:  # cross-field checks in __post_init__
        raise ConfigError(source, key, dict(data), str(exc)) from exc
    return obj


def to_plain(obj: Any) -> Any:
    """The inverse of :func:`build`: a dataclass tree as plain dicts, lists and scalars (for JSON headers)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    return obj


def plain_differences(ours: Any, reference: Any, prefix: str = "") -> dict[str, Any]:
    """Where plain tree ``ours`` (mappings, lists, scalars: :func:`to_plain`'s output) differs from
    ``reference``: ``{dotted key: ours' value}``, e.g. ``{"gains.k_d": [1.0, 1.0, 1.0]}``.  Mappings
    are compared on the keys both hold (a key on one side only is a field added or removed since
    one was written, e.g. an old run's header: not a setting that differs); anything else, lists
    included, as a whole."""
    if isinstance(ours, Mapping) and isinstance(reference, Mapping):
        out: dict[str, Any] = {}
        for k in ours:
            if k in reference:
                out.update(plain_differences(ours[k], reference[k], _join(prefix, str(k))))
        return out
    return {} if ours == reference else {prefix: ours}


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two plain mappings; ``override`` wins, nested mappings merge key by key."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> doc line, for generated documentation and error hints."""
    return {f.name: f.metadata.get("doc", "") for f in dataclasses.fields(cls)}


# ---------------------------------------------------------------------------------------------

def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _convert(tp: Any, value: Any, source: str, path: str, meta: Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if len(args) != len(get_args(tp)):
                return None
            raise ConfigError(source, path, value, "a value is required")
        if len(args) == 1:
            return _convert(args[0], value, source, path, meta)
        errors = []
        for a in args:
            try:
                return _convert(a, value, source, path, meta)
            except ConfigError as exc:
                errors.append(exc.allowed)
        raise ConfigError(source, path, value, " or ".join(errors))
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or isinstance(value, bool) != any(isinstance(c, bool) for c in choices):
            raise ConfigError(source, path, value, f"one of {', '.join(repr(c) for c in choices)}")
        return value
    if origin is tuple:
        return _convert_tuple(tp, value, source, path, meta)
    if origin is dict:
        _, vt = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(source, path, value, "expected a mapping")
        return {str(k): _convert(vt, v, source, _join(path, str(k)), meta) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return build(tp, value, source=source, key=path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, path, value, "expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, path, value, "expected a whole number" + _range_text(meta))
        _check_range(value, source, path, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, path, value, "expected a number" + _range_text(meta))
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            value = math.inf if value > 0 else -math.inf
        if not math.isfinite(value):
            raise ConfigError(source, path, value, "expected a finite number" + _range_text(meta))
        _check_range(value, source, path, meta)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, path, value, "expected a string")
        return value
    raise TypeError(f"config.schema cannot convert type {tp!r} at {path}")  # a programming error


def _convert_tuple(tp: Any, value: Any, source: str, path: str, meta: Mapping[str, Any]) -> tuple:
    args = get_args(tp)
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise ConfigError(source, path, value, "expected a list")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], v, source, f"{path}[{i}]", meta) for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(source, path, value, f"expected a list of exactly {len(args)} values")
    return tuple(_convert(a, v, source, f"{path}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))


def _check_range(value: float, source: str, path: str, meta: Mapping[str, Any]) -> None:
    ge, gt, le, lt = (meta.get(k) for k in ("ge", "gt", "le", "lt"))
    ok = ((ge is None or value >= ge) and (gt is None or value > gt)
          and (le is None or value <= le) and (lt is None or value < lt))
    if not ok:
        raise ConfigError(source, path, value, "out of range:" + _range_text(meta))


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    for k, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(k) is not None:
            parts.append(f"{sym} {meta[k]}")
    return (" " + " and ".join(parts)) if parts else ""
