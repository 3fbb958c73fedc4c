"""Configuration: keyword-only dataclasses filled from defaults, a TOML file,
environment variables and command-line overrides, in that order of precedence
(later wins), and validated as they are built.

A service's settings live in the table named after the service (``[controller]``),
the bus's in ``[bus]``. Environment variables are ``RESEM3D_<SECTION>_<FIELD>``
(``RESEM3D_CONTROLLER_RATE_HZ=20``); the TOML file is ``$RESEM3D_CONFIG``.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is wrong; the message says which and what is allowed."""


def check(condition: bool, section: str, field: str, value: Any, allowed: str) -> None:
    """Raise a ConfigError naming the field, its bad value and what is allowed."""
    if not condition:
        raise ConfigError(f"[{section}] {field} = {value!r} is not valid: expected {allowed}")


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Turn a TOML value or an environment string into the field's declared type."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("", "none", "null")):
            if type(None) in args:
                return None
        return _coerce(value, non_none[0], where)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where} = {value!r} is not valid: expected one of {list(args)}")
        return value
    if origin in (list, tuple):
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r} is not valid: expected a list")
        item = args[0] if args else str
        items = [_coerce(v, item, where) for v in value]
        return tuple(items) if origin is tuple else items
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where} = {value!r} is not valid: expected true or false")
    if hint in (int, float):
        if isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r} is not valid: expected a number")
        try:
            number = hint(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} = {value!r} is not valid: expected {hint.__name__}") from None
        if hint is int and isinstance(value, float) and not value.is_integer():
            raise ConfigError(f"{where} = {value!r} is not valid: expected an integer")
        return number
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r} is not valid: expected a string")
        return value
    if hint is Path:
        return Path(value)
    return value


def build(cls: type[T], section: str, values: Mapping[str, Any]) -> T:
    """Build dataclass `cls` from `values`, rejecting unknown keys and bad types."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"[{section}] unknown setting(s) {unknown}; known: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(v, hints[k], f"[{section}] {k}") for k, v in values.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a required field missing
        raise ConfigError(f"[{section}] {exc}") from None


def read_toml(path: str | os.PathLike | None) -> dict[str, Any]:
    if not path:
        return {}
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"configuration file {path} does not exist")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"configuration file {path} is not valid TOML: {exc}") from None


def load(cls: type[T], section: str, *, toml: Mapping[str, Any] | None = None,
         env: Mapping[str, str] | None = None, overrides: Mapping[str, Any] | None = None) -> T:
    """Defaults < TOML table `section` < RESEM3D_<SECTION>_<FIELD> < overrides."""
    env = os.environ if env is None else env
    if toml is None:
        toml = read_toml(env.get("RESEM3D_CONFIG"))
    table = toml.get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] must be a table in the configuration file")
    values: dict[str, Any] = dict(table)
    prefix = f"RESEM3D_{section.upper()}_"
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    for key, value in env.items():
        if key.startswith(prefix):
            name = key[len(prefix):].lower()
            if name in names:
                values[name] = value
    values.update(overrides or {})
    return build(cls, section, values)


def parse_overrides(pairs: list[str]) -> dict[str, str]:
    """`["rate_hz=20", "robot=panda"]` -> {"rate_hz": "20", "robot": "panda"}."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {pair!r} is not valid: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out
