"""Small argument checks shared by the public layer."""

from __future__ import annotations

import datetime as _dt
import re

import numpy as np

__all__ = ["as_points", "check_choice", "parse_datetime"]

_ZONE = re.compile(r"(Z|[+-]\d\d:?\d\d)$")


def as_points(name: str, value, width: int, *, allow_nan: bool = False) -> np.ndarray:
    """Return ``value`` as a float64 array of shape ``(..., width)``.

    Raises ``ValueError`` naming ``name`` when the shape is wrong, or when values
    are not finite (NaN allowed only with ``allow_nan``; inf never).
    """
    try:
        raw = np.asarray(value)
        if np.iscomplexobj(raw):  # a cast would silently drop the imaginary part
            raise TypeError(f"{name} must be real; got complex values")
        arr = raw.astype(np.float64)
    except (TypeError, ValueError) as exc:
        if "must be real" in str(exc):
            raise
        raise TypeError(f"{name} must be numeric array-like of shape (..., {width})") from exc
    if arr.ndim == 0 or arr.shape[-1] != width:
        raise ValueError(f"{name} must have shape (..., {width}); got {arr.shape}")
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        what = "inf" if allow_nan else "NaN or inf"
        raise ValueError(f"{name} contains {what} values; remove or mask them first")
    return arr


def check_choice(name: str, value: str, choices) -> str:
    """Check that ``value`` is one of ``choices``; the message lists them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}; got {value!r}")
    return value


def parse_datetime(value) -> np.datetime64:
    """A date-time as datetime64[ns]: a ``datetime``, a ``date`` or an ISO 8601 string.

    ``"2026-03-01T10:15:00.250"`` and ``"2026-03-01 10:15:00"`` both work. A time zone
    is dropped (the wall-clock time is kept, as EXIF times carry none). Raises
    ``ValueError`` for anything else.
    """
    if isinstance(value, _dt.datetime):
        return np.datetime64(value.replace(tzinfo=None), "ns")
    if isinstance(value, _dt.date):
        return np.datetime64(value, "ns")
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"not a date-time: {value!r}")
    text = _ZONE.sub("", value.strip())
    if not re.match(r"\d{4}-\d\d-\d\d([T ]\d\d:\d\d(:\d\d(\.\d+)?)?)?$", text):
        raise ValueError(f"not an ISO 8601 date-time (2026-03-01T10:15:00): {value!r}")
    return np.datetime64(text.replace(" ", "T", 1), "ns")
