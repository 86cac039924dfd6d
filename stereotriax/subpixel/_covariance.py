"""The random error of a correlation match: a 2x2 covariance of ``(u, v)`` per target.

Both estimators of the package solve a linearised least-squares problem whose
residual, at the match, is the noise of the two photos (the reference subset's and
the current window's), so the noise of each match is read from the match itself and
turned into a covariance of the position by the template's Gauss-Newton matrix.

IC-GN
    The estimate solves ``J^T r = 0`` (``J`` the reference's steepest-descent images,
    the test functions) with the intensity gain and offset eliminated (``J~ = P_G J``,
    ``P_G`` projecting out ``[f, 1]``), by the Gauss-Newton matrix ``S = J^T P_G J_s``
    (``J_s`` the interpolant's sensitivity) truncated to the warp directions the
    reference determines (``M``, the map from right-hand side to step). To first order
    in the noise ``n = n_f - a n_g`` of the residual, ``dp = M J~^T n`` and::

        Cov(dp) = M J~^T C J~ M^T,        C = E[n n^T]

    Photos are not white noise: JPEG, demosaicing and sharpening correlate
    neighbouring pixels (JPEG at quality 95 gives lag-1 correlations of -0.2 on a dot's
    edge, which shrink the position noise by a quarter against the white-noise
    figure). The noise is modelled as stationary over lags up to 2 pixels,
    ``C = sigma^2 sum_L c_L S_L`` (``S_L`` the pairs of subset points ``L`` apart,
    ``c_0 = 1``): the correlations ``c_L`` are a property of the camera and its
    compression, estimated once per series from the residual fields of all targets of
    one match (:func:`estimate_noise`, a method of moments that undoes the fit's
    projection: a residual is blind to the noise along the directions the fit
    absorbed); ``sigma^2`` is read per match from its ZNCC, since at the match
    ``sum r^2 = ||f||^2 (1 - ZNCC^2)`` (the ZNSSD minimum over gain and offset), so the
    kernels need no extra output.

    The residual holds *both* photos' noise: two photos of one camera give
    ``2 sigma^2`` at the knots, so no further factor 2 enters (the ``images=2`` of
    :func:`~stereotriax.subpixel.cramer_rao_bound` is already in it); half of the
    error is the reference photo's (:data:`REFERENCE_SHARE`), common to every match
    against that template. The current window is interpolated at sub-pixel offsets,
    which lowers and correlates its noise in the residual
    (:func:`interpolation_correlation`) but leaves its gradient-weighted part, which
    moves the match, nearly unchanged: :func:`icgn_noise_variance` reads one photo's
    noise out of the residual with the interpolation accounted for.

Bi-quadratic (:func:`biquadratic_covariance`)
    The paper's ZNCC peak fit: the translation-only Gauss-Newton covariance of the
    template under white noise; it does not cover the quadric's pixel-locking bias
    (up to 0.07 px, a function of the sub-pixel shift, not a noise).

:doc:`/uncertainty` gives the derivation and what these covariances leave out.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy import ndimage as ndi

from stereotriax.subpixel._icgn import _solve_truncated

#: Share of the random error that the reference photo carries when both photos come
#: from one camera (equal noise): the part common to every match against that template.
REFERENCE_SHARE = 0.5

_PAD = 3  # the largest lag along a row or a column

#: The noise lags ``(d_row, d_col)`` of the correlation model, lag 0 first, then every
#: lag up to :data:`_PAD` pixels along rows and columns, each standing for itself and
#: its opposite (JPEG's 8 x 8 blocks still correlate pixels 3 apart by 0.02-0.03, which
#: sums to a tenth of the noise that moves a match).
LAGS = (
    (0, 0),
    *((dr, dc) for dr in range(_PAD + 1) for dc in range(-_PAD, _PAD + 1) if (dr, dc) > (0, 0)),
)
_CHUNK = 64  # targets per block (the (n, L, K, 8) shifted bases)
_NOISE_POINTS = 25_000  # residual samples the noise correlations are pooled over
_NOISE_TARGETS = 96  # ... from this many targets at the most


class NoiseModel(NamedTuple):
    """The photos' noise as the matches see it (:func:`estimate_noise`).

    Attributes
    ----------
    correlation : (L,)
        Correlation of one photo's noise at each of :data:`LAGS` (``c_0 = 1``).
    variance_factor : float
        The noise variance on the pixels that move the matches (weighted by their share
        of the gradient energy) over its mean on all the subset's points: JPEG's error
        and shot noise are larger on a dot's edge than on its flat parts.
    """

    correlation: np.ndarray
    variance_factor: float

    @classmethod
    def white(cls) -> NoiseModel:
        """Uncorrelated noise of the same variance everywhere."""
        c = np.zeros(len(LAGS))
        c[0] = 1.0
        return cls(correlation=c, variance_factor=1.0)


def _neighbours(ref) -> np.ndarray:
    """``(n, K, 2 L - 1)``: index of each used subset point's neighbour at ``+L`` and ``-L``.

    Columns ``2 j - 1`` and ``2 j`` hold lag ``LAGS[j]`` and its opposite (``j >= 1``);
    column 0 the point itself; ``K`` (one past the last point) where there is none.
    """
    n, k = ref.xi.shape
    used = np.asarray(ref.weight) > 0
    xi = np.rint(ref.xi).astype(np.int64)
    eta = np.rint(ref.eta).astype(np.int64)
    rad = int(np.max(np.where(used, np.maximum(np.abs(xi), np.abs(eta)), 0), initial=0))
    side = 2 * (rad + _PAD) + 1
    grid = np.full((n, side, side), k, dtype=np.int64)
    tgt, pt = np.nonzero(used)
    grid[tgt, eta[tgt, pt] + rad + _PAD, xi[tgt, pt] + rad + _PAD] = pt
    out = np.full((n, k, 2 * len(LAGS) - 1), k, dtype=np.int64)
    out[:, :, 0] = np.where(used, np.arange(k)[None, :], k)
    r0 = eta[tgt, pt] + rad + _PAD
    c0 = xi[tgt, pt] + rad + _PAD
    for j, (dr, dc) in enumerate(LAGS[1:], start=1):
        out[tgt, pt, 2 * j - 1] = grid[tgt, r0 + dr, c0 + dc]
        out[tgt, pt, 2 * j] = grid[tgt, r0 - dr, c0 - dc]
    return out


def _shift(v: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """``S_L v`` for every lag: ``v (n, K, m)``, ``nb`` of _neighbours -> ``(n, L, K, m)``."""
    n, k, m = v.shape
    vz = np.concatenate([v, np.zeros((n, 1, m))], axis=1).reshape(n * (k + 1), m)
    flat = nb.transpose(0, 2, 1) + (np.arange(n) * (k + 1))[:, None, None]  # (n, 2L-1, K)
    take = vz[flat.ravel()].reshape(n, nb.shape[2], k, m)  # one gather of whole rows
    out = np.empty((n, len(LAGS), k, m))
    out[:, 0] = take[:, 0]
    np.add(take[:, 1::2], take[:, 2::2], out=out[:, 1:])
    return out


def _bases(ref):
    """The fit's test functions ``T``, sensitivities ``X`` (n, K, 8) and ``J~`` (n, K, 6).

    ``T = [P_G J B_s, f^, 1^]``, ``X = [P_G J_s B_s, f^, 1^]`` with ``B_s`` the scaled
    eigenbasis of the reference Hessian, dropped directions zeroed, and ``f^``, ``1^``
    the orthonormal gain/offset directions; the residual projector is
    ``P = I - X (T^T X)^-1 T^T``.
    """
    w = np.asarray(ref.weight, dtype=np.float64)
    fn = np.asarray(ref.fnorm, dtype=np.float64)
    sw = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        fh = np.asarray(ref.f) / np.where(fn > 0, fn, 1.0)[:, None]
        oh = w / np.sqrt(np.where(sw > 0, sw, 1.0))[:, None]

    def project(a):  # P_G a, column by column
        a = a - fh[:, :, None] * np.einsum("nk,nkj->nj", fh, a)[:, None, :]
        return a - oh[:, :, None] * np.einsum("nk,nkj->nj", oh, a)[:, None, :]

    jt = project(np.asarray(ref.jac, dtype=np.float64))
    js = project(_steepest_descent_s(ref))
    bs = np.asarray(ref.basis) / np.asarray(ref.scale)[:, :, None]
    bs = bs * np.asarray(ref.keep, dtype=np.float64)[:, None, :]
    gn = np.stack([fh, oh], axis=2)
    t = np.concatenate([np.matmul(jt, bs), gn], axis=2)
    x = np.concatenate([np.matmul(js, bs), gn], axis=2)
    return t, x, jt


def _steepest_descent_s(ref) -> np.ndarray:
    """``J_s`` (n, K, 6) of an :class:`~stereotriax.subpixel.IcgnReference`."""
    sx, sy = ref.sgrad[..., 0], ref.sgrad[..., 1]
    xi, eta = ref.xi, ref.eta
    return np.stack([sx, sx * xi, sx * eta, sy, sy * xi, sy * eta], axis=2)


def _fit_inverse(t, x, keep) -> np.ndarray:
    """``W = (T^T X)^-1`` (n, 8, 8), the dropped directions' diagonal set to 1."""
    tx = np.matmul(np.swapaxes(t, 1, 2), x)
    drop = ~np.concatenate([np.asarray(keep, bool), np.ones((len(t), 2), bool)], axis=1)
    tx[drop[:, :, None] & np.eye(8, dtype=bool)[None]] = 1.0
    return np.linalg.inv(tx)


