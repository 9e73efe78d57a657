"""Parameters: each concern has a frozen dataclass; a YAML file holds one mapping per section.

The default parameters ship inside the package (:data:`DEFAULT_CONFIG`,
``applefit/data/applefit.yaml``; ``config/applefit.yaml`` in the repository is the same
file for users to copy and edit, and ``applefit config`` prints it). A section missing
from a user's file keeps the defaults, and so does a key missing from a section. Unknown
keys are errors, so a typo never silently falls back to a default. The tests keep the
shipped file, the repository copy and the dataclass defaults equal.
"""

from __future__ import annotations

import argparse
import dataclasses
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from applefit.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

#: A frozen dataclass of parameters.
T = TypeVar("T", bound="DataclassInstance")

#: The default parameter file, shipped inside the package (wheel and sdist).
DEFAULT_CONFIG = Path(__file__).resolve().parent / "data" / "applefit.yaml"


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

    Lists become tuples where the default is a tuple, so frozen configs stay hashable. YAML
    reads a bare ``off`` / ``on`` (also ``no`` / ``yes``) as a boolean: where the default is a
    string (``detect.tiles: off``, ``detect.verify: on``) it becomes "off" / "on" again.
    """
    values = dict(values or {})
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {unknown} in {where or cls.__name__}; known: {sorted(known)}")
    defaults = cls()
    for key, value in values.items():
        if isinstance(getattr(defaults, key), tuple) and isinstance(value, list):
            values[key] = tuple(value)
        elif isinstance(getattr(defaults, key), str) and isinstance(value, bool):
            values[key] = "on" if value else "off"
    try:
        return dataclasses.replace(defaults, **values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid parameter in {where or cls.__name__}: {exc}") from None


@lru_cache(maxsize=1)
def _default_sections() -> dict[str, Any]:
    if not DEFAULT_CONFIG.is_file():
        raise ConfigError(f"the default parameter file {DEFAULT_CONFIG} is missing from this installation "
                          "(reinstall applefit)")
    return read_yaml(DEFAULT_CONFIG)


def load_section(cls: type[T], section: str, path: str | Path | None = None) -> T:
    """Load one section of a YAML parameter file into dataclass ``cls``.

    ``path=None`` reads the shipped defaults (:data:`DEFAULT_CONFIG`).
    """
    if path is None:
        return from_mapping(cls, _default_sections().get(section), where=f"{DEFAULT_CONFIG}:{section}")
    data = read_yaml(path)
    return from_mapping(cls, data.get(section), where=f"{path}:{section}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``applefit config``: print the default parameters, or write them to a file to start from."""
    parser.add_argument("--out", type=Path, default=None, help="write the default parameter file here")


def run(args: argparse.Namespace) -> int:
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    if args.out is None:
        print(text, end="")
        return 0
    if args.out.exists():
        raise ConfigError(f"{args.out} exists; choose another file (nothing was written)")
    args.out.write_text(text, encoding="utf-8")
    print(f"default parameters written to {args.out}; pass it with --config")
    return 0
