"""The compiled (numba) kernels of the sub-pixel estimators, optional.

The same algorithms as the NumPy code of the estimators (:mod:`._icgn`,
:mod:`._spline`, :mod:`._windows`), fused per target so that the interpolation and
the Gauss-Newton sums never materialise ``(n, K)`` temporaries. Used when numba is
importable (``backend="auto"``); the NumPy path is the reference implementation and
the tests check that both agree.

The kernels take their data as a few typed records rather than long argument lists:

* :class:`KernelRef`: the reference subsets of a batch of targets (from
  :class:`~stereotriax.subpixel.IcgnReference`, made contiguous by :func:`kernel_ref`)
  and which of them to solve;
* :class:`KernelOut`: the warps (start values in, results out), statuses, ZNCC and
  iteration counts, written in place;
* :class:`_Scratch`: the small work arrays of one target's solve, allocated once per
  call (:func:`_nb_scratch`).

For speed (``benchmarks/tracking.py``): the cubic and quintic B-splines are written out
in the point loop (a helper taking arrays costs reference counting per call), indices
are flat and unsigned (no negative-index wraparound), a target's window is cut from
the frame, prefiltered and correlated in one pass while it is in cache
(:func:`_nb_icgn_image`), and the prefilter runs along both axes in place, without
transposes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from stereotriax.subpixel._status import FLAT, OK, OUT_OF_WINDOW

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


#: The fields of :class:`~stereotriax.subpixel.IcgnReference` the kernels read.
KERNEL_FIELDS = (
    "xi", "eta", "weight", "f", "fnorm", "jac", "hess", "jsum", "jf", "sgrad", "jsum_s",
    "scale", "basis", "keep",
)  # fmt: skip

KernelRef = NamedTuple(
    "KernelRef",
    [("rel", np.ndarray), *((k, np.ndarray) for k in KERNEL_FIELDS), ("todo", np.ndarray)],
)
KernelRef.__doc__ = """The reference subsets of a batch of ``n`` targets, as the kernels read them.

``rel (n, 2)``, the subset centre ``(row, col)`` in each current window; the fields
:data:`KERNEL_FIELDS` of :class:`~stereotriax.subpixel.IcgnReference` as C-contiguous
float64 arrays (``keep`` as 0/1); ``todo (n,)``, 1 for the targets to solve.
"""


class KernelOut(NamedTuple):
    """What the IC-GN kernels write, per target, in place.

    ``p (n, 6)`` (the start warp in, the result out), ``status (n,) int8``,
    ``zncc (n,)``, ``n_iter (n,) int64``.
    """

    p: np.ndarray
    status: np.ndarray
    zncc: np.ndarray
    n_iter: np.ndarray


class _Scratch(NamedTuple):
    """Work arrays of one target's solve (sums, 6x6 systems)."""

    jg: np.ndarray
    jgs: np.ndarray
    hp: np.ndarray
    bp: np.ndarray
    bs: np.ndarray
    bt: np.ndarray
    tm: np.ndarray
    hr: np.ndarray
    br: np.ndarray
    y: np.ndarray
    dp: np.ndarray


def kernel_ref(ref, rel, todo) -> KernelRef:
    """:class:`KernelRef` of an ``IcgnReference``, ``rel (n, 2)`` and ``todo (n,) bool``."""

    def f64(a):
        return np.ascontiguousarray(a, dtype=np.float64)

    return KernelRef(f64(rel), *(f64(getattr(ref, k)) for k in KERNEL_FIELDS), f64(todo))


@_njit_fast
def _nb_gain(poles):
    lam = 1.0
    for z in poles:
        lam *= (1.0 - z) * (1.0 - 1.0 / z)
    return lam


