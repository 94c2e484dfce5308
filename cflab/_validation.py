"""One field checker for every validated object, and the one grey-image conversion.

Declarative, in the spirit of scikit-learn's ``_parameter_constraints``: a frozen dataclass
lists ``{field: constraint}`` in ``_constraints`` and inherits :class:`Validated`, whose
``__post_init__`` checks every listed field and then calls ``_check_relations()`` for checks
that involve several fields. A failed check raises :class:`cflab.exceptions.ConfigError` (a
``ValueError``) naming the field and the value: ``stage.lead_m must be > 0, got -1``.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Lens(Validated):
...     _prefix = "lens"
...     _constraints = {"focal_m": Real(0, lo_open=True)}
...     focal_m: float = 0.004
>>> Lens(-1.0)
Traceback (most recent call last):
...
cflab.exceptions.ConfigError: lens.focal_m must be > 0, got -1.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from cflab.exceptions import ConfigError

__all__ = ["check", "Constraint", "Real", "Integer", "Text", "Flag", "OneOf", "Vector",
           "InstanceOf", "Optional", "Validated", "validate_fields", "check_value", "as_real",
           "check_image", "as_grey", "POSITIVE", "NONNEG", "FINITE"]


def check(cond: bool, name: str, msg: str, value: Any) -> None:
    """Raise ``ConfigError(f"{name} {msg}, got {value!r}")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{name} {msg}, got {value!r}")


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


