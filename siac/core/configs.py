"""Shared mechanics of the algorithms' configuration dataclasses: validation and YAML-friendly round trips."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any, TypeVar

from .errors import ConfigError

T = TypeVar("T")


def raise_first_failure(checks: Iterable[tuple[bool, str]]) -> None:
    """Raise :class:`ConfigError` with the message of the first check that is false."""
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)


def config_to_dict(config: Any) -> dict[str, Any]:
    """The fields as plain data; tuples become lists so that YAML can hold them."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def config_from_dict(cls: type[T], values: dict[str, Any], label: str) -> T:
    """Inverse of :func:`config_to_dict`; unknown fields are a :class:`ConfigError`."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown {label} config fields: {', '.join(unknown)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
