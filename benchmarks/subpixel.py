"""Sub-pixel precision benchmark: bias curves and scatter against the Cramér-Rao bound.

Synthetic dots (radius R_DOT px, erf edge of width ``blur``, integrated exactly over
each pixel by 8x8 Gauss-Legendre quadrature: the integrand is smooth, 8 and 16 nodes
agree to 1e-11 grey levels) are shifted by known sub-pixel amounts swept over a
whole pixel in both axes (11 x 11 shifts). For each edge sharpness:

* bias: noise-free pairs, error = estimate - true shift, for every method;
* scatter: N_PAIRS pairs per noise level, each with its *own* noisy reference and
  noisy current image (independent Gaussian noise in both, float images), the
  current one at a shift drawn from the sweep (the slow peers: the first N_PEER
  pairs, middle noise level only). The standard deviation of (error - noise-free
  bias at that shift) is compared with the Cramér-Rao bound of the pair: the shift
  is the difference of two positions, each estimated from one noisy image of a
  known pattern, ``var >= sigma^2 / I_ref + sigma^2 / I_cur``, with
  ``I = sum (dI/du)^2`` the Fisher information of the noise-free pixel-integrated
  image at its own sub-pixel position (central difference of the renderer, not of
  the code under test), summed over the pixels of the correlation subset (the dot
  lies wholly inside it: the whole image gives the same sum). The ratio is
  ``sqrt(mean(err^2) / mean(bound^2))`` over the pairs, printed with its 95 %
  sampling interval.

  An earlier version drew only 24 reference noises, each shared by 11 pairs, so the
  reference half of the variance was sampled 24 times and std/CRB scattered by
  +/- 0.15 (0.91-1.18 for the same method, 0.92-0.94 for IC-GN at low noise: no
  estimator beat the bound, the bound was sampled badly); with independent pairs
  IC-GN's ratios are 0.98-1.05 at every blur and noise level, at the bound within
  about their +/- 0.04 sampling interval. (The bi-quadratic fit's ratio rises at low
  noise on sharp dots: its steep pixel-locking bias curve amplifies the noise.)

Methods: PTV binarised centroid, biquadratic, icgn (quintic B-spline, the tracker's
default) and icgn_cubic, and
peers on the same images in the same run: ``trackpy.locate`` (its iterative
centroid refinement), ``skimage.registration.phase_cross_correlation`` with
``upsample_factor=100`` (returns the negative shift), and ``pyidi``'s
Lucas-Kanade (translation-only, cubic spline) when it is installed.

Run: ``python benchmarks/subpixel.py`` (a few minutes on one core).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings

import numpy as np
from scipy.special import erfc

from stereotriax import subpixel as sp

R_DOT = 10.0
SIZE = 64
CENTER = np.array([31.7, 32.2])  # (row, col) of the reference dot
BACKGROUND, CONTRAST = 40.0, 160.0
N_PAIRS = 1210  # independent noisy pairs per noise level (10 per shift of the sweep)
N_PEER = 132  # pairs given to the slow peers (trackpy, phase_xcorr, pyidi)
PEERS = ("trackpy", "phase_xcorr", "pyidi_lk")


def render_dots(shape, centers, radius, *, blur=1.0, affine=None, nodes=8):
    """Pixel-integrated dots; ``centers`` (m, 2) as (row, col); ``affine`` (2, 2) maps
    reference offsets (row, col) to image offsets; profile 0.5 erfc((rho - r)/(sqrt2 blur)).
    """
    h, w = shape
    img = np.full(shape, BACKGROUND)
    a = np.eye(2) if affine is None else np.asarray(affine, float)
    ainv = np.linalg.inv(a)
    x, wq = np.polynomial.legendre.leggauss(nodes)
    x, wq = 0.5 * x, 0.5 * wq
    qr, qc = np.meshgrid(x, x, indexing="ij")
    qw = np.outer(wq, wq)
    ext = int(np.ceil((radius + 5 * blur + 2) * np.abs(a).sum(1).max()))
    for cr, cc in np.asarray(centers, float).reshape(-1, 2):
        r0, r1 = max(int(cr) - ext, 0), min(int(cr) + ext + 1, h)
        c0, c1 = max(int(cc) - ext, 0), min(int(cc) + ext + 1, w)
        if r0 >= r1 or c0 >= c1:
            continue
        rr, cc_ = np.mgrid[r0:r1, c0:c1]
        dr = rr[..., None, None] + qr - cr
        dc = cc_[..., None, None] + qc - cc
        er = ainv[0, 0] * dr + ainv[0, 1] * dc
        ec = ainv[1, 0] * dr + ainv[1, 1] * dc
        prof = 0.5 * erfc((np.hypot(er, ec) - radius) / (np.sqrt(2) * blur))
        img[r0:r1, c0:c1] += CONTRAST * (prof * qw).sum((-1, -2))
    return img


# --- methods: (refs (m, S, S), curs (m, S, S)) -> estimated shifts (m, 2) (row, col) -----


def m_ptv(refs, curs):
    pol = np.ones(len(refs))
    pred = np.tile(CENTER, (len(refs), 1))
    a, _, _ = sp.ptv_centroids(refs, pred, pol)
    b, _, _ = sp.ptv_centroids(curs, pred, pol)
    return b - a


RADIUS = int(np.ceil(1.2 * R_DOT + 5))
C_INT = np.rint(CENTER).astype(int)


def m_biquadratic(refs, curs, search=2):
    r = RADIUS
    sl = slice(C_INT[0] - r, C_INT[0] + r + 1), slice(C_INT[1] - r, C_INT[1] + r + 1)
    s2 = (
        slice(C_INT[0] - r - search, C_INT[0] + r + search + 1),
        slice(C_INT[1] - r - search, C_INT[1] + r + search + 1),
    )
    shift, _, _ = sp.biquadratic(refs[:, sl[0], sl[1]], curs[:, s2[0], s2[1]])
    return shift


def crop(stack, center, half):
    """Windows of half side ``half`` about ``center`` in every image of a stack."""
    r0, c0 = center[0] - half, center[1] - half
    win = stack[:, r0 : r0 + 2 * half + 1, c0 : c0 + 2 * half + 1]
    return win, np.tile([r0, c0], (len(stack), 1)), None


def m_icgn(refs, curs, order=5):
    m = len(refs)
    half = (SIZE - 1) // 2
    rw, ro, _ = crop(refs, C_INT, RADIUS + order + 3)
    ref = sp.icgn_reference(rw, ro, RADIUS, order=order)
    cw, co, _ = crop(curs, C_INT, half - 1)
    coeffs = sp.prefilter_windows(cw, order)
    p, _, _, _ = sp.icgn(ref, coeffs, co, np.zeros((m, 6)), order=order)
    d = CENTER - C_INT
    return np.stack(
        [p[:, 3] + p[:, 4] * d[1] + p[:, 5] * d[0], p[:, 0] + p[:, 1] * d[1] + p[:, 2] * d[0]],
        axis=1,
    )


def m_icgn3(refs, curs):
    return m_icgn(refs, curs, order=3)


def m_trackpy(refs, curs):
    import trackpy

    trackpy.quiet()
    diam = int(2 * (R_DOT + 3)) | 1

    def loc(img):
        f = trackpy.locate(img, diam, preprocess=False, max_iterations=10)
        if len(f) == 0:
            return np.array([np.nan, np.nan])
        d = np.hypot(f.y - CENTER[0], f.x - CENTER[1]).to_numpy()
        i = int(np.argmin(d))
        return np.array([f.y.iloc[i], f.x.iloc[i]])

    return np.array([loc(c) - loc(r) for r, c in zip(refs, curs, strict=True)])


def m_pcc(refs, curs):
    from skimage.registration import phase_cross_correlation

    out = []
    for r, c in zip(refs, curs, strict=True):
        shift, _, _ = phase_cross_correlation(r, c, upsample_factor=100)
        out.append(-shift)  # it returns the shift registering c onto r: the negative
    return np.array(out)


def m_pyidi(refs, curs, groups):
    """pyidi Lucas-Kanade; ``groups``: indices of pairs sharing one reference image."""
    import pyidi

    out = np.full((len(refs), 2), np.nan)
    with tempfile.TemporaryDirectory() as tmp:
        for g in groups:
            video = np.concatenate([refs[g[:1]], curs[g]], axis=0)
            vr = pyidi.VideoReader(video, root=tmp)
            lk = pyidi.LucasKanade(vr)
            lk.set_points(np.array([C_INT]))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                lk.configure(
                    roi_size=(2 * RADIUS + 1, 2 * RADIUS + 1),
                    int_order=3,
                    verbose=0,
                    show_pbar=False,
                    processes=1,
                    tol=1e-8,
                    max_nfev=50,
                )
                disp = (
                    lk.get_displacements(autosave=False)
                    if hasattr(lk, "get_displacements")
                    else None
                )
                if disp is None:
                    lk.calculate_displacements()
                    disp = lk.displacements
            out[g] = np.asarray(disp)[0, 1:, :]
    return out


def fisher_sums(blur, shift=(0.0, 0.0), h=1e-3):
    """``(sum f_col^2, sum f_row^2)`` of the noise-free dot at ``CENTER + shift``.

    ``f`` is the derivative of the pixel-integrated image with respect to the dot's
    position (central difference of the renderer), summed over the correlation
    subset (half side RADIUS about the reference centre, shifted with the dot).
    """
    c = CENTER + np.asarray(shift, float)
    ci = np.rint(c).astype(int)
    sl = np.s_[ci[0] - RADIUS : ci[0] + RADIUS + 1, ci[1] - RADIUS : ci[1] + RADIUS + 1]
    out = []
    for e in (np.array([0, h]), np.array([h, 0])):
        ip = render_dots((SIZE, SIZE), [c + e], R_DOT, blur=blur)
        im = render_dots((SIZE, SIZE), [c - e], R_DOT, blur=blur)
        out.append(float((((ip - im) / (2 * h))[sl] ** 2).sum()))
    return out


def fisher_sums_whole(blur, h=1e-3):
    """As :func:`fisher_sums` at zero shift, summed over the whole image."""
    out = []
    for e in (np.array([0, h]), np.array([h, 0])):
        ip = render_dots((SIZE, SIZE), [CENTER + e], R_DOT, blur=blur)
        im = render_dots((SIZE, SIZE), [CENTER - e], R_DOT, blur=blur)
        out.append(float((((ip - im) / (2 * h)) ** 2).sum()))
    return out


def main(argv=None):
    warnings.filterwarnings("ignore", message=".*inplace keyword.*")  # pandas, inside trackpy
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blurs", type=float, nargs="+", default=[0.6, 1.0, 1.5])
    ap.add_argument("--noises", type=float, nargs="+", default=[0.5, 2.0, 5.0])
    ap.add_argument("--no-pyidi", action="store_true")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(20261213)
    methods = {
        "ptv": m_ptv,
        "biquadratic": m_biquadratic,
        "icgn": m_icgn,
        "icgn_cubic": m_icgn3,
        "trackpy": m_trackpy,
        "phase_xcorr": m_pcc,
    }
    have_pyidi = False
    if not args.no_pyidi:
        try:
            import pyidi  # noqa: F401

            have_pyidi = True
        except ImportError as exc:
            print(f"pyidi not available ({exc}); skipped")
    t_start = time.perf_counter()
    frac = np.linspace(0.0, 1.0, 11)
    shifts = np.array([(a, b) for a in frac for b in frac])  # (121, 2) (row, col)
    summary = []
    for blur in args.blurs:
        ref0 = render_dots((SIZE, SIZE), [CENTER], R_DOT, blur=blur)
        curs0 = np.stack(
            [render_dots((SIZE, SIZE), [CENTER + s], R_DOT, blur=blur) for s in shifts]
        )
        refs0 = np.broadcast_to(ref0, curs0.shape).copy()
        fis = np.array([fisher_sums(blur, sh) for sh in shifts])  # (121, 2) (col, row)
        fis0 = np.array(fisher_sums(blur))
        sfx, sfy = fis0
        whole = fisher_sums_whole(blur)
        print(f"\n=== blur {blur} px (dot radius {R_DOT} px, contrast {CONTRAST:g}) ===")
        print(
            f"sum f_u^2 = {sfx:.6g}, sum f_v^2 = {sfy:.6g} over the subset "
            f"(whole image {whole[0]:.6g}, {whole[1]:.6g}); over the sweep's shifts "
            f"{fis[:, 0].min():.6g} .. {fis[:, 0].max():.6g}"
        )
        bias = {}
        timing = {}
        for name, fn in methods.items():
            t0 = time.perf_counter()
            bias[name] = fn(refs0, curs0) - shifts
            timing[name] = time.perf_counter() - t0
        if have_pyidi:
            t0 = time.perf_counter()
            try:
                bias["pyidi_lk"] = m_pyidi(refs0, curs0, [np.arange(len(shifts))]) - shifts
            except Exception as exc:  # a peer failing must not stop the benchmark
                print(f"pyidi failed: {exc!r}")
                have_pyidi = False
            timing["pyidi_lk"] = time.perf_counter() - t0
        names = list(bias)
        # bias curves along u (v shift 0) and along v (u shift 0)
        along_u = np.flatnonzero(shifts[:, 0] == 0)
        along_v = np.flatnonzero(shifts[:, 1] == 0)
        print("\nbias curve along u (error in u, px) vs fractional u shift, v shift = 0")
        print("shift  " + " ".join(f"{n:>11s}" for n in names))
        for i in along_u:
            print(f"{shifts[i, 1]:5.2f}  " + " ".join(f"{bias[n][i, 1]:+11.5f}" for n in names))
        print("\nbias curve along v (error in v, px) vs fractional v shift, u shift = 0")
        for i in along_v:
            print(f"{shifts[i, 0]:5.2f}  " + " ".join(f"{bias[n][i, 0]:+11.5f}" for n in names))
        print("\nmax |bias| over the 11x11 sweep (u, v) px:")
        for n in names:
            b = np.nanmax(np.abs(bias[n]), axis=0)
            fails = int(np.isnan(bias[n]).any(axis=1).sum())
            print(f"  {n:12s} u {b[1]:.5f}  v {b[0]:.5f}  failures {fails}")
        # scatter: independent noisy pairs, the shift drawn from the sweep
        idx = np.tile(np.arange(len(shifts)), N_PAIRS // len(shifts) + 1)[:N_PAIRS]
        rng.shuffle(idx)
        for sigma in args.noises:
            # per-pair bound: two positions, each from one noisy image of a known pattern
            bnd2 = sigma**2 * (1 / fis0[None] + 1 / fis[idx])  # (pairs, 2) (u, v)
            refs = ref0[None] + rng.normal(0, sigma, (len(idx), SIZE, SIZE))
            curs = curs0[idx] + rng.normal(0, sigma, (len(idx), SIZE, SIZE))
            crb_u, crb_v = np.sqrt(bnd2.mean(axis=0))
            print(
                f"\nnoise sigma {sigma} grey levels: CRB (two noisy images) "
                f"u {crb_u:.5f} v {crb_v:.5f} px; {len(idx)} independent pairs"
            )
            print(
                "  method        std_u    std_v   std/CRB u  std/CRB v  (95 % interval)"
                "   rms_u    fails  pairs"
            )
            peer_sigma = args.noises[len(args.noises) // 2]
            for n in names:
                rows = np.arange(len(idx))
                if n in PEERS:  # slow peers: the middle noise level, first N_PEER pairs
                    if sigma != peer_sigma:
                        continue
                    rows = rows[:N_PEER]
                if n == "pyidi_lk":
                    est = m_pyidi(refs[rows], curs[rows], [[r] for r in rows])
                else:
                    est = methods[n](refs[rows], curs[rows])
                err = est - shifts[idx[rows]] - bias[n][idx[rows]]
                fails = int(np.isnan(err).any(axis=1).sum())
                good = np.isfinite(err).all(axis=1)
                sd = np.sqrt(np.mean(err[good] ** 2, axis=0))
                ratio = sd / np.sqrt(bnd2[rows][good].mean(axis=0))
                half = 1.96 / np.sqrt(2 * max(good.sum() - 1, 1))
                rms = np.sqrt(np.nanmean((est - shifts[idx[rows]])[:, 1] ** 2))
                print(
                    f"  {n:12s} {sd[1]:.5f}  {sd[0]:.5f}  "
                    f"{ratio[1]:8.3f}  {ratio[0]:8.3f}   (+/- {half * ratio.mean():.3f})"
                    f"    {rms:.5f}  {fails:5d}  {len(rows)}"
                )
                summary.append((blur, sigma, n, ratio[1], ratio[0]))
        print(
            "\nnoise-free time per 121 pairs (s): "
            + ", ".join(f"{k} {v:.2f}" for k, v in timing.items())
        )
    worst = {}
    for _blur, _sigma, n, ru, rv in summary:
        worst[n] = max(worst.get(n, 0), ru, rv)
    print(
        "\nworst std/CRB over blurs and noises: "
        + ", ".join(f"{k} {v:.2f}" for k, v in worst.items())
    )
    print(f"total {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
