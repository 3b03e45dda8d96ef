"""Typed configuration: frozen dataclasses loaded from TOML, with ``--set key=value`` overrides.

Every config class is a (frozen) dataclass whose fields carry a one-line doc in
``field(metadata={"doc": ...})`` and whose defaults are the paper's values. ``from_dict``
builds one from a nested mapping and raises :class:`ConfigError` naming the offending key
(unknown key, wrong type, non-finite number, wrong vector length).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names the key."""


def doc(text: str, **kw: Any) -> dict[str, Any]:
    """Field metadata helper: ``field(default=..., metadata=doc("what it is [unit]"))``."""
    return {"doc": text, **kw}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{key}: invalid value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key}: {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {type(value).__name__}")
        return from_dict(tp, value, prefix=key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {type(value).__name__}")
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{key}: cannot convert {value!r} to {_type_name(tp)}")


def from_dict(cls: type[T], data: Mapping[str, Any] | None = None, *, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a nested mapping; unknown keys and bad values raise ConfigError."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"unknown key {where}{unknown[0]!s} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            key = f"{prefix}.{f.name}" if prefix else f.name
            kwargs[f.name] = _convert(data[f.name], hints[f.name], key)
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from exc
    return obj


def to_dict(obj: Any) -> Any:
    """Dataclass -> plain nested dict/list (TOML/JSON friendly)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error becomes a ConfigError naming the file and line."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b.c=1.5"`` -> (["a", "b", "c"], 1.5). The value is parsed as a TOML value, else a string."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``key=value`` overrides to a nested dict (in place) and return it."""
    for text in overrides:
        path, value = parse_override(text)
        node = data
        for part in path[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {text!r}: {part} is not a table")
            node = nxt
        node[path[-1]] = value
    return data


def merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of two nested dicts (``top`` wins)."""
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def load(cls: type[T], path: str | Path | None = None, overrides: Iterable[str] = ()) -> T:
    """Load ``cls`` from an optional TOML file plus overrides; defaults fill the rest."""
    data = load_toml(path) if path is not None else {}
    apply_overrides(data, overrides)
    return from_dict(cls, data)


def config_hash(obj: Any) -> str:
    """Short stable hash of a config (for Status messages and recordings)."""
    blob = json.dumps(to_dict(obj), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def dump_toml(obj: Any, header: str = "") -> str:
    """A dataclass config as TOML text, each key commented with its field doc (for deploy/config)."""
    lines: list[str] = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []

    def table(o: Any, name: str) -> None:
        fields = dataclasses.fields(o)
        scalars = [f for f in fields if not dataclasses.is_dataclass(getattr(o, f.name))
                   and not isinstance(getattr(o, f.name), dict)]
        if name:
            lines.extend(["", f"[{name}]"])
        for f in scalars:
            v = getattr(o, f.name)
            note = f.metadata.get("doc", "")
            if v is None or (isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0])):
                lines.append(f"# {f.name}: {note} (not set)")
                continue
            lines.append(f"{f.name} = {_toml_value(v)}" + (f"  # {note}" if note else ""))
        for f in fields:
            v = getattr(o, f.name)
            sub = f"{name}.{f.name}" if name else f.name
            if dataclasses.is_dataclass(v):
                table(v, sub)
            elif isinstance(v, dict):
                plain(v, sub, f.metadata.get("doc", ""))

    def plain(d: dict, name: str, note: str = "") -> None:
        lines.extend(["", f"[{name}]" + (f"  # {note}" if note else "")])
        lines.extend(f"{k} = {_toml_value(x)}" for k, x in d.items() if not isinstance(x, dict))
        for k, x in d.items():
            if isinstance(x, dict):
                plain(x, f"{name}.{k}")

    table(obj, "")
    return "\n".join(lines).lstrip("\n") + "\n"