@_njit_inline
def _nb_iir(c, n, es, lines, ls, poles, s):
    # the recursive B-spline prefilter (Unser's causal/anticausal pair per pole, mirror
    # boundaries) along the n elements (stride es) of each of the independent lines
    # (stride ls) of the flat array c, in place, without the gain (the caller applies
    # it); the loop over the lines is innermost, so no transpose is needed for either
    # axis, and unsigned flat indices; s (lines,) is scratch
    if n == 1:
        return
    ul = np.uint64(lines)
    ues = np.uint64(es)
    uls = np.uint64(ls)
    last = np.uint64(n - 1) * ues
    for z in poles:
        horizon = min(n, int(np.ceil(np.log(1e-15) / np.log(abs(z)))) + 1)
        if horizon < n:
            for q in range(ul):
                s[q] = c[q * uls]
            zk = z
            for k in range(1, horizon):
                b = np.uint64(k) * ues
                for q in range(ul):
                    s[q] += zk * c[b + q * uls]
                zk *= z
        else:  # exact mirror-boundary sum for short lines
            iz = 1.0 / z
            zn = z ** (n - 1)
            for q in range(ul):
                s[q] = c[q * uls] + zn * c[last + q * uls]
            zk = z
            z2n = zn * zn * iz
            for k in range(1, n - 1):
                b = np.uint64(k) * ues
                for q in range(ul):
                    s[q] += (zk + z2n) * c[b + q * uls]
                zk *= z
                z2n *= iz
            d = 1.0 - z ** (2 * n - 2)
            for q in range(ul):
                s[q] /= d
        for q in range(ul):
            c[q * uls] = s[q]
        for k in range(1, n):
            b = np.uint64(k) * ues
            for q in range(ul):
                c[b + q * uls] += z * c[b - ues + q * uls]
        g = z / (z * z - 1.0)
        for q in range(ul):
            c[last + q * uls] = g * (c[last + q * uls] + z * c[last - ues + q * uls])
        for k in range(n - 2, -1, -1):
            b = np.uint64(k) * ues
            for q in range(ul):
                c[b + q * uls] = z * (c[b + ues + q * uls] - c[b + q * uls])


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
    _nb_iir(out, h, w, w, 1, poles, s)  # along the columns, the rows side by side
    _nb_iir(out, w, 1, h, w, poles, s)  # along the rows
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
def _nb_cubic(t):
    # the four cubic B-spline weights at offsets -1 .. 2 for a fraction t in [0, 1)
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    return (
        s * s * s / 6.0,
        (4.0 - 6.0 * t2 + 3.0 * t3) / 6.0,
        (1.0 + 3.0 * t + 3.0 * t2 - 3.0 * t3) / 6.0,
        t3 / 6.0,
    )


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
def _nb_matmul6(a, b, out):
    # out = a b for (6, 6) matrices, no allocation
    for r in range(6):
        for q in range(6):
            s = 0.0
            for c in range(6):
                s += a[r, c] * b[c, q]
            out[r, q] = s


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
def _nb_cubic_at(src, rr, cc):
    # value at (rr, cc) of the cubic B-spline with coefficients src = (cfl, uw): flat,
    # rows of uw
    cfl, uw = src
    r0 = np.uint64(rr)  # rr, cc >= 1 here: truncation is the floor
    c0 = np.uint64(cc)
    r_0, r_1, r_2, r_3 = _nb_cubic(rr - np.float64(r0))
    c_0, c_1, c_2, c_3 = _nb_cubic(cc - np.float64(c0))
    q = (r0 - _U1) * uw + c0 - _U1
    a0 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
    q += uw
    a1 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
    q += uw
    a2 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
    q += uw
    a3 = c_0 * cfl[q] + c_1 * cfl[q + _U1] + c_2 * cfl[q + _U2] + c_3 * cfl[q + _U3]
    return r_0 * a0 + r_1 * a1 + r_2 * a2 + r_3 * a3


@_njit_inline
def _nb_quintic_at(src, rr, cc):
    # the same for the quintic B-spline, (rr, cc) >= 2, branch-free weights
    cfl, uw = src
    r0 = np.uint64(rr)  # rr, cc >= 2 here: truncation is the floor
    c0 = np.uint64(cc)
    r_0, r_1, r_2, r_3, r_4, r_5 = _nb_quintic(rr - np.float64(r0))
    c_0, c_1, c_2, c_3, c_4, c_5 = _nb_quintic(cc - np.float64(c0))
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
    return g


@_njit_inline
def _nb_accumulate(acc, k, g, wk, fk, x, yv, jr, sgr):
    # the Gauss-Newton sums over the points, point k added: acc = (sum w, sum g,
    # sum g^2, sum f g, sum f, sum g J (6), sum g J_s (6)); jr, sgr are the flat
    # (K * 6) steepest-descent images and (K * 2) spline gradients of the target
    sw, sg, sgg, sfg, sf, j0, j1, j2, j3, j4, j5, s0, s1, s2, s3, s4, s5 = acc
    q = np.uint64(k) * _U6
    r = np.uint64(k) * _U2
    gx = g * sgr[r]
    gy = g * sgr[r + _U1]
    return (
        sw + wk,
        sg + g,
        sgg + g * g,
        sfg + fk * g,
        sf + fk,
        j0 + g * jr[q],
        j1 + g * jr[q + _U1],
        j2 + g * jr[q + _U2],
        j3 + g * jr[q + _U3],
        j4 + g * jr[q + _U4],
        j5 + g * jr[q + _U5],
        s0 + gx,
        s1 + gx * x,
        s2 + gx * yv,
        s3 + gy,
        s4 + gy * x,
        s5 + gy * yv,
    )


