"""Pure kernels for sub-pixel target localisation, vectorised over targets.

Every kernel works on a *stack* of small windows, one per target, shaped
``(n, h, w)``, so that one call handles all the targets of a frame; there is no
Python loop over targets. Coordinates inside a window are ``(row, col)`` with pixel
centres at integers (OpenCV's convention), ``row`` = image ``v``, ``col`` = image ``u``.

The three estimators, from the cheapest to the most precise (the paper's PTV and
bi-quadratic sub-pixel DIC, and IC-GN; ``benchmarks/subpixel.py`` and
``benchmarks/subpixel_real.py`` measure them):

* :func:`ptv_centroids`: binarise each window at its local mid level and take the
  centroid of the blob nearest a prediction (the paper's PTV step, +/-0.3 px).
* :func:`biquadratic`: zero-normalised cross-correlation (ZNCC) at integer shifts
  and a 9-point 2D quadratic fit of the correlation peak (the paper's
  "bi-quadratic" sub-pixel DIC); pixel-locking bias of a few 0.01 px.
* :func:`icgn`: inverse compositional Gauss-Newton with a first-order (affine)
  shape function and the ZNSSD criterion on a B-spline interpolant of the current
  image; unbiased to a few 0.001 px and at the noise bound.

Per-target failures are reported in an int8 status array with the flags of
``vocabulary.STATUS["subpixel"]``; positions are NaN where the status is not ``ok``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage as ndi
from scipy.interpolate import BSpline

from stereotriax.vocabulary import STATUS

__all__ = [
    "IcgnReference",
    "biquadratic",
    "cramer_rao_bound",
    "extract_windows",
    "fit_quadric_peak",
    "has_compiled_kernels",
    "icgn",
    "icgn_image",
    "icgn_reference",
    "prefilter_windows",
    "ptv_centroids",
    "window_origins",
    "window_stats",
    "zncc_integer",
]

_S = STATUS["subpixel"]
OK = _S.ok
NOT_CONVERGED = _S.not_converged
NO_MAXIMUM = _S.no_maximum
PEAK_OUTSIDE = _S.peak_outside
OUT_OF_WINDOW = _S.out_of_window
FLAT = _S.flat
NO_BLOB = _S.no_blob

#: relative eigenvalue below which a warp direction is treated as unobservable
_RANK_TOL = 5e-2
_NOISE_K = 4.0  # (2x the median gradient magnitude)^2
_BAND = 3  # pixels kept beyond the strong-gradient band (30 % of the largest)


# --- windows --------------------------------------------------------------------------


def extract_windows(image: np.ndarray, centers: np.ndarray, half: int):
    """Cut square windows of side ``2 * half + 1`` centred on integer pixels.

    Parameters
    ----------
    image : (H, W) array
        Greyscale image.
    centers : (n, 2) int array
        Window centres ``(row, col)``.
    half : int
        Half side of the windows.

    Returns
    -------
    windows : (n, 2 * half + 1, 2 * half + 1) float64
        The windows; windows reaching outside the image are clamped inside it.
    origin : (n, 2) int
        ``(row, col)`` of each window's first pixel in the image.
    inside : (n,) bool
        False where the requested window left the image (then ``origin`` was moved).
    """
    h, w = image.shape
    side = 2 * half + 1
    centers = np.asarray(centers, dtype=np.int64).reshape(-1, 2)
    origin = centers - half
    inside = (
        (origin[:, 0] >= 0)
        & (origin[:, 1] >= 0)
        & (origin[:, 0] + side <= h)
        & (origin[:, 1] + side <= w)
    )
    if side > h or side > w:
        raise ValueError(f"window side {side} is larger than the image {image.shape}")
    origin = np.stack(
        [np.clip(origin[:, 0], 0, h - side), np.clip(origin[:, 1], 0, w - side)], axis=1
    )
    view = sliding_window_view(image, (side, side))
    windows = view[origin[:, 0], origin[:, 1]].astype(np.float64)
    return windows, origin, inside


# --- PTV: binarised centroid ----------------------------------------------------------


def ptv_centroids(
    windows: np.ndarray,
    predicted: np.ndarray,
    polarity: np.ndarray,
    *,
    min_area: float = 4.0,
    min_contrast: float = 0.0,
):
    """Binarised centroid of the blob nearest a prediction, in each window.

    Parameters
    ----------
    windows : (n, h, w) array
        One window per target.
    predicted : (n, 2) array
        Predicted position ``(row, col)`` in window coordinates.
    polarity : (n,) array of +1 / -1
        +1 for bright targets on a dark background, -1 for dark targets.
    min_area : float
        Blobs smaller than this (pixel2) are noise and are ignored.
    min_contrast : float
        Windows whose ``max - min`` is below this are flat: no blob is looked for.

    Returns
    -------
    centroid : (n, 2) float64
        ``(row, col)`` centroid in window coordinates; NaN where no blob was found.
    area : (n,) float64
        Blob area (pixel2); NaN where none.
    status : (n,) int8
        ``ok`` or ``no_blob`` (``STATUS["subpixel"]``).

    Notes
    -----
    The threshold is the window's local mid level ``(min + max) / 2`` (the paper's
    binarisation, "Precision: introduction of sub-pixel DIC", made local). All the
    windows are labelled in one call of ``cv2.connectedComponentsWithStats`` on a
    mosaic of the windows separated by blank rows (8-connectivity); the blob whose
    centroid is nearest the prediction is kept.
    """
    n, h, w = windows.shape
    lo = windows.min(axis=(1, 2))
    hi = windows.max(axis=(1, 2))
    mid = 0.5 * (lo + hi)
    pol = np.asarray(polarity, dtype=np.float64).reshape(n, 1, 1)
    mosaic = np.zeros((n, h + 1, w), np.uint8)
    mosaic[:, :h] = (windows - mid[:, None, None]) * pol > 0
    mosaic[hi - lo <= min_contrast] = 0
    _, _, stats, cents = cv2.connectedComponentsWithStats(
        mosaic.reshape(n * (h + 1), w), connectivity=8, ltype=cv2.CV_32S
    )
    stats, cents = stats[1:], cents[1:]
    k = stats[:, cv2.CC_STAT_TOP] // (h + 1)
    crow = cents[:, 1] - k * (h + 1)
    ccol = cents[:, 0]
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    pred = np.asarray(predicted, dtype=np.float64)
    d2 = (crow - pred[k, 0]) ** 2 + (ccol - pred[k, 1]) ** 2
    d2[area < min_area] = np.inf
    centroid = np.full((n, 2), np.nan)
    out_area = np.full(n, np.nan)
    status = np.full(n, NO_BLOB, np.int8)
    if len(k):
        order = np.lexsort((d2, k))
        ks, first = np.unique(k[order], return_index=True)
        best = order[first]
        good = np.isfinite(d2[best])
        ks, best = ks[good], best[good]
        centroid[ks, 0] = crow[best]
        centroid[ks, 1] = ccol[best]
        out_area[ks] = area[best]
        status[ks] = OK
    return centroid, out_area, status


# --- ZNCC at integer shifts and the bi-quadratic peak -------------------------------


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
        return _kernels()[0](np.ascontiguousarray(windows, dtype=np.float64), _POLES[order])
    c = ndi.spline_filter1d(windows, order, axis=1, mode="mirror")
    return ndi.spline_filter1d(c, order, axis=2, mode="mirror")


def _spline_gradients(coeffs: np.ndarray, order: int):
    """Gradient of the interpolating spline at the knots, ``(n, h, w)`` each."""
    value, deriv = _spline_kernels(order)
    gcol = ndi.convolve1d(ndi.convolve1d(coeffs, deriv, axis=2), value, axis=1)
    grow = ndi.convolve1d(ndi.convolve1d(coeffs, deriv, axis=1), value, axis=2)
    return grow, gcol


# --- IC-GN ------------------------------------------------------------------------------


class IcgnReference(NamedTuple):
    """Precomputed reference subsets for :func:`icgn` (K points per target).

    Attributes
    ----------
    center : (n, 2) int64
        Subset centre ``(row, col)`` in the reference image.
    xi, eta : (n, K) float64
        Point offsets along columns and rows from the centre.
    weight : (n, K) float64
        1 for points used, 0 for padding.
    f : (n, K) float64
        Zero-mean reference intensities (weighted mean removed).
    fnorm : (n,) float64
        ``sqrt(sum w f^2)``.
    jac : (n, K, 6) float64
        Steepest-descent images for ``p = (u, u_x, u_y, v, v_x, v_y)`` from the
        reference gradients (the test functions: the estimate solves ``J^T r = 0``).
    hess : (n, 6, 6) float64
        Gauss-Newton matrix ``J^T J_s`` (not symmetric when the gradients are central
        differences).
    jsum, jf : (n, 6) float64
        ``sum J`` and ``J^T f`` (constant over the iterations).
    scale : (n, 6) float64
        Parameter scales ``(1, r, r, 1, r, r)``, ``r`` the largest point offset.
    basis : (n, 6, 6) float64
        Eigenvectors of the scaled reference Hessian (columns).
    keep : (n, 6) bool
        Directions of ``basis`` that the data determine; the others (the rotation of
        a round dot) are held fixed during the iterations.
    sum_fx2, sum_fy2 : (n,) float64
        ``sum w f_col^2`` and ``sum w f_row^2``: the Cramer-Rao denominators.
    status : (n,) int8
        ``ok`` or ``flat``.
    sgrad : (n, K, 2) float64
        ``(f_col, f_row)`` from the derivative of the B-spline interpolant, weighted:
        the steepest-descent images ``J_s`` built from them are the sensitivity of the
        interpolated image to the warp (the same as ``jac`` with
        ``gradient="spline"``).
    jsum_s : (n, 6) float64
        ``sum J_s``.
    """

    center: np.ndarray
    xi: np.ndarray
    eta: np.ndarray
    weight: np.ndarray
    f: np.ndarray
    fnorm: np.ndarray
    jac: np.ndarray
    hess: np.ndarray
    jsum: np.ndarray
    jf: np.ndarray
    scale: np.ndarray
    basis: np.ndarray
    keep: np.ndarray
    sum_fx2: np.ndarray
    sum_fy2: np.ndarray
    status: np.ndarray
    sgrad: np.ndarray
    jsum_s: np.ndarray


def icgn_reference(
    windows: np.ndarray,
    origin: np.ndarray,
    radius: int,
    *,
    order: int = 5,
    edge_fraction: float = 0.02,
    pixels: str = "edge",
    gradient: str = "central",
) -> IcgnReference:
    """Prepare reference subsets for IC-GN from reference windows.

    Parameters
    ----------
    windows : (n, h, h) array
        Reference windows, with at least ``order`` pixels of margin around the square
        subset of half side ``radius`` centred in the window.
    origin : (n, 2) int
        Window origins ``(row, col)`` in the reference image.
    radius : int
        Half side of the square subset.
    order : {3, 5}
        B-spline order of the current-image interpolant (and of the gradients with
        ``gradient="spline"``); the windows need ``order`` pixels of margin.
    edge_fraction : float
        Keep the subset pixels whose gradient magnitude exceeds this fraction of the
        subset's largest and twice the median gradient magnitude (the noise level of
        the flat majority of a dot's subset); the rest (flat interior and background)
        carries no information on position (it adds nothing to ``sum f_x^2``), slows
        the convergence with noise and is dropped.
    pixels : {"edge", "all"}
        ``"edge"`` (default): only the pixels ``edge_fraction`` selects; ``"all"``:
        every pixel of the subset (a plain full-subset IC-GN; measured no more
        accurate, on real photographs or synthetic dots, and slower).
    gradient : {"central", "spline"}
        Reference gradients by central differences of the pixels (default), or the
        derivative of the B-spline interpolant at the knots. Measured on real
        photographs of dots moved by exact sub-pixel steps
        (``benchmarks/subpixel_real.py``), the spline derivative raises the RMS error
        by about half and the phase-locked bias two- to three-fold; on synthetic
        dots central differences are also less biased
        (``benchmarks/subpixel.py``).

    Returns
    -------
    IcgnReference
    """
    if pixels not in ("edge", "all"):
        raise ValueError(f"pixels must be 'edge' or 'all'; got {pixels!r}")
    if gradient not in ("central", "spline"):
        raise ValueError(f"gradient must be 'central' or 'spline'; got {gradient!r}")
    n, h, _ = windows.shape
    c0 = h // 2
    if c0 - radius < order:
        raise ValueError(f"windows of side {h} are too small for a subset radius {radius}")
    coeffs = prefilter_windows(windows, order)
    srow, scol = _spline_gradients(coeffs, order)
    if gradient == "spline":
        grow, gcol = srow, scol
    else:
        grow, gcol = np.gradient(np.asarray(windows, np.float64), axis=(1, 2))
    sl = slice(c0 - radius, c0 + radius + 1)
    f = windows[:, sl, sl].reshape(n, -1)
    fy = grow[:, sl, sl].reshape(n, -1)
    fx = gcol[:, sl, sl].reshape(n, -1)
    sy = srow[:, sl, sl].reshape(n, -1)
    sx = scol[:, sl, sl].reshape(n, -1)
    eta, xi = (
        g.ravel().astype(np.float64) for g in np.mgrid[-radius : radius + 1, -radius : radius + 1]
    )
    g2 = fx**2 + fy**2
    gmax = g2.max(axis=1)
    # the flat majority of a dot's subset sets the noise level of the gradient: keep
    # pixels clearly above it (noise-only pixels add no information, only iterations)
    gnoise = np.median(g2, axis=1)
    keep = g2 >= np.maximum((edge_fraction**2) * gmax, _NOISE_K * gnoise)[:, None]
    # ... and only near the dot's edge: noise alone passes that test in a few per cent
    # of the background pixels, scattered over the subset
    side = 2 * radius + 1
    strong = (g2 >= 0.09 * gmax[:, None]).reshape(n, side, side)
    plane = np.zeros((3, 3, 3), bool)
    plane[1] = True
    band = ndi.binary_dilation(strong, structure=plane, iterations=_BAND)
    keep &= band.reshape(n, -1)
    if pixels == "all":
        keep = np.ones_like(keep)
    kmax = max(int(keep.sum(axis=1).max()), 1)
    idx = np.argsort(~keep, axis=1, kind="stable")[:, :kmax]  # kept pixels first
    take = np.take_along_axis
    w = take(keep, idx, 1).astype(np.float64)
    f, fx, fy = take(f, idx, 1), take(fx, idx, 1), take(fy, idx, 1)
    sx, sy = take(sx, idx, 1), take(sy, idx, 1)
    xi, eta = xi[idx], eta[idx]
    sw = w.sum(axis=1)
    fm = (w * f).sum(axis=1) / np.maximum(sw, 1)
    f = (f - fm[:, None]) * w
    fnorm = np.sqrt((f**2).sum(axis=1))
    fx, fy = fx * w, fy * w
    jac = np.stack([fx, fx * xi, fx * eta, fy, fy * xi, fy * eta], axis=2)
    if gradient == "spline":
        sx, sy = fx, fy
    else:
        sx, sy = sx * w, sy * w
    jac_s = np.stack([sx, sx * xi, sx * eta, sy, sy * xi, sy * eta], axis=2)
    # the test functions (jac) fix the estimate, jac^T r = 0; the sensitivity of the
    # interpolant (jac_s) gives the Gauss-Newton matrix, so that the iterations converge
    # quadratically whatever the test functions
    hess = np.einsum("nki,nkj->nij", jac, jac_s)
    hsym = np.einsum("nki,nkj->nij", jac, jac)
    # Pseudo-inverse in parameters scaled to pixels at the subset edge
    # (u, r u_x, r u_y, v, r v_x, r v_y): the rotation of a round dot is unobservable
    # (a null direction of H), and an ordinary inverse lets it drift without end.
    rad = np.sqrt(np.max(np.where(w > 0, xi**2 + eta**2, 0.0), axis=1))
    rad = np.maximum(rad, 1.0)
    scale = np.ones((n, 6))
    scale[:, [1, 2, 4, 5]] = rad[:, None]
    hs = hsym / (scale[:, :, None] * scale[:, None, :])
    evals, basis = np.linalg.eigh(hs)
    top = evals[:, -1:]
    kept = evals > _RANK_TOL * top
    # translation must be fully determined: its block of the scaled H well conditioned
    ht = hs[:, [0, 3]][:, :, [0, 3]]
    tdet = ht[:, 0, 0] * ht[:, 1, 1] - ht[:, 0, 1] ** 2
    status = np.full(n, OK, np.int8)
    flat = (gmax <= 1e-12) | (fnorm <= 1e-9) | ~(tdet > (_RANK_TOL * top[:, 0]) ** 2)
    status[flat] = FLAT
    center = np.asarray(origin, dtype=np.int64) + c0
    return IcgnReference(
        center,
        xi,
        eta,
        w,
        f,
        fnorm,
        jac,
        hess,
        jac.sum(1),
        np.einsum("nk,nkj->nj", f, jac),
        scale,
        basis,
        kept,
        (fx**2).sum(1),
        (fy**2).sum(1),
        status,
        np.stack([sx, sy], axis=2),
        jac_s.sum(1),
    )


def _solve_truncated(hess, b, scale, basis, keep):
    """``-> x`` with ``hess x = b`` solved in the well-determined subspace only.

    ``(n, 6, 6), (n, 6), (n, 6), (n, 6, 6), (n, 6) -> (n, 6)``. In parameters scaled to
    pixels at the subset edge, the system is projected on the eigenvectors of the
    reference Hessian that the data determine (``keep``); the other directions (the
    rotation of a round dot, whose eigenvalue is noise) get no step, so they cannot
    drift. The subspace is fixed per target, so it cannot flip between iterations.
    """
    ss = scale[:, :, None] * scale[:, None, :]
    hr = np.einsum("nki,nkl,nlj->nij", basis, hess / ss, basis)
    br = np.einsum("nki,nk->ni", basis, b / scale)
    drop = ~keep
    hr = np.where(drop[:, :, None] | drop[:, None, :], 0.0, hr)
    hr[drop[:, :, None] & np.eye(6, dtype=bool)[None]] = 1.0
    br = np.where(drop, 0.0, br)
    y = np.linalg.solve(hr, br[..., None])[..., 0]
    return np.einsum("nij,nj->ni", basis, y) / scale


def _warp_matrix(p: np.ndarray) -> np.ndarray:
    """``(n, 6) -> (n, 3, 3)`` homogeneous affine warp in (col, row) order."""
    n = len(p)
    m = np.zeros((n, 3, 3))
    m[:, 0, 0] = 1 + p[:, 1]
    m[:, 0, 1] = p[:, 2]
    m[:, 0, 2] = p[:, 0]
    m[:, 1, 0] = p[:, 4]
    m[:, 1, 1] = 1 + p[:, 5]
    m[:, 1, 2] = p[:, 3]
    m[:, 2, 2] = 1
    return m


def _warp_params(m: np.ndarray) -> np.ndarray:
    return np.stack(
        [m[:, 0, 2], m[:, 0, 0] - 1, m[:, 0, 1], m[:, 1, 2], m[:, 1, 0], m[:, 1, 1] - 1], axis=1
    )


def icgn(
    ref: IcgnReference,
    coeffs: np.ndarray,
    origin: np.ndarray,
    p0: np.ndarray,
    *,
    order: int = 5,
    max_iter: int = 20,
    tol: float = 1e-4,
    active: np.ndarray | None = None,
    backend: str = "auto",
):
    """Inverse compositional Gauss-Newton, first-order shape function, ZNSSD.

    Parameters
    ----------
    ref : IcgnReference
        Reference subsets from :func:`icgn_reference` (n targets).
    coeffs : (n, h, w) array
        B-spline coefficients of the current windows (:func:`prefilter_windows`).
    origin : (n, 2) int
        Origins ``(row, col)`` of the current windows in the current image.
    p0 : (n, 6) array
        Start warp ``(u, u_x, u_y, v, v_x, v_y)``: subset point ``(xi, eta)`` maps to
        column ``center_col + xi + u + u_x xi + u_y eta`` and row
        ``center_row + eta + v + v_x xi + v_y eta`` of the current image.
    order : {3, 5}
        B-spline order of ``coeffs``.
    max_iter : int
        Iteration limit.
    tol : float
        Convergence when the update moves every subset point by less than ``tol``
        pixels, ``sqrt(du^2 + dv^2 + r^2 (du_x^2 + du_y^2 + dv_x^2 + dv_y^2)) < tol``
        with ``r`` the largest point offset.
    active : (n,) bool, optional
        Targets to solve; the others are returned with status ``not_converged``.
    backend : {"auto", "numba", "numpy"}
        ``"auto"``: the compiled kernel when numba is installed, else NumPy/SciPy
        (batched over targets, ``map_coordinates(prefilter=False)``); both give the
        same result to round-off.

    Returns
    -------
    p : (n, 6) float64
        Converged warp; NaN where the status is not ``ok``.
    zncc : (n,) float64
        ZNCC between the reference subset and the warped current subset.
    status : (n,) int8
        ``ok``, ``not_converged``, ``out_of_window`` (a warped point left the window)
        or ``flat`` (singular Hessian).
    n_iter : (n,) int
        Iterations used.

    Notes
    -----
    Pan, Li & Tong (2013), "Fast, robust and accurate digital image correlation
    calculation without redundant computations", Exp. Mech. 53: the reference
    steepest-descent images and Hessian are computed once (:func:`icgn_reference`);
    each iteration interpolates the current image at the warped points
    (``map_coordinates(prefilter=False)`` on per-window B-spline coefficients stacked
    into one 2D array, or the compiled kernel), and solves the ZNSSD problem
    ``min ||f + J dp - a g - b||`` jointly for the warp increment ``dp`` and an
    intensity gain/offset ``(a, b)``, the latter eliminated exactly (Schur
    complement: ``H' = H - J^T G (G^T G)^-1 G^T J_s`` with ``G = [g, 1]``; this is the
    ZNSSD minimum, without the slow alternation between normalisation and warp that
    the usual fixed ``||f|| / ||g||`` factor causes on the thin edge band of a dot).
    Directions that the reference does not determine (the rotation of a round dot)
    get no step. The warp is composed ``W(p) <- W(p) o W(dp)^-1``. All the targets
    iterate together (a batched Gauss-Newton); converged targets drop out.

    The estimate solves ``J^T r = 0`` with ``J`` the reference's steepest-descent
    images (``ref.jac``, from its central differences by default); the Gauss-Newton
    matrix is ``J^T J_s`` with ``J_s`` the interpolant's own sensitivity to the warp
    (``ref.sgrad``), so the iterations converge quadratically to that estimate.
    """
    n, h, w = coeffs.shape
    p = np.array(p0, dtype=np.float64).reshape(n, 6)
    status = np.full(n, NOT_CONVERGED, np.int8)
    zncc = np.full(n, np.nan)
    n_iter = np.zeros(n, np.int64)
    todo = ref.status == OK
    if active is not None:
        todo &= np.asarray(active, bool)
    status[ref.status != OK] = ref.status[ref.status != OK]
    flat2d = coeffs.reshape(n * h, w)
    lo, hi_r, hi_c = order // 2, h - 1 - (order // 2 + 1), w - 1 - (order // 2 + 1)
    rel = ref.center - np.asarray(origin, dtype=np.int64)  # subset centre in window
    if _use_numba(backend):
        f64 = np.ascontiguousarray
        loop = _kernels()[1]
        loop(
            f64(coeffs, dtype=np.float64),
            *_kernel_ref_args(ref, rel, p, todo, order, max_iter, tol, status, zncc, n_iter),
        )
        p[status != OK] = np.nan
        zncc[status != OK] = np.nan
        return p, zncc, status, n_iter
    rad = np.maximum(
        np.sqrt(np.max(np.where(ref.weight > 0, ref.xi**2 + ref.eta**2, 0), axis=1)), 1
    )
    idx = np.flatnonzero(todo)
    for it in range(max_iter):
        if idx.size == 0:
            break
        pa = p[idx]
        xi, eta, wt = ref.xi[idx], ref.eta[idx], ref.weight[idx]
        col = rel[idx, 1, None] + xi + pa[:, 0, None] + pa[:, 1, None] * xi + pa[:, 2, None] * eta
        row = rel[idx, 0, None] + eta + pa[:, 3, None] + pa[:, 4, None] * xi + pa[:, 5, None] * eta
        used = wt > 0
        bad = (((row < lo) | (row > hi_r) | (col < lo) | (col > hi_c)) & used).any(
            axis=1
        ) | ~np.isfinite(pa).all(axis=1)
        if bad.any():
            status[idx[bad]] = OUT_OF_WINDOW
            keep = ~bad
            idx, pa, xi, eta, wt = idx[keep], pa[keep], xi[keep], eta[keep], wt[keep]
            row, col = row[keep], col[keep]
            if idx.size == 0:
                break
        rows = row + (idx * h)[:, None]
        g = ndi.map_coordinates(
            flat2d, [rows.ravel(), col.ravel()], order=order, prefilter=False, mode="nearest"
        ).reshape(row.shape)
        g = g * wt
        sw = wt.sum(axis=1)
        sg = g.sum(axis=1)
        sgg = (g * g).sum(axis=1)
        fz = ref.f[idx]
        gnorm = np.sqrt(np.maximum(sgg - sg**2 / sw, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            zncc[idx] = (fz * g).sum(axis=1) / (ref.fnorm[idx] * gnorm)
        # joint Gauss-Newton on the warp and an intensity gain/offset (g -> a g + b),
        # the gain/offset eliminated exactly (Schur complement): the ZNSSD minimum,
        # without the slow alternation between normalisation and warp.
        jg = np.stack([np.einsum("nk,nkj->nj", g, ref.jac[idx]), ref.jsum[idx]], axis=2)
        gtg = np.stack([np.stack([sgg, sg], 1), np.stack([sg, sw], 1)], 1)
        gtf = np.stack([(fz * g).sum(axis=1), fz.sum(axis=1)], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            det = gtg[:, 0, 0] * gtg[:, 1, 1] - gtg[:, 0, 1] ** 2
            ginv = (
                np.stack([np.stack([sw, -sg], 1), np.stack([-sg, sgg], 1)], 1) / det[:, None, None]
            )
        gs = g[..., None] * ref.sgrad[idx]  # (m, K, 2)
        gjs = np.concatenate(
            [gs[..., :1], gs[..., :1] * xi[..., None], gs[..., :1] * eta[..., None]], axis=2
        ).sum(1)
        gjt = np.concatenate(
            [gs[..., 1:], gs[..., 1:] * xi[..., None], gs[..., 1:] * eta[..., None]], axis=2
        ).sum(1)
        js = np.stack([np.concatenate([gjs, gjt], axis=1), ref.jsum_s[idx]], axis=2)
        hp = ref.hess[idx] - np.einsum("nia,nab,njb->nij", jg, ginv, js)
        bp = ref.jf[idx] - np.einsum("nia,nab,nb->ni", jg, ginv, gtf)
        dp = -_solve_truncated(hp, bp, ref.scale[idx], ref.basis[idx], ref.keep[idx])
        m = _warp_matrix(pa) @ np.linalg.inv(_warp_matrix(dp))
        p[idx] = _warp_params(m)
        n_iter[idx] = it + 1
        r = rad[idx]
        step = np.sqrt(
            dp[:, 0] ** 2 + dp[:, 3] ** 2 + r**2 * (dp[:, [1, 2, 4, 5]] ** 2).sum(axis=1)
        )
        done = step < tol
        dead = ~np.isfinite(step) | ~(gnorm > 1e-9)
        status[idx[done]] = OK
        status[idx[dead]] = FLAT
        idx = idx[~(done | dead)]
    p[status != OK] = np.nan
    zncc[status != OK] = np.nan
    return p, zncc, status, n_iter


def _kernel_ref_args(ref, rel, p, todo, order, max_iter, tol, status, zncc, n_iter):
    """The arguments of the compiled IC-GN kernels after the image data."""
    f64 = np.ascontiguousarray
    return (
        f64(rel, dtype=np.float64),
        f64(ref.xi),
        f64(ref.eta),
        f64(ref.weight),
        f64(ref.f),
        f64(ref.fnorm),
        f64(ref.jac),
        f64(ref.hess),
        f64(ref.jsum),
        f64(ref.jf),
        f64(ref.sgrad),
        f64(ref.jsum_s),
        f64(ref.scale),
        f64(ref.basis),
        f64(ref.keep),
        p,
        f64(todo),
        int(order),
        int(max_iter),
        float(tol),
        status,
        zncc,
        n_iter,
    )


def window_origins(shape, centers: np.ndarray, half: int):
    """Origins of the windows :func:`extract_windows` would cut, without cutting them.

    ``(n, 2) int -> origin (n, 2) int, inside (n,) bool``, as :func:`extract_windows`.
    """
    h, w = shape
    side = 2 * half + 1
    if side > h or side > w:
        raise ValueError(f"window side {side} is larger than the image {tuple(shape)}")
    centers = np.asarray(centers, dtype=np.int64).reshape(-1, 2)
    origin = centers - half
    inside = (
        (origin[:, 0] >= 0)
        & (origin[:, 1] >= 0)
        & (origin[:, 0] + side <= h)
        & (origin[:, 1] + side <= w)
    )
    origin = np.stack(
        [np.clip(origin[:, 0], 0, h - side), np.clip(origin[:, 1], 0, w - side)], axis=1
    )
    return origin, inside


def window_stats(image: np.ndarray, origin: np.ndarray, half: int, *, backend: str = "auto"):
    """Smallest, largest and mean value of each window, without a stack of windows.

    ``image (H, W), origin (n, 2) int -> lo (n,), hi (n,), mean (n,)`` float64 over the
    windows of side ``2 half + 1`` at ``origin`` (:func:`window_origins`).
    """
    side = 2 * int(half) + 1
    origin = np.asarray(origin, dtype=np.int64).reshape(-1, 2)
    if not _use_numba(backend):
        win = sliding_window_view(image, (side, side))[origin[:, 0], origin[:, 1]]
        win = win.astype(np.float64)
        return win.min((1, 2)), win.max((1, 2)), win.mean((1, 2))
    img = image if image.flags.c_contiguous else np.ascontiguousarray(image)
    return _kernels()[3](img, origin, side)


def icgn_image(
    ref: IcgnReference,
    image: np.ndarray,
    origin: np.ndarray,
    half: int,
    p0: np.ndarray,
    *,
    order: int = 5,
    max_iter: int = 20,
    tol: float = 1e-4,
    active: np.ndarray | None = None,
    backend: str = "auto",
):
    """:func:`icgn` on windows of side ``2 half + 1`` cut from ``image`` at ``origin``.

    The same as ``icgn(ref, prefilter_windows(windows, order), origin, p0, ...)`` with
    ``windows`` the image's pixels at ``origin`` (:func:`window_origins`), but with the
    compiled kernels each target's window is cut, prefiltered and correlated in one
    pass while it is in cache: no ``(n, side, side)`` stacks of windows and
    coefficients are made. ``image (H, W)`` of any real dtype (8-bit frames are read
    as they are).

    Returns
    -------
    p, zncc, status, n_iter
        As :func:`icgn`.
    stats : tuple of three (n,) float64
        Smallest, largest and mean value of each window (:func:`window_stats`), for
        every target, active or not.
    """
    side = 2 * int(half) + 1
    origin = np.asarray(origin, dtype=np.int64).reshape(-1, 2)
    if not _use_numba(backend):
        view = sliding_window_view(image, (side, side))
        win = view[origin[:, 0], origin[:, 1]].astype(np.float64)
        coeffs = prefilter_windows(win, order, backend="numpy")
        out = icgn(
            ref,
            coeffs,
            origin,
            p0,
            order=order,
            max_iter=max_iter,
            tol=tol,
            active=active,
            backend="numpy",
        )
        return (*out, (win.min((1, 2)), win.max((1, 2)), win.mean((1, 2))))
    p, status, zncc, n_iter, todo, rel = _icgn_setup(ref, origin, p0, active)
    img = image if image.flags.c_contiguous else np.ascontiguousarray(image)
    stats = np.empty((3, len(origin)))
    _kernels()[2](
        img,
        origin,
        side,
        _POLES[order],
        *_kernel_ref_args(ref, rel, p, todo, order, max_iter, tol, status, zncc, n_iter),
        stats[0],
        stats[1],
        stats[2],
    )
    p[status != OK] = np.nan
    zncc[status != OK] = np.nan
    return p, zncc, status, n_iter, tuple(stats)


def _icgn_setup(ref, origin, p0, active):
    n = len(ref.center)
    p = np.array(p0, dtype=np.float64).reshape(n, 6)
    status = np.full(n, NOT_CONVERGED, np.int8)
    zncc = np.full(n, np.nan)
    n_iter = np.zeros(n, np.int64)
    todo = ref.status == OK
    if active is not None:
        todo &= np.asarray(active, bool)
    status[ref.status != OK] = ref.status[ref.status != OK]
    rel = ref.center - np.asarray(origin, dtype=np.int64)
    return p, status, zncc, n_iter, todo, rel


def cramer_rao_bound(sum_grad2, sigma: float, *, images: int = 2):
    """Cramer-Rao bound on the standard deviation of a shift estimate (pixel).

    ``sigma_u >= sqrt(images) * sigma / sqrt(sum f_x^2)``; ``images=1`` for a known
    noise-free pattern, ``images=2`` for DIC between two noisy images of equal
    noise and equal ``sum f_x^2`` (two positions, each from one noisy image).
    """
    return np.sqrt(images) * sigma / np.sqrt(np.asarray(sum_grad2, dtype=np.float64))


# --- compiled kernels (numba, optional) --------------------------------------------------
#
# The same algorithms as the NumPy code above, fused per target so that the interpolation
# and the Gauss-Newton sums never materialise (n, K) temporaries. Used when numba is
# importable (``backend="auto"``); the NumPy path is the reference implementation and the
# tests check that both agree. For speed (benchmarks/tracking.py): the cubic B-spline is
# written out in the point loop (a helper taking arrays costs reference counting per
# call), indices are flat and unsigned (no negative-index wraparound), a target's
# window is cut from the frame, prefiltered and correlated in one pass while it is in
# cache (_nb_icgn_image), and the prefilter runs along both axes in place, without
# transposes.

try:  # pragma: no cover - exercised where numba is installed
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

_U1, _U2, _U3, _U4, _U5, _U6 = (np.uint64(k) for k in range(1, 7))

_POLES = {
    3: (np.sqrt(3.0) - 2.0,),
    5: (
        np.sqrt(135.0 / 2.0 - np.sqrt(17745.0 / 4.0)) + np.sqrt(105.0 / 4.0) - 6.5,
        np.sqrt(135.0 / 2.0 + np.sqrt(17745.0 / 4.0)) - np.sqrt(105.0 / 4.0) - 6.5,
    ),
}


if _numba is not None:  # pragma: no branch
    _njit = _numba.njit(cache=True, nogil=True)
    _njit_fast = _numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "arcp"})
    # small helpers inlined into the kernels at the numba IR level: a call that passes
    # arrays costs reference counting per call, far more than the helper's arithmetic
    _njit_inline = _numba.njit(
        cache=True, nogil=True, inline="always", fastmath={"reassoc", "contract", "arcp"}
    )
else:  # pragma: no cover

    def _njit(func):
        return func

    _njit_fast = _njit
    _njit_inline = _njit


@_njit_fast
def _nb_gain(poles):
    lam = 1.0
    for z in poles:
        lam *= (1.0 - z) * (1.0 - 1.0 / z)
    return lam


@_njit_fast
def _nb_iir_flat(c, n, m, poles, s):
    # the recursive B-spline prefilter (Unser's causal/anticausal pair per pole, mirror
    # boundaries) along axis 0 of a flat (n * m) C-order array, vectorised over axis 1,
    # without the gain (the caller applies it): unsigned flat indices, unit-stride inner
    # loops; s (m,) is scratch
    if n == 1:
        return
    um = np.uint64(m)
    for z in poles:
        horizon = min(n, int(np.ceil(np.log(1e-15) / np.log(abs(z)))) + 1)
        if horizon < n:
            for q in range(um):
                s[q] = c[q]
            zk = z
            for k in range(1, horizon):
                b = np.uint64(k) * um
                for q in range(um):
                    s[q] += zk * c[b + q]
                zk *= z
        else:  # exact mirror-boundary sum for short lines
            iz = 1.0 / z
            zn = z ** (n - 1)
            last = np.uint64(n - 1) * um
            for q in range(um):
                s[q] = c[q] + zn * c[last + q]
            zk = z
            z2n = zn * zn * iz
            for k in range(1, n - 1):
                b = np.uint64(k) * um
                for q in range(um):
                    s[q] += (zk + z2n) * c[b + q]
                zk *= z
                z2n *= iz
            d = 1.0 - z ** (2 * n - 2)
            for q in range(um):
                s[q] /= d
        for q in range(um):
            c[q] = s[q]
        for k in range(1, n):
            b = np.uint64(k) * um
            bp = b - um
            for q in range(um):
                c[b + q] += z * c[bp + q]
        g = z / (z * z - 1.0)
        last = np.uint64(n - 1) * um
        prev = last - um
        for q in range(um):
            c[last + q] = g * (c[last + q] + z * c[prev + q])
        for k in range(n - 2, -1, -1):
            b = np.uint64(k) * um
            bn = b + um
            for q in range(um):
                c[b + q] = z * (c[bn + q] - c[b + q])


@_njit_fast
def _nb_iir_axis1(c, n, m, poles, s):
    # _nb_iir_flat along axis 1 of the flat (n * m) array: the same operations, in
    # place, the loops over the n lines innermost (independent recursions: no transpose)
    if m == 1:
        return
    un = np.uint64(n)
    um = np.uint64(m)
    for z in poles:
        horizon = min(m, int(np.ceil(np.log(1e-15) / np.log(abs(z)))) + 1)
        if horizon < m:
            for r in range(un):
                s[r] = c[r * um]
            zk = z
            for k in range(1, horizon):
                uk = np.uint64(k)
                for r in range(un):
                    s[r] += zk * c[r * um + uk]
                zk *= z
        else:  # exact mirror-boundary sum for short lines
            iz = 1.0 / z
            zn = z ** (m - 1)
            last = um - _U1
            for r in range(un):
                s[r] = c[r * um] + zn * c[r * um + last]
            zk = z
            z2n = zn * zn * iz
            for k in range(1, m - 1):
                uk = np.uint64(k)
                for r in range(un):
                    s[r] += (zk + z2n) * c[r * um + uk]
                zk *= z
                z2n *= iz
            d = 1.0 - z ** (2 * m - 2)
            for r in range(un):
                s[r] /= d
        for r in range(un):
            c[r * um] = s[r]
        for k in range(1, m):
            uk = np.uint64(k)
            for r in range(un):
                c[r * um + uk] += z * c[r * um + uk - _U1]
        g = z / (z * z - 1.0)
        last = um - _U1
        for r in range(un):
            c[r * um + last] = g * (c[r * um + last] + z * c[r * um + last - _U1])
        for k in range(m - 2, -1, -1):
            uk = np.uint64(k)
            for r in range(un):
                c[r * um + uk] = z * (c[r * um + uk + _U1] - c[r * um + uk])


@_njit_fast
def _nb_cut_prefilter(image, r0, c0, h, w, poles, out, s):
    # B-spline coefficients (h, w) of image[r0 : r0 + h, c0 : c0 + w] into out (flat,
    # C order): cut with both gains, filter along the columns then along the rows, in
    # place; s (max(h, w)) is scratch
    lam = _nb_gain(poles)
    lam2 = lam * lam
    uw = np.uint64(w)
    lo = image[r0, c0]  # and the window's statistics, in the image's own dtype
    hi = lo
    tot = 0.0
    for r in range(h):
        line = image[r0 + r, c0 : c0 + w]
        b = np.uint64(r) * uw
        rt = 0.0
        for c in range(uw):
            v = line[c]
            lo = min(lo, v)
            hi = max(hi, v)
            rt += v
            out[b + c] = lam2 * v
        tot += rt
    _nb_iir_flat(out, h, w, poles, s)
    _nb_iir_axis1(out, h, w, poles, s)
    return float(lo), float(hi), tot / (h * w)


@_njit
def _nb_prefilter(win, poles):
    n, h, w = win.shape
    out = np.empty_like(win)
    s = np.empty(max(h, w))
    for i in range(n):
        _nb_cut_prefilter(win[i], 0, 0, h, w, poles, out[i].reshape(h * w), s)
    return out


@_njit_inline
def _nb_weights(t, order, wv):
    # B-spline weights at offsets -(order//2) .. order//2 + 1 for fraction t in [0, 1)
    if order == 3:
        s = 1.0 - t
        wv[0] = s * s * s / 6.0
        wv[1] = (4.0 - 6.0 * t * t + 3.0 * t * t * t) / 6.0
        wv[2] = (1.0 + 3.0 * t + 3.0 * t * t - 3.0 * t * t * t) / 6.0
        wv[3] = t * t * t / 6.0
    else:
        for j in range(6):
            x = abs(t - (j - 2))
            if x < 1.0:
                x2 = x * x
                wv[j] = (66.0 - 60.0 * x2 + 30.0 * x2 * x2 - 10.0 * x2 * x2 * x) / 120.0
            elif x < 2.0:
                x2 = x * x
                wv[j] = (
                    51.0
                    + 75.0 * x
                    - 210.0 * x2
                    + 150.0 * x2 * x
                    - 45.0 * x2 * x2
                    + 5.0 * x2 * x2 * x
                ) / 120.0
            elif x < 3.0:
                y = 3.0 - x
                wv[j] = y * y * y * y * y / 120.0
            else:
                wv[j] = 0.0


@_njit_inline
def _nb_quintic(t):
    # the six quintic B-spline weights at offsets -2 .. 3 for a fraction t in [0, 1):
    # the pieces of the kernel at |x| = 2 + t, 1 + t, t, 1 - t, 2 - t, 3 - t (Horner)
    s = 1.0 - t
    u = 1.0 + t
    v = 2.0 - t
    w1 = (51.0 + u * (75.0 + u * (-210.0 + u * (150.0 + u * (-45.0 + 5.0 * u))))) / 120.0
    w4 = (51.0 + v * (75.0 + v * (-210.0 + v * (150.0 + v * (-45.0 + 5.0 * v))))) / 120.0
    t2 = t * t
    s2 = s * s
    w2 = (66.0 + t2 * (-60.0 + t2 * (30.0 - 10.0 * t))) / 120.0
    w3 = (66.0 + s2 * (-60.0 + s2 * (30.0 - 10.0 * s))) / 120.0
    return s2 * s2 * s / 120.0, w1, w2, w3, w4, t2 * t2 * t / 120.0


@_njit_inline
def _nb_solve6(a, b, x):
    # x = a^-1 b for a (6, 6) system, Gaussian elimination with partial pivoting (a, b
    # are overwritten); no allocation, unlike np.linalg.solve
    for c in range(6):
        piv = c
        big = abs(a[c, c])
        for r in range(c + 1, 6):
            if abs(a[r, c]) > big:
                big = abs(a[r, c])
                piv = r
        if piv != c:
            for q in range(6):
                tmp = a[c, q]
                a[c, q] = a[piv, q]
                a[piv, q] = tmp
            tmp = b[c]
            b[c] = b[piv]
            b[piv] = tmp
        inv = 1.0 / a[c, c]
        for r in range(c + 1, 6):
            fac = a[r, c] * inv
            if fac != 0.0:
                for q in range(c + 1, 6):
                    a[r, q] -= fac * a[c, q]
                b[r] -= fac * b[c]
    for c in range(5, -1, -1):
        s = b[c]
        for q in range(c + 1, 6):
            s -= a[c, q] * x[q]
        x[c] = s / a[c, c]


@_njit_inline
def _nb_sample(cf, rr, cc, order, wr, wc):
    # value of the B-spline with coefficients cf (h, w) at (rr, cc), both >= order // 2
    # (any order; the cubic is written out in _nb_icgn_target)
    r0 = int(rr)  # rr, cc are positive here: truncation is the floor
    c0 = int(cc)
    half = order // 2
    ntap = order + 1
    _nb_weights(rr - r0, order, wr)
    _nb_weights(cc - c0, order, wc)
    g = 0.0
    rb = r0 - half
    cb = c0 - half
    for a in range(ntap):
        acc = 0.0
        for b in range(ntap):
            acc += wc[b] * cf[rb + a, cb + b]
        g += wr[a] * acc
    return g


@_njit_fast
def _nb_icgn_target(
    cf,
    i,
    rel,
    xi,
    eta,
    wt,
    f,
    fnorm,
    jac,
    hess,
    jsum,
    jf,
    sgrad,
    jsum_s,
    scale,
    basis,
    keep,
    p,
    order,
    max_iter,
    tol,
    status,
    zncc,
    n_iter,
    wr,
    wc,
    jg,
    jgs,
    hp,
    bp,
    bs,
    tm,
    hr,
    br,
    y,
    dp,
):
    # IC-GN of target i on its B-spline coefficients cf (h, w); scratch arrays given
    h, w = cf.shape
    kk = xi.shape[1]
    half = order // 2
    lo = float(half)
    hi_r = float(h - 1 - (half + 1))
    hi_c = float(w - 1 - (half + 1))
    # used points: their extent (a box whose warped corners bound every warped
    # point) and the last one (padding comes last)
    kend = 0
    x_lo = np.inf
    x_hi = -np.inf
    y_lo = np.inf
    y_hi = -np.inf
    r2max = 0.0
    n_used = 0
    for k in range(kk):
        if wt[i, k] != 0.0:
            kend = k + 1
            n_used += 1
            r2max = max(r2max, xi[i, k] ** 2 + eta[i, k] ** 2)
            x_lo = min(x_lo, xi[i, k])
            x_hi = max(x_hi, xi[i, k])
            y_lo = min(y_lo, eta[i, k])
            y_hi = max(y_hi, eta[i, k])
    sparse = n_used < kend  # unused points among the used ones (not from icgn_reference)
    for a in range(6):
        for b in range(6):
            bs[a, b] = basis[i, a, b] / scale[i, a]
    rad = max(np.sqrt(r2max), 1.0)  # as icgn's NumPy path
    cfl = cf.reshape(h * w)
    uw = np.uint64(w)
    xr_ = xi[i]
    er_ = eta[i]
    wr_ = wt[i]
    fr_ = f[i]
    jr_ = jac[i].reshape(kk * 6)
    sg_ = sgrad[i].reshape(kk * 2)
    for it in range(max_iter):
        m00 = 1.0 + p[i, 1]
        m01 = p[i, 2]
        m02 = p[i, 0]
        m10 = p[i, 4]
        m11 = 1.0 + p[i, 5]
        m12 = p[i, 3]
        c_rel = rel[i, 1] + m02
        r_rel = rel[i, 0] + m12
        outside = False
        box_in = kend > 0
        for q in range(4):
            x = x_lo if q < 2 else x_hi
            yv = y_lo if q % 2 == 0 else y_hi
            cc = c_rel + m00 * x + m01 * yv
            rr = r_rel + m10 * x + m11 * yv
            if not (rr >= lo and rr <= hi_r and cc >= lo and cc <= hi_c):
                box_in = False
        if not box_in:  # some corner is out: test the points themselves
            for k in range(kend):
                if wt[i, k] == 0.0:
                    continue
                x = xi[i, k]
                yv = eta[i, k]
                cc = c_rel + m00 * x + m01 * yv
                rr = r_rel + m10 * x + m11 * yv
                if not (rr >= lo and rr <= hi_r and cc >= lo and cc <= hi_c):
                    outside = True
                    break
        n_iter[i] = it + 1
        if outside or not np.isfinite(m02 + m12):
            status[i] = OUT_OF_WINDOW
            return
        sw = 0.0
        sg = 0.0
        sgg = 0.0
        sfg = 0.0
        sf = 0.0
        j0 = 0.0
        j1 = 0.0
        j2 = 0.0
        j3 = 0.0
        j4 = 0.0
        j5 = 0.0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        s5 = 0.0
        if order == 3:  # written out: the cubic B-spline is the default
            # flat, unsigned indices: no negative-index wraparound in the hot loop
            for k in range(kend):
                wk = wr_[k]
                if sparse and wk == 0.0:
                    continue
                x = xr_[k]
                yv = er_[k]
                rr = r_rel + m10 * x + m11 * yv
                cc = c_rel + m00 * x + m01 * yv
                r0 = np.uint64(rr)  # rr, cc >= 1 here: truncation is the floor
                c0 = np.uint64(cc)
                t = rr - np.float64(r0)
                s = 1.0 - t
                t2 = t * t
                t3 = t2 * t
                r_0 = s * s * s / 6.0
                r_1 = (4.0 - 6.0 * t2 + 3.0 * t3) / 6.0
                r_2 = (1.0 + 3.0 * t + 3.0 * t2 - 3.0 * t3) / 6.0
                r_3 = t3 / 6.0
                t = cc - np.float64(c0)
                s = 1.0 - t
                t2 = t * t
                t3 = t2 * t
                c_0 = s * s * s / 6.0
                c_1 = (4.0 - 6.0 * t2 + 3.0 * t3) / 6.0
                c_2 = (1.0 + 3.0 * t + 3.0 * t2 - 3.0 * t3) / 6.0
                c_3 = t3 / 6.0
                q = (r0 - _U1) * uw + c0 - _U1
                a0 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
                q += uw
                a1 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
                q += uw
                a2 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
                q += uw
                a3 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
                g = wk * (r_0 * a0 + r_1 * a1 + r_2 * a2 + r_3 * a3)
                fk = fr_[k]
                sw += wk
                sg += g
                sgg += g * g
                sfg += fk * g
                sf += fk
                q = np.uint64(k) * _U6
                j0 += g * jr_[q]
                j1 += g * jr_[q + _U1]
                j2 += g * jr_[q + _U2]
                j3 += g * jr_[q + _U3]
                j4 += g * jr_[q + _U4]
                j5 += g * jr_[q + _U5]
                q = np.uint64(k) * _U2
                gx = g * sg_[q]
                gy = g * sg_[q + _U1]
                s0 += gx
                s1 += gx * x
                s2 += gx * yv
                s3 += gy
                s4 += gy * x
                s5 += gy * yv
        elif order == 5:  # written out too: flat unsigned indices, branch-free weights
            for k in range(kend):
                wk = wr_[k]
                if sparse and wk == 0.0:
                    continue
                x = xr_[k]
                yv = er_[k]
                rr = r_rel + m10 * x + m11 * yv
                cc = c_rel + m00 * x + m01 * yv
                r0 = np.uint64(rr)  # rr, cc >= 2 here: truncation is the floor
                c0 = np.uint64(cc)
                t = rr - np.float64(r0)
                r_0, r_1, r_2, r_3, r_4, r_5 = _nb_quintic(t)
                t = cc - np.float64(c0)
                c_0, c_1, c_2, c_3, c_4, c_5 = _nb_quintic(t)
                q = (r0 - _U2) * uw + c0 - _U2
                g = 0.0
                for rw in (r_0, r_1, r_2, r_3, r_4, r_5):
                    g += rw * (
                        c_0 * cfl[q]
                        + c_1 * cfl[q + _U1]
                        + c_2 * cfl[q + _U2]
                        + c_3 * cfl[q + _U3]
                        + c_4 * cfl[q + _U4]
                        + c_5 * cfl[q + _U5]
                    )
                    q += uw
                g *= wk
                fk = fr_[k]
                sw += wk
                sg += g
                sgg += g * g
                sfg += fk * g
                sf += fk
                q = np.uint64(k) * _U6
                j0 += g * jr_[q]
                j1 += g * jr_[q + _U1]
                j2 += g * jr_[q + _U2]
                j3 += g * jr_[q + _U3]
                j4 += g * jr_[q + _U4]
                j5 += g * jr_[q + _U5]
                q = np.uint64(k) * _U2
                gx = g * sg_[q]
                gy = g * sg_[q + _U1]
                s0 += gx
                s1 += gx * x
                s2 += gx * yv
                s3 += gy
                s4 += gy * x
                s5 += gy * yv
        else:
            for k in range(kend):
                wk = wt[i, k]
                if wk == 0.0:
                    continue
                x = xi[i, k]
                yv = eta[i, k]
                g = wk * _nb_sample(
                    cf, r_rel + m10 * x + m11 * yv, c_rel + m00 * x + m01 * yv, order, wr, wc
                )
                fk = f[i, k]
                sw += wk
                sg += g
                sgg += g * g
                sfg += fk * g
                sf += fk
                j0 += g * jac[i, k, 0]
                j1 += g * jac[i, k, 1]
                j2 += g * jac[i, k, 2]
                j3 += g * jac[i, k, 3]
                j4 += g * jac[i, k, 4]
                j5 += g * jac[i, k, 5]
                gx = g * sgrad[i, k, 0]
                gy = g * sgrad[i, k, 1]
                s0 += gx
                s1 += gx * x
                s2 += gx * yv
                s3 += gy
                s4 += gy * x
                s5 += gy * yv
        jg[0] = j0
        jg[1] = j1
        jg[2] = j2
        jg[3] = j3
        jg[4] = j4
        jg[5] = j5
        jgs[0] = s0
        jgs[1] = s1
        jgs[2] = s2
        jgs[3] = s3
        jgs[4] = s4
        jgs[5] = s5
        gn2 = sgg - sg * sg / sw
        if not gn2 > 1e-18:
            status[i] = FLAT
            return
        zncc[i] = sfg / (fnorm[i] * np.sqrt(gn2))
        det = sgg * sw - sg * sg
        i00 = sw / det
        i01 = -sg / det
        i11 = sgg / det
        for a in range(6):
            ga = jg[a]
            sa = jsum[i, a]
            ta = i00 * ga + i01 * sa
            ua = i01 * ga + i11 * sa
            for b in range(6):
                hp[a, b] = hess[i, a, b] - (ta * jgs[b] + ua * jsum_s[i, b])
            bp[a] = jf[i, a] - (ta * sfg + ua * sf)
        # truncated solve in the scaled eigenbasis of the reference Hessian:
        # hr = Bs^T hp Bs, br = Bs^T bp with Bs = diag(1 / scale) basis
        for a in range(6):
            for b in range(6):
                s = 0.0
                for c in range(6):
                    s += hp[a, c] * bs[c, b]
                tm[a, b] = s
        for a in range(6):
            for b in range(6):
                s = 0.0
                for c in range(6):
                    s += bs[c, a] * tm[c, b]
                hr[a, b] = s
            s = 0.0
            for c in range(6):
                s += bs[c, a] * bp[c]
            br[a] = s
        for a in range(6):
            if not keep[i, a]:
                for b in range(6):
                    hr[a, b] = 0.0
                    hr[b, a] = 0.0
                hr[a, a] = 1.0
                br[a] = 0.0
        _nb_solve6(hr, br, y)
        for a in range(6):
            s = 0.0
            for b in range(6):
                s += basis[i, a, b] * y[b]
            dp[a] = -s / scale[i, a]
        # W(p) <- W(p) o W(dp)^-1
        d00 = 1.0 + dp[1]
        d01 = dp[2]
        d02 = dp[0]
        d10 = dp[4]
        d11 = 1.0 + dp[5]
        d12 = dp[3]
        dd = d00 * d11 - d01 * d10
        e00 = d11 / dd
        e01 = -d01 / dd
        e10 = -d10 / dd
        e11 = d00 / dd
        e02 = -(e00 * d02 + e01 * d12)
        e12 = -(e10 * d02 + e11 * d12)
        n00 = m00 * e00 + m01 * e10
        n01 = m00 * e01 + m01 * e11
        n02 = m00 * e02 + m01 * e12 + m02
        n10 = m10 * e00 + m11 * e10
        n11 = m10 * e01 + m11 * e11
        n12 = m10 * e02 + m11 * e12 + m12
        p[i, 0] = n02
        p[i, 1] = n00 - 1.0
        p[i, 2] = n01
        p[i, 3] = n12
        p[i, 4] = n10
        p[i, 5] = n11 - 1.0
        r2 = rad * rad
        step = dp[0] * dp[0] + dp[3] * dp[3]
        step += r2 * (dp[1] * dp[1] + dp[2] * dp[2] + dp[4] * dp[4] + dp[5] * dp[5])
        if not np.isfinite(step):
            status[i] = FLAT
            return
        if np.sqrt(step) < tol:
            status[i] = OK
            return


@_njit_fast
def _nb_icgn_loop(
    coeffs,
    rel,
    xi,
    eta,
    wt,
    f,
    fnorm,
    jac,
    hess,
    jsum,
    jf,
    sgrad,
    jsum_s,
    scale,
    basis,
    keep,
    p,
    todo,
    order,
    max_iter,
    tol,
    status,
    zncc,
    n_iter,
):
    n = coeffs.shape[0]
    wr = np.empty(order + 1)
    wc = np.empty(order + 1)
    jg = np.empty(6)
    jgs = np.empty(6)
    hp = np.empty((6, 6))
    bp = np.empty(6)
    bs = np.empty((6, 6))
    tm = np.empty((6, 6))
    hr = np.empty((6, 6))
    br = np.empty(6)
    y = np.empty(6)
    dp = np.empty(6)
    for i in range(n):
        if todo[i]:
            _nb_icgn_target(
                coeffs[i],
                i,
                rel,
                xi,
                eta,
                wt,
                f,
                fnorm,
                jac,
                hess,
                jsum,
                jf,
                sgrad,
                jsum_s,
                scale,
                basis,
                keep,
                p,
                order,
                max_iter,
                tol,
                status,
                zncc,
                n_iter,
                wr,
                wc,
                jg,
                jgs,
                hp,
                bp,
                bs,
                tm,
                hr,
                br,
                y,
                dp,
            )


@_njit_fast
def _nb_icgn_image(
    image,
    origin,
    side,
    poles,
    rel,
    xi,
    eta,
    wt,
    f,
    fnorm,
    jac,
    hess,
    jsum,
    jf,
    sgrad,
    jsum_s,
    scale,
    basis,
    keep,
    p,
    todo,
    order,
    max_iter,
    tol,
    status,
    zncc,
    n_iter,
    wlo,
    whi,
    wmean,
):
    # cut each target's window from the image, prefilter it (as _nb_prefilter) and run
    # IC-GN on it while it is in cache: no (n, side, side) coefficient stack
    n = origin.shape[0]
    wr = np.empty(order + 1)
    wc = np.empty(order + 1)
    jg = np.empty(6)
    jgs = np.empty(6)
    hp = np.empty((6, 6))
    bp = np.empty(6)
    bs = np.empty((6, 6))
    tm = np.empty((6, 6))
    hr = np.empty((6, 6))
    br = np.empty(6)
    y = np.empty(6)
    dp = np.empty(6)
    cf = np.empty((side, side))
    cfl = cf.reshape(side * side)
    sc = np.empty(side)
    for i in range(n):
        r0 = origin[i, 0]
        c0 = origin[i, 1]
        if not todo[i]:  # only the window statistics
            lo = image[r0, c0]
            hi = lo
            tot = 0.0
            for r in range(side):
                line = image[r0 + r, c0 : c0 + side]
                rt = 0.0
                for v in line:
                    lo = min(lo, v)
                    hi = max(hi, v)
                    rt += v
                tot += rt
            wlo[i] = lo
            whi[i] = hi
            wmean[i] = tot / (side * side)
        else:
            wlo[i], whi[i], wmean[i] = _nb_cut_prefilter(image, r0, c0, side, side, poles, cfl, sc)
            _nb_icgn_target(
                cf,
                i,
                rel,
                xi,
                eta,
                wt,
                f,
                fnorm,
                jac,
                hess,
                jsum,
                jf,
                sgrad,
                jsum_s,
                scale,
                basis,
                keep,
                p,
                order,
                max_iter,
                tol,
                status,
                zncc,
                n_iter,
                wr,
                wc,
                jg,
                jgs,
                hp,
                bp,
                bs,
                tm,
                hr,
                br,
                y,
                dp,
            )


@_njit_fast
def _nb_window_stats(image, origin, side):
    n = origin.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    mean = np.empty(n)
    for i in range(n):
        r0 = origin[i, 0]
        c0 = origin[i, 1]
        a = image[r0, c0]  # in the image's own dtype: 8-bit compares vectorise
        b = a
        tot = 0.0
        for r in range(side):
            line = image[r0 + r, c0 : c0 + side]
            rt = 0.0
            for v in line:
                a = min(a, v)
                b = max(b, v)
                rt += v
            tot += rt
        lo[i] = a
        hi[i] = b
        mean[i] = tot / (side * side)
    return lo, hi, mean


def _kernels():
    return _nb_prefilter, _nb_icgn_loop, _nb_icgn_image, _nb_window_stats


def _use_numba(backend: str) -> bool:
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be one of ['auto', 'numba', 'numpy']; got {backend!r}")
    if backend == "numba" and _numba is None:
        raise ImportError("backend='numba' needs numba: pip install numba")
    return backend != "numpy" and _numba is not None


def has_compiled_kernels() -> bool:
    """True when numba is importable and the compiled IC-GN kernels are used."""
    return _numba is not None
