"""Typed dataclass configs with strict YAML overrides.

Dataclasses are the source of truth (defaults documented on the fields); YAML files and
``key.sub=value`` overrides change them. Unknown keys and wrong types are user errors.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from vil_app.errors import VilError
from vil_app.io import atomic_write_text

C = TypeVar("C")


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Convert a YAML value to the annotated type ``tp`` or raise VilError."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, where)
            except VilError as e:
                errors.append(str(e))
        raise VilError(f"config {where}: {value!r} does not match {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise VilError(f"config {where}: {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(tp, type) and isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise VilError(f"config {where}: expected a mapping, got {value!r}")
        return from_dict(tp, value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise VilError(f"config {where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise VilError(f"config {where}: expected {len(args)} values, got {len(value)}")
            return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        inner = args[0] if args else Any
        out = [_convert(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise VilError(f"config {where}: expected a mapping, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_convert(k, kt, where): _convert(v, vt, f"{where}.{k}") for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise VilError(f"config {where}: expected true/false, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise VilError(f"config {where}: expected a number, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise VilError(f"config {where}: expected an integer, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise VilError(f"config {where}: expected a string, got {value!r}")
    if tp is Path:
        return Path(value)
    return value


def from_dict(cls: type[C], data: dict[str, Any], where: str = "") -> C:
    """Build dataclass ``cls`` from a mapping; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = set(data) - set(fields)
    if unknown:
        prefix = f"{where}." if where else ""
        raise VilError(
            f"unknown config key(s) {sorted(prefix + k for k in unknown)}; "
            f"known keys of {cls.__name__}: {sorted(fields)}"
        )
    kwargs = {k: _convert(v, hints[k], f"{where}.{k}" if where else k) for k, v in data.items()}
    return cls(**kwargs)


def require_positive(cfg: Any, *names: str, allow_none: bool = False) -> None:
    """Raise VilError for the first of ``names`` on ``cfg`` that is not > 0 (``None`` passes where
    ``allow_none``): a negative threshold or duration would not fail, it would quietly change what
    every trial decides."""
    for name in names:
        v = getattr(cfg, name)
        if v is None and allow_none:
            continue
        if v is None or not v > 0:
            what = "> 0 or null" if allow_none else "> 0"
            raise VilError(f"config {type(cfg).__name__}.{name} must be {what}, got {v!r}")


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain YAML-friendly dict of a dataclass config (tuples become lists, Paths strings)."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        return v

    return plain(cfg)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``a.b.c=value`` -> {"a": {"b": {"c": value}}}; value parsed as YAML."""
    if "=" not in text:
        raise VilError(f"override {text!r} must look like key.sub=value")
    key, raw = text.split("=", 1)
    value = yaml.safe_load(raw) if raw else ""
    node: dict[str, Any] = {}
    cur = node
    parts = key.strip().split(".")
    for p in parts[:-1]:
        cur[p] = {}
        cur = cur[p]
    cur[parts[-1]] = value
    return node


def load_config(
    cls: type[C],
    yaml_path: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    base: C | None = None,
) -> C:
    """Defaults of ``cls`` (or ``base``), then the YAML file, then ``key=value`` overrides."""
    data = to_dict(base if base is not None else cls())
    if yaml_path is not None:
        p = Path(yaml_path)
        if not p.is_file():
            raise VilError(f"config file {p} does not exist")
        try:
            loaded = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as e:
            raise VilError(f"config file {p} is not valid YAML: {e}") from None
        if not isinstance(loaded, dict):
            raise VilError(f"config file {p} must hold a mapping at the top level")
        data = _merge(data, loaded)
    for o in overrides:
        data = _merge(data, parse_override(o))
    return from_dict(cls, data)


def save_config(cfg: Any, path: str | Path) -> None:
    """Write the fully resolved config as YAML, atomically."""
    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))
