"""Configuration files: TOML into strict pydantic models, dotted overrides, errors that name file and key.

Every config model in the project derives from :class:`Strict` (unknown keys rejected, no silent
coercion of strings into numbers).  :func:`load` reads a TOML file, applies ``KEY=VALUE`` overrides
(dotted paths, values parsed as TOML literals) and validates; any problem raises :class:`ConfigError`
whose message names the file, the key and what was expected.
"""

from confkit.core import (
    ConfigError,
    Strict,
    apply_overrides,
    config_hash,
    load,
    load_dict,
    parse_override,
    read_toml,
)

__all__ = ["ConfigError", "Strict", "apply_overrides", "config_hash", "load", "load_dict", "parse_override", "read_toml"]
