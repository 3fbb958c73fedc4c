"""Configuration: keyword-only dataclasses filled from defaults, a TOML file,
environment variables and command-line overrides, in that order of precedence
(later wins), and validated as they are built.

A service's settings live in the table named after the service (``[controller]``),
the bus's in ``[bus]``. Environment variables are ``RESEM3D_<SECTION>_<FIELD>``
(``RESEM3D_CONTROLLER_RATE_HZ=20``); the TOML file is ``$RESEM3D_CONFIG``.

A ``RESEM3D_*`` variable that is neither a setting nor one of EXTRA_ENV (read
directly by the code) is an error that names the nearest valid name (difflib):
`load` checks the variables of its own section, `check_environment` those of
sections nobody knows (``resem3d up`` and the CLI call it).
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

T = TypeVar("T")

# RESEM3D_* variables read directly by the code (not settings of a section).
EXTRA_ENV = frozenset({
    "RESEM3D_CONFIG", "RESEM3D_LOG_LEVEL", "RESEM3D_RECORDING_ID", "RESEM3D_RUNS_DIR", "RESEM3D_RERUN",
    "RESEM3D_RERUN_URL", "RESEM3D_VULKAN_ICD", "RESEM3D_VULKAN_DIR", "RESEM3D_ASSET_CACHE",
    "RESEM3D_TRAINER_CACHE", "RESEM3D_PROMPT_PNG", "RESEM3D_READY_TIMEOUT_S",
})
# The sections of the configuration (a service's name is its section).
SECTIONS = ("bus", "router", "templates", "simulator", "perception", "controller", "reasoner", "reconstruction",
            "trainer")


def _nearest(name: str, candidates) -> str:
    close = difflib.get_close_matches(name, sorted(candidates), n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def unknown_env_error(name: str, candidates) -> "ConfigError":
    hint = _nearest(name, candidates) or (f" (expected RESEM3D_<SECTION>_<FIELD> or one of {sorted(EXTRA_ENV)})")
    return ConfigError(f"environment variable {name} is not a known setting{hint}")


def check_environment(env: Mapping[str, str] | None = None, sections=SECTIONS) -> None:
    """Raise ConfigError for a RESEM3D_* variable of no known section and not in EXTRA_ENV
    (a misspelt section, e.g. RESEM3D_CONTROLER_RATE_HZ): it names the nearest valid name.
    The fields of known sections are checked by `load` in the process that reads them."""
    env = os.environ if env is None else env
    prefixes = [f"RESEM3D_{s.upper()}_" for s in sections]
    for key in sorted(env):
        if not key.startswith("RESEM3D_") or key in EXTRA_ENV or any(key.startswith(p) for p in prefixes):
            continue
        rest = key[len("RESEM3D_"):]
        guesses = set(EXTRA_ENV)
        for p in prefixes:                 # the same field under each section's prefix
            for cut in range(1, len(rest)):
                if rest[cut - 1] == "_":
                    guesses.add(p + rest[cut:])
        raise unknown_env_error(key, guesses)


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
            elif key not in EXTRA_ENV:
                raise unknown_env_error(key, [prefix + n.upper() for n in names] + sorted(EXTRA_ENV))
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
