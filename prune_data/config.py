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
import functools
import hashlib
import json
import math
import typing
from pathlib import Path
from typing import Any, TypeVar

from prune_data.errors import ConfigError, InputError

C = TypeVar("C")


def enum_value(cls: type[enum.Enum], value: Any, name: str) -> enum.Enum:
    """``value`` as a member of ``cls``; a ConfigError that lists the valid values otherwise."""
    try:
        return cls(value)
    except ValueError as exc:
        choices = ", ".join(str(m.value) for m in cls)
        raise ConfigError(f"{name} must be one of {choices}, got {value!r}") from exc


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


def _check_plain(cls: type, data: Any, where: str, key: str = "") -> None:
    """Unknown keys and non-finite numbers, which type validation lets through, are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: {key or 'the config'} must be an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(key + str(u) for u in unknown)}; "
                          f"valid keys{' of ' + key.rstrip('.') if key else ''} are {', '.join(fields)}")
    for name, value in data.items():
        if dataclasses.is_dataclass(hints[name]):
            _check_plain(hints[name], value, where, f"{key}{name}.")
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{where}: {key}{name} must be a finite number, got {v}")


@functools.lru_cache(maxsize=None)
def _adapter(cls: type):
    import pydantic

    return pydantic.TypeAdapter(cls)


def config_from_dict(cls: type[C], data: dict[str, Any], *, where: str = "config") -> C:
    """Build ``cls`` from a dict such as :func:`config_to_dict` gives, validated by type and range.

    Types are checked strictly (pydantic, strict mode): ``"false"`` is not a boolean, ``1.5``
    not an integer, an enum takes one of its values; ranges are each config's own
    ``__post_init__`` checks. Unknown keys and NaN or infinite numbers are errors.

    Raises
    ------
    ConfigError
        One line naming the key, the problem and, for a choice, the valid values.
    """
    import pydantic

    _check_plain(cls, data, where)
    try:
        return _adapter(cls).validate_json(json.dumps(data), strict=True)
    except pydantic.ValidationError as exc:
        first = exc.errors()[0]
        key = ".".join(str(k) for k in first["loc"])
        got = first.get("input")
        shown = "" if isinstance(got, dict) else f", got {json.dumps(got)}"
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise ConfigError(f"{where}: {key}: {first['msg']}{shown}{more}") from exc
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def load_config(cls: type[C], path: str | Path, *, key: str | None = "config") -> C:
    """Read a config from a JSON file: a bare config object, or a sidecar holding it under ``key``."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder, not a config file")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(path, "no such config file") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"is not valid JSON ({exc})") from exc
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})") from exc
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
