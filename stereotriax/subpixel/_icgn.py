"""IC-GN: inverse compositional Gauss-Newton on B-spline interpolants of the windows."""

from __future__ import annotations

import inspect
from typing import NamedTuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage as ndi

from stereotriax.subpixel._kernels import (
    _POLES,
    KernelOut,
    _compiled,
    _use_numba,
    kernel_ref,
)
from stereotriax.subpixel._spline import _spline_gradients, prefilter_windows
from stereotriax.subpixel._status import FLAT, NOT_CONVERGED, OK, OUT_OF_WINDOW

#: relative eigenvalue below which a warp direction is treated as unobservable
_RANK_TOL = 5e-2
_NOISE_K = 4.0  # (2x the median gradient magnitude)^2
_BAND = 3  # pixels kept beyond the strong-gradient band (30 % of the largest)
_NEAR = 3.0  # px: pieces of the central dot's edge lie this close to its nearest piece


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
        the flat majority of a dot's subset), within 3 px of the edge of the dot at
        the subset's centre; the rest (flat interior and background) carries no
        information on position (it adds nothing to ``sum f_x^2``), slows the
        convergence with noise and is dropped, and so is any neighbouring dot's edge
        (a subset that cuts one brings a phase-locked bias).
    pixels : {"edge", "all"}
        ``"edge"`` (default): only the pixels ``edge_fraction`` selects; ``"all"``:
        every pixel of the subset (a plain full-subset IC-GN). Measured on real
        photographs resampled to dots 5 to 40 px across
        (``benchmarks/subpixel_real.py``), the two agree where the subset holds the
        dot alone, ``"all"`` slower; where it cuts neighbouring dots (5 px dots 12 px
        apart) ``"all"`` is biased by up to 0.009 px and ``"edge"`` by 0.0017 px.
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
    if pixels == "edge":
        keep = _edge_pixels(g2, gmax, radius, edge_fraction)
    else:
        keep = np.ones(g2.shape, bool)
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


def _edge_pixels(g2, gmax, radius, edge_fraction):
    """The subset pixels :func:`icgn_reference` keeps with ``pixels="edge"``.

    ``g2 (n, side * side)`` squared gradient magnitudes, ``gmax (n,)`` their largest
    -> ``(n, side * side) bool``.
    """
    n = len(g2)
    # the flat majority of a dot's subset sets the noise level of the gradient: keep
    # pixels clearly above it (noise-only pixels add no information, only iterations)
    gnoise = np.median(g2, axis=1)
    keep = g2 >= np.maximum((edge_fraction**2) * gmax, _NOISE_K * gnoise)[:, None]
    # ... and only near the edge of the dot at the centre: noise alone passes that test
    # in a few per cent of the background pixels, scattered over the subset
    side = 2 * radius + 1
    strong = _central_edge((g2 >= 0.09 * gmax[:, None]).reshape(n, side, side), radius)
    band = ndi.binary_dilation(strong, structure=_PLANE, iterations=_BAND)
    return keep & band.reshape(n, -1)


#: 8-connectivity within each window of a stack, none across windows
_PLANE = np.zeros((3, 3, 3), bool)
_PLANE[1] = True


def _central_edge(strong, radius):
    """``strong (n, side, side) bool`` -> the pixels of the edge of the central target.

    The strong-gradient pixels that belong to connected pieces coming within
    ``_NEAR`` px of the piece nearest the subset centre: the whole edge of the dot there
    (its pieces, where noise or a low contrast breaks the ring, all lie about a dot
    radius from the centre), but none of a neighbour's edge. A neighbouring dot whose
    edge the subset or the band cuts, with its tail of weak gradients in and its rest
    out, brings a phase-locked bias that grows as the dots shrink (measured on real
    photographs binned to dots 5 px across in ``benchmarks/subpixel_real.py``: 0.009 px
    with the cut neighbours, 0.0017 px without).
    """
    n = len(strong)
    lab, _ = ndi.label(strong, structure=_PLANE)
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    dist = np.sqrt(yy**2 + xx**2, dtype=np.float64).ravel()
    flat = lab.reshape(n, -1)
    d = np.where(flat > 0, dist[None], np.inf)
    dmin = d.min(axis=1)
    # per piece, its nearest distance to the centre (the pieces are numbered across the
    # whole stack, so one flat array holds them all)
    near = np.full(int(lab.max()) + 1, np.inf)
    np.minimum.at(near, flat[flat > 0], np.broadcast_to(dist, flat.shape)[flat > 0])
    owner = np.zeros(len(near), np.int64)
    owner[flat[flat > 0]] = np.nonzero(flat > 0)[0]
    mine = near <= dmin[owner] + _NEAR
    mine[0] = False
    return mine[lab]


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

    :doc:`/algorithms`, "Sub-pixel localisation".
    """
    _check_order(order)
    out, todo, rel = _icgn_setup(ref, origin, p0, active)
    if _use_numba(backend):
        loop = _compiled().icgn_loop
        loop(
            np.ascontiguousarray(coeffs, dtype=np.float64),
            kernel_ref(ref, rel, todo),
            out,
            int(order),
            int(max_iter),
            float(tol),
        )
    else:
        _icgn_numpy(ref, coeffs, rel, todo, out, order, max_iter, tol)
    return _icgn_result(out)


#: :func:`icgn`'s keyword options and their defaults, read from its signature
_ICGN_DEFAULTS = {
    k: v.default
    for k, v in inspect.signature(icgn).parameters.items()
    if v.kind is inspect.Parameter.KEYWORD_ONLY
}


def _icgn_numpy(ref, coeffs, rel, todo, out, order, max_iter, tol):
    """:func:`icgn`'s iterations in NumPy/SciPy, batched over targets; into ``out``."""
    n, h, w = coeffs.shape
    p, status, zncc, n_iter = out
    flat2d = coeffs.reshape(n * h, w)
    lo, hi_r, hi_c = order // 2, h - 1 - (order // 2 + 1), w - 1 - (order // 2 + 1)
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