def _truncated_map(ref) -> np.ndarray:
    """``M`` (n, 6, 6): the truncated Gauss-Newton solve's map from right-hand side to step.

    With the gain/offset projection on ``[f, 1]`` where the kernels use ``[g, 1]`` of the
    current window: the same span to first order in the noise (``g = (f - b) / a +
    noise`` at the match). NaN for templates whose status is not ``ok``.
    """
    n = len(ref.fnorm)
    fn2 = np.asarray(ref.fnorm, dtype=np.float64) ** 2
    sw = np.asarray(ref.weight, dtype=np.float64).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ifn2 = np.where(fn2 > 0, 1.0 / fn2, 0.0)
        isw = np.where(sw > 0, 1.0 / sw, 0.0)
    jsf = np.einsum("nk,nkj->nj", ref.f, _steepest_descent_s(ref))
    s = ref.hess - ifn2[:, None, None] * ref.jf[:, :, None] * jsf[:, None, :]
    s = s - isw[:, None, None] * ref.jsum[:, :, None] * ref.jsum_s[:, None, :]
    eye = np.broadcast_to(np.eye(6), (n, 6, 6))
    m = np.full((n, 6, 6), np.nan)
    g = np.flatnonzero(np.asarray(ref.status) == 0)
    if g.size:
        sc, bs, kp = ref.scale[g], ref.basis[g], ref.keep[g]
        cols = [_solve_truncated(s[g], eye[g, :, j], sc, bs, kp) for j in range(6)]
        m[g] = np.stack(cols, axis=2)
    return m


