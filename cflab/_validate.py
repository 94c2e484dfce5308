"""Field checks for config ``__post_init__`` methods: a failed check raises ``ValueError``
naming the field and the offending value (``stage.lead_m must be > 0, got -1``)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["check", "finite", "positive", "nonneg"]


def check(cond: bool, name: str, msg: str, value: Any) -> None:
    """Raise ``ValueError(f"{name} {msg}, got {value!r}")`` unless ``cond``."""
    if not cond:
        raise ValueError(f"{name} {msg}, got {value!r}")


def finite(name: str, value: Any) -> None:
    """``value`` is a finite real number (not a bool)."""
    check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
          name, "must be a finite number", value)


def positive(name: str, value: Any) -> None:
    """``value`` is finite and > 0."""
    finite(name, value)
    check(value > 0, name, "must be > 0", value)


def nonneg(name: str, value: Any) -> None:
    """``value`` is finite and >= 0."""
    finite(name, value)
    check(value >= 0, name, "must be >= 0", value)