def icgn_image(
    ref: IcgnReference,
    image: np.ndarray,
    origin: np.ndarray,
    half: int,
    p0: np.ndarray,
    **options,
):
    """:func:`icgn` on windows of side ``2 half + 1`` cut from ``image`` at ``origin``.

    The same as ``icgn(ref, prefilter_windows(windows, order), origin, p0, **options)``
    with ``windows`` the image's pixels at ``origin`` (:func:`window_origins`), but with
    the compiled kernels each target's window is cut, prefiltered and correlated in one
    pass while it is in cache: no ``(n, side, side)`` stacks of windows and
    coefficients are made.

    Parameters
    ----------
    ref, origin, p0
        As :func:`icgn`.
    image : (H, W) array
        The current frame, any real dtype (8-bit frames are read as they are).
    half : int
        Half side of the windows.
    **options
        ``order``, ``max_iter``, ``tol``, ``active``, ``backend``: as :func:`icgn`,
        with its defaults.

    Returns
    -------
    p, zncc, status, n_iter
        As :func:`icgn`.
    stats : tuple of three (n,) float64
        Smallest, largest and mean value of each window (:func:`window_stats`), for
        every target, active or not.

    Raises
    ------
    TypeError
        For an option :func:`icgn` does not take.
    """
    opt = _icgn_options(options)
    order = _check_order(opt["order"])
    side = 2 * int(half) + 1
    origin = np.asarray(origin, dtype=np.int64).reshape(-1, 2)
    if not _use_numba(opt["backend"]):
        view = sliding_window_view(image, (side, side))
        win = view[origin[:, 0], origin[:, 1]].astype(np.float64)
        coeffs = prefilter_windows(win, order, backend="numpy")
        out = icgn(ref, coeffs, origin, p0, **{**opt, "backend": "numpy"})
        return (*out, (win.min((1, 2)), win.max((1, 2)), win.mean((1, 2))))
    out, todo, rel = _icgn_setup(ref, origin, p0, opt["active"])
    img = image if image.flags.c_contiguous else np.ascontiguousarray(image)
    stats = np.empty((3, len(origin)))
    _compiled().icgn_image(
        img,
        origin,
        side,
        _POLES[order],
        kernel_ref(ref, rel, todo),
        out,
        int(order),
        int(opt["max_iter"]),
        float(opt["tol"]),
        stats,
    )
    return (*_icgn_result(out), tuple(stats))


def _icgn_options(options: dict) -> dict:
    """``options`` completed with :func:`icgn`'s keyword defaults; unknown keys refused."""
    unknown = sorted(set(options) - set(_ICGN_DEFAULTS))
    if unknown:
        raise TypeError(
            f"unknown IC-GN option(s) {unknown}; the options are {sorted(_ICGN_DEFAULTS)}"
        )
    return {**_ICGN_DEFAULTS, **options}


def _check_order(order) -> int:
    if order not in (3, 5):
        raise ValueError(
            f"order must be 3 or 5 (the B-spline order of the current windows); got {order!r}"
        )
    return int(order)


def _icgn_setup(ref, origin, p0, active):
    """The outputs of :func:`icgn` before the iterations, and what they start from.

    ``-> KernelOut, todo (n,) bool, rel (n, 2)``: the targets to solve and the subset
    centres in the current windows.
    """
    n = len(ref.center)
    out = KernelOut(
        np.array(p0, dtype=np.float64).reshape(n, 6),
        np.full(n, NOT_CONVERGED, np.int8),
        np.full(n, np.nan),
        np.zeros(n, np.int64),
    )
    todo = ref.status == OK
    if active is not None:
        todo &= np.asarray(active, bool)
    out.status[ref.status != OK] = ref.status[ref.status != OK]
    rel = ref.center - np.asarray(origin, dtype=np.int64)
    return out, todo, rel


def _icgn_result(out):
    """``-> p, zncc, status, n_iter`` of :func:`icgn`, NaN where the status is not ok."""
    bad = out.status != OK
    out.p[bad] = np.nan
    out.zncc[bad] = np.nan
    return out.p, out.zncc, out.status, out.n_iter


def cramer_rao_bound(sum_grad2, sigma: float, *, images: int = 2):
    """Cramer-Rao bound on the standard deviation of a shift estimate (pixel).

    ``sigma_u >= sqrt(images) * sigma / sqrt(sum f_x^2)``; ``images=1`` for a known
    noise-free pattern, ``images=2`` for DIC between two noisy images of equal
    noise and equal ``sum f_x^2`` (two positions, each from one noisy image;
    :doc:`/algorithms`, "The noise bound").
    """
    return np.sqrt(images) * sigma / np.sqrt(np.asarray(sum_grad2, dtype=np.float64))
