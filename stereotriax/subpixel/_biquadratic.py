"""ZNCC at integer shifts and the 9-point quadric fit of its peak (bi-quadratic DIC)."""

from __future__ import annotations

import numpy as np

from stereotriax.subpixel._status import FLAT, NO_MAXIMUM, OK, PEAK_OUTSIDE


def zncc_integer(template: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """ZNCC of each template at every integer shift inside its window.

    Parameters
    ----------
    template : (n, t, t) array
        Reference subsets.
    windows : (n, t + 2 s, t + 2 s) array
        Current windows, centred like the templates, searched over ``+/- s`` px.

    Returns
    -------
    (n, 2 s + 1, 2 s + 1) float64
        ZNCC; element ``[i, s + dr, s + dc]`` correlates template ``i`` with the window
        shifted by ``(dr, dc)`` pixels. NaN where either subset is flat.
    """
    n, t, _ = template.shape
    m = windows.shape[1] - t + 1
    tz = template - template.mean(axis=(1, 2), keepdims=True)
    tnorm = np.sqrt(np.einsum("nij,nij->n", tz, tz))
    num = np.empty((n, m, m))
    for a in range(m):  # loop over the (2 s + 1)^2 shifts, not over targets
        for b in range(m):
            num[:, a, b] = np.einsum("nij,nij->n", windows[:, a : a + t, b : b + t], tz)
    ii = np.zeros((n, windows.shape[1] + 1, windows.shape[2] + 1))
    ii[:, 1:, 1:] = windows.cumsum(1).cumsum(2)
    ii2 = np.zeros_like(ii)
    ii2[:, 1:, 1:] = (windows**2).cumsum(1).cumsum(2)

    def box(s):
        return s[:, t:, t:] - s[:, :-t, t:] - s[:, t:, :-t] + s[:, :-t, :-t]

    s1, s2 = box(ii), box(ii2)
    var = np.maximum(s2 - s1**2 / (t * t), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / (tnorm[:, None, None] * np.sqrt(var))
    out[~np.isfinite(out)] = np.nan
    return out


# least squares of c = a0 + a1 x + a2 y + a3 x^2 + a4 x y + a5 y^2 on the 3x3 grid
_GY, _GX = np.mgrid[-1:2, -1:2]
_DESIGN = np.stack(
    [
        np.ones(9),
        _GX.ravel(),
        _GY.ravel(),
        _GX.ravel() ** 2,
        (_GX * _GY).ravel(),
        _GY.ravel() ** 2,
    ],
    axis=1,
)
_PINV = np.linalg.pinv(_DESIGN)  # (6, 9)


def fit_quadric_peak(surfaces: np.ndarray):
    """Peak of the 9-point 2D quadratic fitted to 3x3 correlation patches.

    Parameters
    ----------
    surfaces : (n, 3, 3) array
        Correlation values around an integer maximum, ``[row, col]`` offsets -1..1.

    Returns
    -------
    offset : (n, 2) float64
        ``(row, col)`` of the fitted maximum relative to the centre pixel; NaN where
        the status is not ``ok``.
    peak : (n,) float64
        Fitted correlation value at the maximum.
    status : (n,) int8
        ``ok``; ``no_maximum`` where the fitted quadric is not concave (Hessian not
        negative definite: a saddle, a minimum or a flat ridge); ``peak_outside``
        where the stationary point lies outside the 3x3 patch (``|offset| > 1``).

    Notes
    -----
    The paper's "bi-quadratic approximation of the correlation coefficient surface"
    (after Nishimura et al., 2016) is read as the full 6-term quadric fitted by least
    squares to the 9 values; its maximum solves ``H d = -g`` with
    ``H = [[2 a5, a4], [a4, 2 a3]]`` in ``(row, col)`` order.
    """
    s = np.asarray(surfaces, dtype=np.float64).reshape(-1, 9)
    a = s @ _PINV.T  # (n, 6)
    hxx, hxy, hyy = 2 * a[:, 3], a[:, 4], 2 * a[:, 5]
    det = hxx * hyy - hxy**2
    # strictly concave: both curvatures negative, not a ridge to round-off
    curv = np.maximum(np.abs(hxx), np.abs(hyy)) ** 2
    concave = (hxx < 0) & (det > 1e-8 * curv) & np.isfinite(det)
    with np.errstate(invalid="ignore", divide="ignore"):
        dx = (-a[:, 1] * hyy + a[:, 2] * hxy) / det
        dy = (-a[:, 2] * hxx + a[:, 1] * hxy) / det
    status = np.full(len(s), OK, np.int8)
    status[~concave] = NO_MAXIMUM
    inside = (np.abs(dx) <= 1) & (np.abs(dy) <= 1)
    status[concave & ~inside] = PEAK_OUTSIDE
    good = status == OK
    peak = a[:, 0] + a[:, 1] * dx + a[:, 2] * dy + a[:, 3] * dx**2 + a[:, 4] * dx * dy
    peak = peak + a[:, 5] * dy**2
    offset = np.stack([dy, dx], axis=1)
    offset[~good] = np.nan
    peak = np.where(good, peak, np.nan)
    return offset, peak, status


def biquadratic(template: np.ndarray, windows: np.ndarray):
    """Sub-pixel shift by ZNCC at integer shifts and the 9-point quadric fit.

    Parameters
    ----------
    template : (n, t, t) array
        Reference subsets (integer grid).
    windows : (n, t + 2 s, t + 2 s) array
        Current windows, same centres as the templates, searched over ``+/- s``.

    Returns
    -------
    shift : (n, 2) float64
        ``(row, col)`` shift of the current pattern with respect to the template;
        NaN where the status is not ``ok``.
    zncc : (n,) float64
        Fitted correlation at the peak (clipped to 1).
    status : (n,) int8
        ``ok``, ``peak_outside`` (the integer maximum is on the border of the searched
        range, or the fitted peak leaves it), ``no_maximum`` or ``flat``.
    """
    n = len(template)
    c = zncc_integer(template, windows)
    m = c.shape[1]
    s = (m - 1) // 2
    flat = ~np.isfinite(c).all(axis=(1, 2))
    best = np.nanargmax(np.where(np.isfinite(c), c, -np.inf).reshape(n, -1), axis=1)
    br, bc = np.divmod(best, m)
    border = (br == 0) | (bc == 0) | (br == m - 1) | (bc == m - 1)
    r0 = np.clip(br, 1, m - 2)
    c0 = np.clip(bc, 1, m - 2)
    idx = np.arange(n)[:, None, None]
    patch = c[idx, r0[:, None, None] + _GY[None], c0[:, None, None] + _GX[None]]
    offset, peak, status = fit_quadric_peak(np.nan_to_num(patch))
    shift = np.stack([r0 - s, c0 - s], axis=1) + offset
    status[border & (status == OK)] = PEAK_OUTSIDE
    status[flat] = FLAT
    shift[status != OK] = np.nan
    return shift, np.minimum(peak, 1.0), status


# --- B-splines --------------------------------------------------------------------------