@_njit_inline
def _nb_point_sums(interp, src, pts, kend, skip_unused, warp):
    # the Gauss-Newton sums (_nb_accumulate) over a target's points pts = (xi, eta,
    # weight, f, flat J, flat spline gradients), the current image sampled by
    # interp(src, row, col) at the points moved by warp = (row, col, m00, m01, m10,
    # m11); interp is a compile-time argument, so each interpolant gets its own loop
    xr, er, wr, fr, jr, sgr = pts
    r_rel, c_rel, m00, m01, m10, m11 = warp
    acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(kend):
        wk = wr[k]
        if skip_unused and wk == 0.0:
            continue
        x = xr[k]
        yv = er[k]
        g = wk * interp(src, r_rel + m10 * x + m11 * yv, c_rel + m00 * x + m01 * yv)
        acc = _nb_accumulate(acc, k, g, wk, fr[k], x, yv, jr, sgr)
    return acc


@_njit
def _nb_scratch():
    v, m = 6, (6, 6)
    return _Scratch(
        jg=np.empty(v), jgs=np.empty(v), hp=np.empty(m), bp=np.empty(v), bs=np.empty(m),
        bt=np.empty(m), tm=np.empty(m), hr=np.empty(m), br=np.empty(v), y=np.empty(v),
        dp=np.empty(v),
    )  # fmt: skip


@_njit_inline
def _nb_extent(xr, er, wr):
    # used points: their extent (a box whose warped corners bound every warped
    # point), their number and the last one (padding comes last)
    kend = 0
    x_lo = np.inf
    x_hi = -np.inf
    y_lo = np.inf
    y_hi = -np.inf
    r2max = 0.0
    n_used = 0
    for k in range(xr.shape[0]):
        if wr[k] != 0.0:
            kend = k + 1
            n_used += 1
            r2max = max(r2max, xr[k] ** 2 + er[k] ** 2)
            x_lo = min(x_lo, xr[k])
            x_hi = max(x_hi, xr[k])
            y_lo = min(y_lo, er[k])
            y_hi = max(y_hi, er[k])
    return kend, n_used, r2max, x_lo, x_hi, y_lo, y_hi


@_njit_inline
def _nb_gn_step(i, ref, out, tmp, sums, m, rad, tol):
    # one Gauss-Newton update of target i from the sums over its points (jg, jgs in
    # tmp; sums = (sw, sg, sgg, sfg, sf)): the ZNSSD system with the gain/offset
    # eliminated (Schur complement), the truncated solve, the inverse composition of
    # the warp m = (m00, m01, m02, m10, m11, m12); True when target i is done
    sw, sg, sgg, sfg, sf = sums
    m00, m01, m02, m10, m11, m12 = m
    fnorm, jsum, hess, jsum_s, jf = ref.fnorm, ref.jsum, ref.hess, ref.jsum_s, ref.jf
    basis, scale, keep = ref.basis, ref.scale, ref.keep
    p, status, zncc = out.p, out.status, out.zncc
    jg, jgs, hp, bp, bs, bt, tm = tmp.jg, tmp.jgs, tmp.hp, tmp.bp, tmp.bs, tmp.bt, tmp.tm
    hr, br, y, dp = tmp.hr, tmp.br, tmp.y, tmp.dp
    gn2 = sgg - sg * sg / sw
    if not gn2 > 1e-18:
        status[i] = FLAT
        return True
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
    _nb_matmul6(hp, bs, tm)
    _nb_matmul6(bt, tm, hr)
    for a in range(6):
        s = 0.0
        for c in range(6):
            s += bt[a, c] * bp[c]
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
        return True
    if np.sqrt(step) < tol:
        status[i] = OK
        return True
    return False


