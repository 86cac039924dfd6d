"""Small argument checks shared by the public layer."""

from __future__ import annotations

import numpy as np

__all__ = ["as_points", "check_choice"]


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
