"""Typed configs as plain data: to and from JSON-ready dicts, and a stable hash.

Takes frozen dataclass configs (nested, with enums) and gives dicts for the JSON
written beside every output, back again (``--config FILE``), and a SHA-256 of
their canonical JSON.

Usage::

    data = config_to_dict(LabelConfig())
    assert config_from_dict(LabelConfig, data) == LabelConfig()
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import typing
from pathlib import Path
from typing import Any, TypeVar

from prune_data.errors import ConfigError, InputError

C = TypeVar("C")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) dataclass config; enums become their values."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        return value

    return plain(config)


def config_from_dict(cls: type[C], data: dict[str, Any], *, where: str = "config") -> C:
    """Build ``cls`` from a dict such as :func:`config_to_dict` gives; unknown keys are an error."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys are {', '.join(fields)}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            value = config_from_dict(hint, value, where=f"{where}.{name}")
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def load_config(cls: type[C], path: str | Path, *, key: str | None = "config") -> C:
    """Read a config from a JSON file: a bare config object, or a sidecar holding it under ``key``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(path, "no such config file") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"is not valid JSON ({exc})") from exc
    if key is not None and isinstance(data, dict) and key in data:
        data = data[key]
    return config_from_dict(cls, data, where=str(path))


def config_hash(config: Any) -> str:
    """SHA-256 hex digest of the config's canonical JSON."""
    text = json.dumps(config_to_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