def _dense(v: np.ndarray, ref) -> np.ndarray:
    """Per-point ``v (n, K, m)`` on each subset's square grid, padded by :data:`_PAD`.

    ``-> (n, S, S, m)``, zero at the points the subset does not use.
    """
    n, _, m = v.shape
    used = np.asarray(ref.weight) > 0
    xi = np.rint(ref.xi).astype(np.int64)
    eta = np.rint(ref.eta).astype(np.int64)
    rad = int(np.max(np.where(used, np.maximum(np.abs(xi), np.abs(eta)), 0), initial=0))
    side = 2 * (rad + _PAD) + 1
    grid = np.zeros((n, side, side, m))
    tgt, pt = np.nonzero(used)
    grid[tgt, eta[tgt, pt] + rad + _PAD, xi[tgt, pt] + rad + _PAD] = v[tgt, pt]
    return grid


def _correlated(grid: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``S(c) v`` on the grid: ``v + sum_L c_L (v(+L) + v(-L))``, zero in the padding.

    The noise's covariance per unit variance applied to ``v``: a correlation with the
    symmetric kernel ``c``, by FFT over each subset's grid (its :data:`_PAD` rows of zeros
    keep the lags from wrapping round).
    """
    side = grid.shape[1]
    ker = np.zeros((side, side))
    ker[0, 0] = c[0]
    for cl, (dr, dc) in zip(c[1:], LAGS[1:], strict=True):
        ker[dr % side, dc % side] += cl
        ker[-dr % side, -dc % side] += cl
    spec = np.fft.rfft2(grid, axes=(1, 2)) * np.fft.rfft2(ker)[None, :, :, None]
    out = np.fft.irfft2(spec, s=(side, side), axes=(1, 2))
    out[:, :_PAD] = out[:, side - _PAD :] = 0.0
    out[:, :, :_PAD] = out[:, :, side - _PAD :] = 0.0
    return out


def _traces(t, x, w, nb, d) -> np.ndarray:
    """``A[L, L'] = tr(D S_L D P S_L' P^T)`` (n, L, L) for ``P = I - X W T^T``, ``D = diag(d)``.

    ``t``, ``x`` (n, K, 8), ``w`` (n, 8, 8), ``nb`` of :func:`_neighbours`, ``d`` (n, K).
    """
    n, k, q = t.shape
    nl = len(LAGS)
    st = _shift(t, nb)  # S_L T (n, L, K, 8)
    sdx = _shift(d[:, :, None] * x, nb) * d[:, None, :, None]  # D S_L D X
    # tr(D S_L D S_L'): zero unless L = L', where it is the sum of d_k d_l over the pairs
    dd = (_shift(d[:, :, None], nb)[..., 0] * d[:, None, :]).sum(axis=2)
    base = np.zeros((n, nl, nl))
    base[:, np.arange(nl), np.arange(nl)] = dd
    stf = st.transpose(0, 2, 1, 3).reshape(n, k, nl * q)
    sxf = sdx.transpose(0, 2, 1, 3).reshape(n, k, nl * q)
    b = np.matmul(np.swapaxes(stf, 1, 2), sxf).reshape(n, nl, q, nl, q)  # (S_L'T)^T D S_L D X
    # tr(W B[L', L]) at [L', L]
    bt = b.transpose(0, 1, 3, 4, 2).reshape(n, nl * nl, q * q)
    cross = np.matmul(bt, w.reshape(n, q * q, 1)).reshape(n, nl, nl)
    xs = np.matmul(np.swapaxes(x, 1, 2)[:, None], sdx)  # X^T D S_L D X
    ts = np.matmul(np.swapaxes(t, 1, 2)[:, None], st)  # T^T S_L T
    quad = _trace_products(np.matmul(xs, w[:, None]), np.matmul(ts, np.swapaxes(w, 1, 2)[:, None]))
    # tr(D S_L D Q S_L') = tr(D S_L D S_L' Q^T) = tr(W B[L', L]): twice cross[L', L]
    return base - 2.0 * np.swapaxes(cross, 1, 2) + quad


def _trace_row(t, x, w, nb) -> np.ndarray:
    """``tr(P S_L P^T)`` (n, L): the expected residual sum of squares per unit noise, per lag."""
    k = t.shape[1]
    st = _shift(t, nb)  # S_L T
    npair = (nb != k).sum(axis=1)  # (n, 2 L - 1)
    base = np.zeros(st.shape[:2])
    base[:, 0] = npair[:, 0]  # tr(S_0) = K_used; tr(S_L) = 0 for L != 0
    stx = np.matmul(np.swapaxes(st, 2, 3), x[:, None])  # (S_L T)^T X
    cross = (stx * np.swapaxes(w, 1, 2)[:, None]).sum(axis=(2, 3))  # tr(W (S_L T)^T X)
    ts = np.matmul(np.swapaxes(t, 1, 2)[:, None], st)  # T^T S_L T
    xw = np.matmul(np.matmul(np.swapaxes(x, 1, 2), x), w)[:, None]
    quad = _trace_products(xw, np.matmul(ts, np.swapaxes(w, 1, 2)[:, None]))[:, 0]
    return base - 2.0 * cross + quad


def _trace_products(a, b) -> np.ndarray:
    """``tr(a_l b_m)`` (n, La, Lb) of ``a (n, La, q, q)`` and ``b (n, Lb, q, q)``."""
    n, la, q, _ = a.shape
    bt = np.swapaxes(b, 2, 3).reshape(n, b.shape[1], q * q)
    return np.matmul(a.reshape(n, la, q * q), np.swapaxes(bt, 1, 2))


def _leverage(jt) -> np.ndarray:
    """``d (n, K)``: each point's share of the translation's gradient energy.

    Normalised to a mean square of 1 over the used points: the weights that aim the
    noise correlations at the pixels that move the match.
    """
    lev = np.sqrt(jt[..., 0] ** 2 + jt[..., 3] ** 2)
    used = lev > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt((lev**2).sum(axis=1) / used.sum(axis=1))
        return np.where(used, lev / rms[:, None], 0.0)


def icgn_residuals(ref, image: np.ndarray, p: np.ndarray, order: int) -> np.ndarray:
    """The residual field ``r = f - a g - b`` of each match (gain and offset fitted).

    ``ref`` the IcgnReference of ``n`` targets, ``image (H, W)`` the current photo,
    ``p (n, 6)`` the matches' warps (about the subset centres ``ref.center``) ->
    ``(n, K)`` grey levels, 0 on unused points, NaN rows where ``p`` is NaN or the
    warped subset leaves the image.
    """
    from stereotriax.subpixel._spline import prefilter_windows
    from stereotriax.subpixel._windows import extract_windows

    p = np.asarray(p, dtype=np.float64)
    n, k = ref.xi.shape
    out = np.full((n, k), np.nan)
    ok = np.isfinite(p).all(axis=1) & (np.asarray(ref.status) == 0)
    if not ok.any():
        return out
    i = np.flatnonzero(ok)
    xi, eta, w = ref.xi[i], ref.eta[i], ref.weight[i]
    col = ref.center[i, 1, None] + xi + p[i, 0, None] + p[i, 1, None] * xi + p[i, 2, None] * eta
    row = ref.center[i, 0, None] + eta + p[i, 3, None] + p[i, 4, None] * xi + p[i, 5, None] * eta
    cen = np.rint(ref.center[i] + p[i][:, [3, 0]]).astype(np.int64)  # the subset centres
    used = w > 0
    ext = np.where(used, np.maximum(np.abs(row - cen[:, :1]), np.abs(col - cen[:, 1:])), 0)
    half = int(np.ceil(ext.max(initial=1.0))) + order + 2
    half = min(half, (min(image.shape) - 1) // 2)
    win, org, inside = extract_windows(image, cen, half)
    coef = prefilter_windows(win, order, backend="numpy")
    side = win.shape[1]
    rr = row - org[:, :1]
    cc = col - org[:, 1:]
    lo, hi = order // 2, side - 1 - (order // 2 + 1)
    inside &= ~(((rr < lo) | (rr > hi) | (cc < lo) | (cc > hi)) & used).any(axis=1)
    rows = np.where(used, rr, lo) + (np.arange(len(i)) * side)[:, None]
    g = ndi.map_coordinates(
        coef.reshape(-1, side), [rows.ravel(), np.where(used, cc, lo).ravel()], order=order,
        prefilter=False, mode="nearest",
    ).reshape(rr.shape) * w  # fmt: skip
    f = ref.f[i]
    sw = w.sum(axis=1)
    sg = g.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = (f * g).sum(axis=1) / ((g * g).sum(axis=1) - sg**2 / sw)
        b = -a * sg / sw  # f has zero mean
    r = f - a[:, None] * g - b[:, None] * w
    out[i] = np.where(inside[:, None], r, np.nan)
    return out


def estimate_noise(ref, residuals: np.ndarray, interp: np.ndarray) -> NoiseModel:
    """The photos' noise correlations and variance profile from residual fields.

    Parameters
    ----------
    ref : IcgnReference
        The templates of ``n`` targets.
    residuals : (n, K)
        :func:`icgn_residuals` of one match of each target (NaN rows are skipped).
    interp : (n, L, L)
        :func:`interpolation_correlation` of those matches.

    Returns
    -------
    NoiseModel
        ``correlation``: ``c_0 = 1`` and the correlation of one photo's noise at each
        lag, pooled over the targets (each weighted equally): the method of moments on
        ``E[r^T D S_L D r] = sigma_i^2 sum_L' tr(D S_L D P S_L' P^T) (c + B_i c)_L'``
        (the reference's noise on the grid plus the current photo's interpolated),
        which undoes the fit's projection (a residual is orthogonal to what the fit
        absorbed). ``D`` weights each point by its share of the translation's gradient
        energy: photo noise is not stationary (JPEG's correlations are strongest on
        the edges), and the weights aim the estimate at the pixels that move the
        match. ``variance_factor``: the mean over the targets of the noise variance
        these weighted moments give over the one the plain residual sum of squares
        gives. White noise (:meth:`NoiseModel.white`) when fewer than 10 targets can be
        used.
    """
    nl = len(LAGS)
    r = np.asarray(residuals, dtype=np.float64)
    ok = np.asarray(ref.status) == 0
    use = np.isfinite(r).all(axis=1) & ok & (np.abs(r).sum(axis=1) > 0)
    if use.sum() < 10:
        return NoiseModel.white()
    g = np.flatnonzero(use)
    per = max(float(np.mean((np.asarray(ref.weight)[g] > 0).sum(axis=1))), 1.0)
    take = int(min(g.size, _NOISE_TARGETS, max(16, np.ceil(_NOISE_POINTS / per))))
    g = g[np.linspace(0, g.size - 1, take).astype(np.int64)]
    sub = type(ref)(*(np.asarray(a)[g] for a in ref))
    nb = _neighbours(sub)
    y = np.empty((g.size, nl))
    a = np.empty((g.size, nl, nl))
    plain = np.empty((g.size, nl))  # tr(P S_L P^T): the plain residual's expectation
    for lo in range(0, g.size, _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        part = type(sub)(*(q[sl] for q in sub))
        t, x, jt = _bases(part)
        d = _leverage(jt)
        wi = _fit_inverse(t, x, part.keep)
        a[sl] = _traces(t, x, wi, nb[sl], d)
        plain[sl] = _trace_row(t, x, wi, nb[sl])
        rs = r[g[sl]]
        dsd = _shift((d * rs)[:, :, None], nb[sl])[..., 0] * d[:, None]  # D S_L D r
        y[sl] = np.einsum("nk,nlk->nl", rs, dsd)
    interp = np.asarray(interp, np.float64)[g]
    ab = np.matmul(a, np.eye(nl)[None] + interp)  # c -> E[y]
    c = NoiseModel.white().correlation
    for _ in range(4):  # sigma_i^2 given c, then c given sigma_i^2 (pooled, linear)
        s2 = y[:, 0] / np.einsum("nl,l->n", ab[:, 0, :], c)
        yn = y / s2[:, None]
        lhs = ab[:, 1:, 1:].sum(axis=0)
        rhs = (yn[:, 1:] - ab[:, 1:, 0]).sum(axis=0)
        c[1:] = np.linalg.solve(lhs, rhs)
    s2 = y[:, 0] / np.einsum("nl,l->n", ab[:, 0, :], c)
    e = c[None, :] + np.einsum("nlm,m->nl", interp, c)
    plain_s2 = (r[g] ** 2).sum(1) / np.einsum("nl,nl->n", plain, e)
    return NoiseModel(correlation=c, variance_factor=float(np.mean(s2 / plain_s2)))


@lru_cache(maxsize=4)
def _alpha_table(order: int) -> np.ndarray:
    """``alpha(t, d)`` (1025, 2 _PAD + 1) on fractions ``t`` in [0, 1], lags ``d``.

    The autocorrelation at lag ``d`` of the cardinal B-spline weights of ``order`` at
    ``t``, ``sum_k eta(t - k) eta(t - k - d)``: the covariance at lag ``d`` of white
    noise of unit variance interpolated at ``t`` (``alpha(t, 0)`` is 1 at the knots,
    0.84 (quintic) or 0.76 (cubic) half-way between them).
    """
    t = np.linspace(0.0, 1.0, 1025)
    delta = np.zeros(129)
    delta[64] = 1.0  # the cardinal spline is the interpolant of a unit impulse
    j = np.arange(-48, 49)
    eta = ndi.map_coordinates(
        delta, [(64.0 + t[:, None] + j[None, :]).ravel()], order=order, mode="mirror"
    ).reshape(t.size, j.size)
    return np.stack(
        [(eta[:, d:] * eta[:, : j.size - d]).sum(axis=1) for d in range(2 * _PAD + 1)], axis=1
    )


def _alpha_at(order: int, frac) -> tuple[np.ndarray, np.ndarray]:
    """``alpha(t_u, d)`` and ``alpha(t_v, d)`` (n, 2 _PAD + 1) at offsets ``frac (n, 2)``."""
    table = _alpha_table(int(order))
    grid = np.linspace(0.0, 1.0, table.shape[0])
    f = np.mod(np.asarray(frac, dtype=np.float64).reshape(-1, 2), 1.0)
    f = np.where(np.isfinite(f), f, 0.0)
    return tuple(
        np.stack([np.interp(f[:, k], grid, table[:, d]) for d in range(table.shape[1])], axis=1)
        for k in (0, 1)
    )


def _lag_pairs():
    """Index arrays of :func:`interpolation_correlation`.

    For each lag ``L`` and each signed lag ``+/-L'``: ``|dr - dr'|`` and ``|dc - dc'|``
    (L, L, 2), and which of them exist (lag 0 has no opposite).
    """
    lags = np.asarray(LAGS)
    dr = np.abs(lags[:, None, None, 0] - np.array([1, -1])[None, None, :] * lags[None, :, None, 0])
    dc = np.abs(lags[:, None, None, 1] - np.array([1, -1])[None, None, :] * lags[None, :, None, 1])
    exists = np.ones((len(LAGS), len(LAGS), 2))
    exists[:, 0, 1] = 0.0  # lag 0 has no opposite
    return dr, dc, exists


_DR, _DC, _EXISTS = _lag_pairs()


def interpolation_correlation(order: int, frac) -> np.ndarray:
    """How interpolation at sub-pixel offsets correlates the current photo's noise.

    Parameters
    ----------
    order : {3, 5}
        The B-spline order of the interpolant.
    frac : (n, 2)
        Offsets ``(u, v)`` of each match's points from the pixel grid (their
        fractional parts are used).

    Returns
    -------
    (n, L, L) float64
        ``B`` such that noise of correlations ``c`` (at :data:`LAGS`, on the pixel grid)
        has correlations ``B c`` once interpolated at ``frac`` (truncated to
        :data:`LAGS`): ``(B c)_L = sum_L' c_L' alpha(t_v, dr - dr') alpha(t_u, dc -
        dc')`` over ``L'`` and its opposite. For white noise ``(B c)_0`` is the variance
        factor of the interpolated noise (1 on the grid, down to 0.70 for the quintic
        half-way in both directions).
    """
    au, av = _alpha_at(order, frac)
    return (av[:, _DR] * au[:, _DC] * _EXISTS).sum(axis=3)


class IcgnErrorModel(NamedTuple):
    """The per-template part of the IC-GN random error, once the noise is known.

    Attributes
    ----------
    cov6 : (n, 6, 6)
        ``2 M J~^T S(c) J~ M^T``: the warp step's covariance per unit noise variance
        (both photos' noise).
    trace_c : (n,)
        ``tr(P S(c) P^T)``: the residual's expected sum of squares per unit noise from
        one photo on the pixel grid (``P`` the fit's residual projector).
    w0 : (2 _PAD + 1, 2 _PAD + 1)
        The interpolated current photo's noise variance ``(B c)_0 = sum_ab
        alpha(t_v, a) alpha(t_u, b) w0[a, b]`` (:func:`interpolation_correlation`).
    variance_factor : float
        :attr:`NoiseModel.variance_factor`.
    """

    cov6: np.ndarray
    trace_c: np.ndarray
    w0: np.ndarray
    variance_factor: float


def _lag_weights(c: np.ndarray) -> np.ndarray:
    """``w (L, a, b)``: ``(B c)_L = sum_ab alpha(t_v, a) alpha(t_u, b) w[L, a, b]``."""
    w = np.zeros((len(LAGS), 2 * _PAD + 1, 2 * _PAD + 1))
    np.add.at(w, (np.arange(len(LAGS))[:, None, None], _DR, _DC), c[None, :, None] * _EXISTS)
    return w


def icgn_error_model(ref, noise: NoiseModel) -> IcgnErrorModel:
    """The templates' part of the random error, for every frame matched to them.

    ``ref`` the IcgnReference of ``n`` targets, ``noise`` the photos'
    (:func:`estimate_noise`). Once per template and series: ``S(c)`` is applied to the
    steepest-descent images and to the fit's bases on each subset's grid (the
    correlation kernel ``c`` of :data:`LAGS`), ``V = J~^T S(c) J~`` and
    ``tr(P S(c) P^T) = K - 2 tr(W T^T S(c) X) + tr(W T^T S(c) T W^T X^T X)``.
    """
    c = np.asarray(noise.correlation, dtype=np.float64)
    n = len(ref.fnorm)
    m = _truncated_map(ref)
    cov6 = np.full((n, 6, 6), np.nan)
    trace = np.full(n, np.nan)
    g = np.flatnonzero(np.asarray(ref.status) == 0)
    for lo in range(0, g.size, _CHUNK):
        sel = g[lo : lo + _CHUNK]
        part = type(ref)(*(np.asarray(a)[sel] for a in ref))
        t, x, jt = _bases(part)
        w = _fit_inverse(t, x, part.keep)
        grid = _dense(np.concatenate([jt, t, x], axis=2), part)
        cg = _correlated(grid, c)
        q = grid.shape[-1]
        flat, cflat = grid.reshape(len(sel), -1, q), cg.reshape(len(sel), -1, q)
        v = np.matmul(np.swapaxes(flat[..., :6], 1, 2), cflat[..., :6])  # J~^T S(c) J~
        tcx = np.matmul(np.swapaxes(flat[..., 6:14], 1, 2), cflat[..., 14:])  # T^T S(c) X
        tct = np.matmul(np.swapaxes(flat[..., 6:14], 1, 2), cflat[..., 6:14])  # T^T S(c) T
        xtx = np.matmul(np.swapaxes(x, 1, 2), x)
        used = (np.asarray(part.weight) > 0).sum(axis=1)
        cross = (w * np.swapaxes(tcx, 1, 2)).sum(axis=(1, 2))  # tr(W T^T S X)
        quad = (np.matmul(np.matmul(w, tct), np.swapaxes(w, 1, 2)) * xtx.swapaxes(1, 2)).sum(
            (1, 2)
        )
        trace[sel] = used - 2.0 * cross + quad
        ms = m[sel]
        cov6[sel] = 2.0 * np.matmul(
            np.matmul(ms, 0.5 * (v + np.swapaxes(v, 1, 2))), np.swapaxes(ms, 1, 2)
        )
    return IcgnErrorModel(cov6, trace, _lag_weights(c)[0], float(noise.variance_factor))


def icgn_match_covariance(err: IcgnErrorModel, rss, frac, affine, delta, order: int):
    """The covariance of ``(u, v)`` of ``n`` matches, per frame (no loop over points).

    Parameters
    ----------
    err : IcgnErrorModel
        Of the ``n`` templates (:func:`icgn_error_model`).
    rss : (n,)
        The matches' residual sums of squares (:func:`residual_sum_of_squares`).
    frac : (n, 2)
        The matches' sub-pixel offsets ``(u, v)`` (the current window is interpolated
        there).
    affine : (n, 4)
        The matches' warp gradients ``(u_x, u_y, v_x, v_y)``.
    delta : (n, 2)
        ``(row, col)`` of the tracked point from the subset centre in the reference
        (the detection's sub-pixel offset): the position reported is the image of the
        subset point ``delta``.
    order : {3, 5}
        The B-spline order of the interpolant.

    Returns
    -------
    (n, 2, 2) float64
        Covariance of ``(u, v)`` (pixel^2), both photos' noise; NaN where ``rss`` is.

    Notes
    -----
    One photo's noise from the residual: ``E[rss] = sigma^2 tr(P S(c) P^T) (1 + rho)``,
    the reference photo's noise on the grid and the current one's interpolated
    (variance ``rho = (B c)_0``, 1 on the grid), on the pixels that move the match
    (``variance_factor``); then ``Cov = sigma^2 W_lin L cov6 L^T W_lin^T``. The
    interpolation leaves the gradient-weighted noise that moves the match nearly
    unchanged, so both photos count fully in ``cov6``.
    """
    au, av = _alpha_at(order, frac)
    rho = np.einsum("na,nb,ab->n", av, au, err.w0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma2 = err.variance_factor * np.asarray(rss, np.float64) / (err.trace_c * (1.0 + rho))
    return _map_to_image(err.cov6, sigma2, affine, delta)


def _map_to_image(cov6, sigma2, affine, delta) -> np.ndarray:
    """``(n, 2, 2)``: the warp step's covariance mapped to the image point ``delta``."""
    n = len(sigma2)
    d = np.asarray(delta, dtype=np.float64)
    lin = np.zeros((n, 2, 6))  # (u, v) of the point at delta, per warp step
    lin[:, 0, 0] = 1.0
    lin[:, 0, 1] = d[:, 1]
    lin[:, 0, 2] = d[:, 0]
    lin[:, 1, 3] = 1.0
    lin[:, 1, 4] = d[:, 1]
    lin[:, 1, 5] = d[:, 0]
    a = np.asarray(affine, dtype=np.float64)
    wl = np.empty((n, 2, 2))  # the warp's linear part in (u, v) = (col, row)
    wl[:, 0, 0] = 1.0 + a[:, 0]
    wl[:, 0, 1] = a[:, 1]
    wl[:, 1, 0] = a[:, 2]
    wl[:, 1, 1] = 1.0 + a[:, 3]
    t = np.matmul(wl, lin)
    cov = np.matmul(np.matmul(t, cov6), np.swapaxes(t, 1, 2))
    return cov * np.asarray(sigma2, dtype=np.float64)[:, None, None]


def residual_sum_of_squares(fnorm, zncc) -> np.ndarray:
    """``||f||^2 (1 - ZNCC^2)``: the residual sum of squares of a ZNSSD match, ``(n,)``."""
    z = np.asarray(zncc, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.asarray(fnorm, np.float64) ** 2 * np.clip(1.0 - z * z, 0.0, None)


def biquadratic_covariance(template: np.ndarray, windows: np.ndarray, shift) -> np.ndarray:
    """The covariance of the bi-quadratic shift, propagated through the estimator itself.

    Parameters
    ----------
    template : (n, t, t)
        The reference subsets.
    windows : (n, t + 2 s, t + 2 s)
        The current windows the shift was searched in (:func:`~stereotriax.subpixel.biquadratic`).
    shift : (n, 2)
        The measured ``(row, col)`` shifts.

    Returns
    -------
    (n, 2, 2) float64
        Covariance of ``(u, v)`` (pixel^2); NaN where ``shift`` is.

    Notes
    -----
    To first order the shift moves with the nine ZNCC values its quadric is fitted to,
    ``d = D c`` (``D`` the fit's derivative, by central differences of
    :func:`~stereotriax.subpixel.fit_quadric_peak`), and each ZNCC with both subsets'
    pixels: ``d rho / d t_k = (w^_k - rho t^_k) / |t~|``, ``d rho / d w_k = (t^_k -
    rho w^_k) / |w~|`` (``^`` the zero-mean unit-norm subsets). Under white noise of
    variance ``sigma^2`` in each photo, ``Cov = sigma^2 (A A^T + B B^T)`` with ``A``,
    ``B`` those derivatives summed over the nine ZNCCs; ``sigma^2`` is read from the
    residual at the peak, ``|t~|^2 (1 - rho^2) / (t^2 - 4)`` holding both photos'
    (``rho`` the ZNCC at the patch centre plus the quadric's rise to its maximum).
    This is the estimator's own noise (pixel locking damps it to about 0.7 of the
    translation bound); its pixel-locking *bias* is no noise and is not in it. Towards
    half a pixel the residual counts some of the correlation's curvature as noise and
    the estimate grows conservative (1.2 x the observed scatter at 0.4-0.5 px,
    ``tests/test_uncertainty.py``).
    """
    from stereotriax.subpixel._biquadratic import _PINV, fit_quadric_peak

    tm = np.asarray(template, dtype=np.float64)
    wm = np.asarray(windows, dtype=np.float64)
    n, t, _ = tm.shape
    srch = (wm.shape[1] - t) // 2
    sh = np.asarray(shift, dtype=np.float64).reshape(n, 2)
    out = np.full((n, 2, 2), np.nan)
    ok = np.isfinite(sh).all(axis=1)
    if not ok.any():
        return out
    idx = np.flatnonzero(ok)
    base = np.clip(np.rint(sh[idx]).astype(np.int64) + srch, 1, 2 * srch - 1)  # patch centre
    tz = tm[idx] - tm[idx].mean(axis=(1, 2), keepdims=True)
    tn = np.sqrt((tz * tz).sum(axis=(1, 2)))
    th = tz / tn[:, None, None]
    m = idx.size
    rho = np.empty((m, 3, 3))
    blocks = np.empty((m, 3, 3, t, t))
    norms = np.empty((m, 3, 3))
    rows = np.arange(m)[:, None, None]
    rr = np.arange(t)[None, :, None]
    cc = np.arange(t)[None, None, :]
    for i, gy in enumerate((-1, 0, 1)):
        for j, gx in enumerate((-1, 0, 1)):
            r0 = (base[:, 0] + gy)[:, None, None]
            c0 = (base[:, 1] + gx)[:, None, None]
            blk = wm[idx][rows, r0 + rr, c0 + cc]
            blk = blk - blk.mean(axis=(1, 2), keepdims=True)
            nrm = np.sqrt((blk * blk).sum(axis=(1, 2)))
            blocks[:, i, j] = blk / nrm[:, None, None]
            norms[:, i, j] = nrm
            rho[:, i, j] = (th * blocks[:, i, j]).sum(axis=(1, 2))
    # the quadric fit's derivative with respect to each of the nine values
    h = 1e-6
    deriv = np.zeros((m, 2, 3, 3))
    for i in range(3):
        for j in range(3):
            up, dn = rho.copy(), rho.copy()
            up[:, i, j] += h
            dn[:, i, j] -= h
            deriv[:, :, i, j] = (fit_quadric_peak(up)[0] - fit_quadric_peak(dn)[0]) / (2 * h)
    deriv = deriv[:, ::-1]  # (row, col) -> (u, v) = (col, row)
    a = np.einsum("nkij,nijab->nkab", deriv, blocks - rho[..., None, None] * th[:, None, None])
    a = a / tn[:, None, None, None]
    bw = np.zeros((m, 2, *wm.shape[1:]))
    for i, gy in enumerate((-1, 0, 1)):
        for j, gx in enumerate((-1, 0, 1)):
            nrm = norms[:, i, j, None, None]
            contrib = (th - rho[:, i, j, None, None] * blocks[:, i, j]) / nrm
            part = deriv[:, :, i, j, None, None] * contrib[:, None]  # (m, 2, t, t)
            rw = (base[:, 0] + gy)[:, None, None, None] + rr[:, None]
            cw = (base[:, 1] + gx)[:, None, None, None] + cc[:, None]
            bw[rows[..., None], np.arange(2)[None, :, None, None], rw, cw] += part
    # the ZNCC at the peak: the value at the patch centre plus the quadric's rise from
    # the centre to its maximum (the least-squares quadric itself undershoots a sharp
    # peak, which would count signal as noise)
    fit = rho.reshape(m, 9) @ _PINV.T
    peak = np.clip(rho[:, 1, 1] + fit_quadric_peak(rho)[1] - fit[:, 0], -1.0, 1.0)
    sigma2 = 0.5 * residual_sum_of_squares(tn, peak) / (t * t - 4.0)  # one photo's
    a2 = a.reshape(m, 2, -1)
    b2 = bw.reshape(m, 2, -1)
    out[idx] = sigma2[:, None, None] * (a2 @ a2.transpose(0, 2, 1) + b2 @ b2.transpose(0, 2, 1))
    return out