@_njit_fast
def _nb_icgn_target(cf, i, ref, out, order, max_iter, tol, tmp):
    # IC-GN of target i on its B-spline coefficients cf (h, w); tmp from _nb_scratch
    rel, xi, eta, wt, f, jac = ref.rel, ref.xi, ref.eta, ref.weight, ref.f, ref.jac
    sgrad = ref.sgrad
    p, status, n_iter = out.p, out.status, out.n_iter
    jg, jgs, bs, bt = tmp.jg, tmp.jgs, tmp.bs, tmp.bt
    h, w = cf.shape
    kk = xi.shape[1]
    half = order // 2
    lo = float(half)
    hi_r = float(h - 1 - (half + 1))
    hi_c = float(w - 1 - (half + 1))
    kend, n_used, r2max, x_lo, x_hi, y_lo, y_hi = _nb_extent(xi[i], eta[i], wt[i])
    sparse = n_used < kend  # unused points among the used ones (not from icgn_reference)
    for a in range(6):
        for b in range(6):
            bs[a, b] = ref.basis[i, a, b] / ref.scale[i, a]
            bt[b, a] = bs[a, b]
    rad = max(np.sqrt(r2max), 1.0)  # as icgn's NumPy path
    cfl = cf.reshape(h * w)
    uw = np.uint64(w)
    pts = (xi[i], eta[i], wt[i], f[i], jac[i].reshape(kk * 6), sgrad[i].reshape(kk * 2))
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
        # one point loop a B-spline order (3 or 5, checked by icgn), each with its
        # interpolant compiled in: a branch on the order inside the loop costs ~40 %
        warp = (r_rel, c_rel, m00, m01, m10, m11)
        if order == 3:
            acc = _nb_point_sums(_nb_cubic_at, (cfl, uw), pts, kend, sparse, warp)
        else:
            acc = _nb_point_sums(_nb_quintic_at, (cfl, uw), pts, kend, sparse, warp)
        for a in range(6):
            jg[a] = acc[5 + a]
            jgs[a] = acc[11 + a]
        sums = (acc[0], acc[1], acc[2], acc[3], acc[4])
        if _nb_gn_step(i, ref, out, tmp, sums, (m00, m01, m02, m10, m11, m12), rad, tol):
            return


@_njit_fast
def _nb_icgn_loop(coeffs, ref, out, order, max_iter, tol):
    # IC-GN of every target to do, on its window's B-spline coefficients coeffs[i]
    tmp = _nb_scratch()
    for i in range(coeffs.shape[0]):
        if ref.todo[i]:
            _nb_icgn_target(coeffs[i], i, ref, out, order, max_iter, tol, tmp)


@_njit_fast
def _nb_icgn_image(image, origin, side, poles, ref, out, order, max_iter, tol, stats):
    # cut each target's window from the image, prefilter it (as _nb_prefilter) and run
    # IC-GN on it while it is in cache: no (n, side, side) coefficient stack; the
    # windows' smallest, largest and mean values into stats (3, n), every target
    n = origin.shape[0]
    tmp = _nb_scratch()
    cf = np.empty((side, side))
    cfl = cf.reshape(side * side)
    sc = np.empty(side)
    for i in range(n):
        r0 = origin[i, 0]
        c0 = origin[i, 1]
        if not ref.todo[i]:  # only the window statistics
            lo, hi, mean = _nb_window_stat(image, r0, c0, side)
        else:
            lo, hi, mean = _nb_cut_prefilter(image, r0, c0, side, side, poles, cfl, sc)
            _nb_icgn_target(cf, i, ref, out, order, max_iter, tol, tmp)
        stats[0, i] = lo
        stats[1, i] = hi
        stats[2, i] = mean


@_njit_inline
def _nb_window_stat(image, r0, c0, side):
    # smallest, largest and mean value of image[r0 : r0 + side, c0 : c0 + side]
    lo = image[r0, c0]  # in the image's own dtype: 8-bit compares vectorise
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
    return float(lo), float(hi), tot / (side * side)


@_njit_fast
def _nb_window_stats(image, origin, side):
    n = origin.shape[0]
    out = np.empty((3, n))
    for i in range(n):
        out[0, i], out[1, i], out[2, i] = _nb_window_stat(image, origin[i, 0], origin[i, 1], side)
    return out[0], out[1], out[2]


class _Compiled(NamedTuple):
    prefilter: object
    icgn_loop: object
    icgn_image: object
    window_stats: object


def _compiled() -> _Compiled:
    """The compiled kernels (call only when :func:`_use_numba` says so)."""
    return _Compiled(_nb_prefilter, _nb_icgn_loop, _nb_icgn_image, _nb_window_stats)


def _use_numba(backend: str) -> bool:
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be one of ['auto', 'numba', 'numpy']; got {backend!r}")
    if backend == "numba" and _numba is None:
        raise ImportError("backend='numba' needs numba: pip install numba")
    return backend != "numpy" and _numba is not None


def has_compiled_kernels() -> bool:
    """True when numba is importable and the compiled IC-GN kernels are used."""
    return _numba is not None
