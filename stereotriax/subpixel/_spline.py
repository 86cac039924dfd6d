"""B-spline interpolants of windows: prefiltered coefficients and their gradients."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage as ndi
from scipy.interpolate import BSpline

from stereotriax.subpixel._kernels import _POLES, _compiled, _use_numba


def _cardinal_bspline(degree: int, x: np.ndarray) -> np.ndarray:
    knots = np.arange(degree + 2) - (degree + 1) / 2
    return np.nan_to_num(BSpline.basis_element(knots, extrapolate=False)(x))


@lru_cache(maxsize=4)
def _spline_kernels(order: int):
    """Values and first derivatives of the cardinal B-spline at integer offsets."""
    k = np.arange(-(order // 2), order // 2 + 1, dtype=np.float64)
    value = _cardinal_bspline(order, k)
    deriv = _cardinal_bspline(order - 1, k + 0.5) - _cardinal_bspline(order - 1, k - 0.5)
    return value, deriv


def prefilter_windows(windows: np.ndarray, order: int, *, backend: str = "auto") -> np.ndarray:
    """B-spline coefficients of each window, ``(n, h, w) -> (n, h, w)``.

    Each window is prefiltered on its own (``scipy.ndimage.spline_filter1d`` along
    rows and columns, mirror boundaries; or the same recursive filter compiled with
    numba, ``backend="auto"`` when numba is installed, ``"numpy"`` to force SciPy);
    points used later must stay a few pixels inside the window, where the boundary
    has no effect on a flat background.
    """
    if _use_numba(backend):
        return _compiled().prefilter(
            np.ascontiguousarray(windows, dtype=np.float64), _POLES[order]
        )
    c = ndi.spline_filter1d(windows, order, axis=1, mode="mirror")
    return ndi.spline_filter1d(c, order, axis=2, mode="mirror")


def _spline_gradients(coeffs: np.ndarray, order: int):
    """Gradient of the interpolating spline at the knots, ``(n, h, w)`` each."""
    value, deriv = _spline_kernels(order)
    gcol = ndi.convolve1d(ndi.convolve1d(coeffs, deriv, axis=2), value, axis=1)
    grow = ndi.convolve1d(ndi.convolve1d(coeffs, deriv, axis=1), value, axis=2)
    return grow, gcol


# --- IC-GN ------------------------------------------------------------------------------