class Constraint:
    """A check of one value; ``constraint(name, value)`` raises or returns None."""

    def __call__(self, name: str, value: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Real(Constraint):
    """A finite real number (not a bool), optionally within bounds."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __call__(self, name: str, value: Any) -> None:
        check(_is_real(value) and math.isfinite(value), name, "must be a finite number", value)
        if self.lo is not None:
            if self.lo_open:
                check(value > self.lo, name, f"must be > {self.lo:g}", value)
            else:
                check(value >= self.lo, name, f"must be >= {self.lo:g}", value)
        if self.hi is not None:
            if self.hi_open:
                check(value < self.hi, name, f"must be < {self.hi:g}", value)
            else:
                check(value <= self.hi, name, f"must be <= {self.hi:g}", value)


FINITE = Real()
POSITIVE = Real(0.0, lo_open=True)
NONNEG = Real(0.0)


@dataclass(frozen=True)
class Integer(Constraint):
    """An integer (not a bool), optionally within ``[lo, hi]``."""

    lo: int | None = None
    hi: int | None = None

    def __call__(self, name: str, value: Any) -> None:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
        if ok and self.lo is not None:
            ok = value >= self.lo
        if ok and self.hi is not None:
            ok = value <= self.hi
        if self.lo is not None and self.hi is not None:
            rng = f" in [{self.lo}, {self.hi}]"
        elif self.lo == 1:
            rng = " >= 1 (a positive integer)"
        elif self.lo is not None:
            rng = f" >= {self.lo}"
        elif self.hi is not None:
            rng = f" <= {self.hi}"
        else:
            rng = ""
        check(ok, name, f"must be an integer{rng}", value)


@dataclass(frozen=True)
class Text(Constraint):
    """A string, non-empty unless ``empty``."""

    empty: bool = False

    def __call__(self, name: str, value: Any) -> None:
        check(isinstance(value, str) and (self.empty or bool(value.strip())), name,
              "must be a string" if self.empty else "must be a non-empty string", value)


@dataclass(frozen=True)
class Flag(Constraint):
    """``True`` or ``False``."""

    def __call__(self, name: str, value: Any) -> None:
        check(isinstance(value, (bool, np.bool_)), name, "must be true or false", value)


class OneOf(Constraint):
    """One of the given values."""

    def __init__(self, *options: Any) -> None:
        self.options = tuple(options)

    def __call__(self, name: str, value: Any) -> None:
        check(value in self.options, name, f"must be one of {self.options}", value)


@dataclass(frozen=True)
class Vector(Constraint):
    """A tuple/list of ``n`` items (any length if ``n`` is None), each checked by ``item``."""

    n: int | None
    item: Constraint = FINITE
    what: str = ""

    def __call__(self, name: str, value: Any) -> None:
        ok = isinstance(value, (tuple, list, np.ndarray)) and (self.n is None
                                                             or len(value) == self.n)
        check(ok, name, self.what or f"must hold {self.n} values", value)
        for i, v in enumerate(value):
            self.item(f"{name}[{i}]", v)


@dataclass(frozen=True)
class Optional(Constraint):
    """``None`` or a value that passes ``inner``."""

    inner: Constraint

    def __call__(self, name: str, value: Any) -> None:
        if value is not None:
            self.inner(name, value)


@dataclass(frozen=True)
class InstanceOf(Constraint):
    """An instance of ``cls`` (or None when ``optional``)."""

    cls: type
    optional: bool = False

    def __call__(self, name: str, value: Any) -> None:
        if value is None and self.optional:
            return
        check(isinstance(value, self.cls), name,
              f"must be a {self.cls.__name__}" + (" or absent" if self.optional else ""), value)


def check_value(constraint: Constraint, name: str, value: Any) -> Any:
    """Check one value (e.g. a function argument) and return it."""
    constraint(name, value)
    return value


def as_real(name: str, value: Any, constraint: Constraint = FINITE) -> float:
    """Check a number (a function argument) against ``constraint`` and return it as a float."""
    constraint(name, value)
    return float(value)


def validate_fields(obj: Any, constraints: dict[str, Constraint], prefix: str = "") -> None:
    """Check each ``getattr(obj, field)`` against its constraint; names are ``prefix.field``."""
    for field_name, constraint in constraints.items():
        constraint(f"{prefix}.{field_name}" if prefix else field_name, getattr(obj, field_name))


class Validated:
    """Mixin for frozen dataclasses: checks ``_constraints`` on construction.

    Subclasses set ``_prefix`` (the name used in messages, e.g. ``"stage"``), ``_constraints``
    and, for checks across fields, override ``_check_relations``.
    """

    _prefix: ClassVar[str] = ""
    _constraints: ClassVar[dict[str, Constraint]] = {}

    def __post_init__(self) -> None:
        validate_fields(self, self._constraints, self._prefix)
        self._check_relations()

    def _check_relations(self) -> None:
        """Checks involving several fields (override)."""


# ------------------------------------------------------------------------------ images
def check_image(image: Any, name: str = "image", *, colour_channels: tuple = (3,),
                convert: bool = False) -> np.ndarray:
    """Validate an 8-bit frame: grey ``(H, W)`` / ``(H, W, 1)`` (returned 2-D) or colour
    ``(H, W, C)`` with ``C`` in ``colour_channels``, at least 2×2 pixels.

    ``convert=True`` also accepts uint16 (top 8 bits), float (values in 0…1 are scaled to
    0…255) and other integer images, rounded and clipped to 8 bits; otherwise the dtype must be
    ``uint8``. Errors are ``ValueError`` naming ``name``, the expected layout and what was given.
    """
    layout = "8-bit grey (H, W) or " + " / ".join(f"(H, W, {c})" for c in colour_channels)
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array ({layout}), got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in colour_channels)):
        raise ValueError(f"{name} must be {layout}, got shape {image.shape}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"{name} must be at least 2x2 pixels, got shape {image.shape}")
    if image.dtype != np.uint8:
        if not convert:
            raise ValueError(f"{name} must have dtype uint8 ({layout}), got {image.dtype}")
        image = _to_uint8(image, name)
    return image


def as_grey(image: Any, name: str = "image", *, convert: bool = False,
            colour_channels: tuple = (3, 4)) -> np.ndarray:
    """The 8-bit 2-D grey version of a grey, BGR or BGRA frame (``cv2.cvtColor``), validated by
    :func:`check_image` (``convert`` and ``colour_channels`` as there). The one grey conversion
    of cflab.

    >>> import numpy as np
    >>> as_grey(np.full((4, 4, 3), 200, np.uint8)).shape
    (4, 4)
    """
    import cv2

    image = check_image(image, name, colour_channels=colour_channels, convert=convert)
    if image.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(image, code)
    return image


def _to_uint8(arr: np.ndarray, name: str) -> np.ndarray:
    if arr.dtype == np.uint16:
        return (arr >> 8).astype(np.uint8)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: unsupported image dtype {arr.dtype}")
    a = arr.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: image contains NaN or inf")
    if a.max() <= 1.0 and np.issubdtype(arr.dtype, np.floating):
        a = a * 255.0  # float images in [0, 1]
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)
