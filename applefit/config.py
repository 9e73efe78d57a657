"""Parameters: each concern has a frozen dataclass of defaults; YAML files in config/ override them.

A YAML file holds one mapping per section (``geometry:``, ``detect:``, ...). Unknown
keys are errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import yaml

from applefit.errors import ConfigError

T = TypeVar("T")

#: The repository's default parameter file (also valid as a template for users).
DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "applefit.yaml"


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping, with errors that name the file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def from_mapping(cls: type[T], values: dict[str, Any] | None, *, where: str = "") -> T:
    """Build dataclass ``cls`` from ``values``; missing keys keep their defaults.

    Lists become tuples where the default is a tuple, so frozen configs stay hashable.
    """
    values = dict(values or {})
    known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {unknown} in {where or cls.__name__}; known: {sorted(known)}")
    defaults = cls()  # type: ignore[call-arg]
    for key, value in values.items():
        if isinstance(getattr(defaults, key), tuple) and isinstance(value, list):
            values[key] = tuple(value)
    try:
        return dataclasses.replace(defaults, **values)  # type: ignore[type-var]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid parameter in {where or cls.__name__}: {exc}") from None


def load_section(cls: type[T], section: str, path: str | Path | None = None) -> T:
    """Load one section of a YAML parameter file into dataclass ``cls`` (defaults if ``path`` is None)."""
    if path is None:
        return cls()  # type: ignore[call-arg]
    data = read_yaml(path)
    return from_mapping(cls, data.get(section), where=f"{path}:{section}")
