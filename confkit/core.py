"""Implementation of :mod:`confkit`."""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any, Iterable, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

M = TypeVar("M", bound=BaseModel)


class Strict(BaseModel):
    """Base of every config section: unknown keys are errors, values are not coerced across types, and no
    number is infinite or NaN (TOML can write both; no setting of ours means either).

    A number's allowed range is given on its field (``dwell_s: float = Field(3.0, gt=0)``); a value outside
    it is reported as ``key 'hold.dwell_s' = -5: must be > 0 s`` (:func:`load_dict`).
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the file, the key and the expectation."""

    def __init__(self, message: str, *, path: str | None = None, key: str | None = None):
        self.path = path
        self.key = key
        super().__init__(message)


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``"a.b.c=VALUE"`` into the dotted key and the value parsed as a TOML literal.

    A value that is not a TOML literal (``--set sim.transport=tcp``) is taken as a string.
    """
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like KEY=VALUE (for example hold.dwell_s=5)")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r} has an empty key part")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def apply_overrides(data: dict, overrides: Iterable[str | tuple[str, Any]]) -> dict:
    """Return a deep copy of ``data`` with each dotted override set (intermediate tables created)."""
    out = copy.deepcopy(data)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {key!r}: {part!r} is a value, not a table", key=key)
            node = nxt
        node[parts[-1]] = value
    return out


#: Units read off a key's name (the house style puts them there), longest suffix first, for range messages.
_UNIT_SUFFIXES = (("_mm_s2", "mm/s^2"), ("_mm_s", "mm/s"), ("_steps_s", "steps/s"), ("_mm_per_px", "mm/px"),
                  ("_per_s", "1/s"), ("_mpa", "MPa"), ("_hz", "Hz"), ("_px", "px"), ("_mm", "mm"), ("_n", "N"),
                  ("_s", "s"))
_BOUNDS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than": ("lt", "<"),
           "less_than_equal": ("le", "<=")}


def _unit(loc: tuple) -> str:
    name = next((str(p) for p in reversed(loc) if isinstance(p, str)), "")
    return next((f" {unit}" for suffix, unit in _UNIT_SUFFIXES if f"_{name}".endswith(suffix)), "")


def _describe(err: dict) -> str:
    loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
    kind = err["type"]
    if kind in _BOUNDS:  # a number outside its field's range: the value, the bound and the unit
        name, op = _BOUNDS[kind]
        bound = err["ctx"][name]
        return f"key {loc!r} = {err.get('input')!r}: must be {op} {bound:g}{_unit(err['loc'])}"
    if kind == "finite_number":
        return f"key {loc!r} = {err.get('input')!r}: must be a finite number"
    if kind == "extra_forbidden":
        return f"key {loc!r}: unknown key (check the spelling; allowed keys are in the README)"
    if kind == "missing":
        return f"key {loc!r}: missing (required)"
    got = err.get("input")
    got_s = "" if isinstance(got, dict) else f", got {got!r}"
    return f"key {loc!r}: {err['msg']}{got_s}"


def load_dict(model: type[M], data: dict, *, source: str = "<config>") -> M:
    """Validate a plain dict into ``model``; raise ConfigError naming ``source`` and the key."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errs = exc.errors()
        lines = [_describe(e) for e in errs]
        key = ".".join(str(p) for p in errs[0]["loc"]) if errs else None
        raise ConfigError(f"{source}: " + "; ".join(lines), path=source, key=key) from None


def read_toml(path: str | Path) -> dict:
    """Read a TOML file, raising ConfigError for a missing or malformed file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found", path=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config file ({exc})", path=str(p)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})", path=str(p)) from None


def load(model: type[M], path: str | Path, overrides: Iterable[str] = ()) -> M:
    """Read ``path`` (TOML), apply dotted ``overrides`` and validate into ``model``."""
    data = apply_overrides(read_toml(path), overrides)
    return load_dict(model, data, source=str(path))


def config_hash(model: BaseModel) -> str:
    """SHA-256 of the resolved config as canonical JSON: the fingerprint recorded with every run."""
    blob = json.dumps(model.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()
