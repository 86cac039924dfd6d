"""Sub-pixel kernels against analytic ground truth (pixel-integrated synthetic dots)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import erfc

from stereotriax import subpixel as sp
from stereotriax.vocabulary import STATUS

S = STATUS["subpixel"]


def render_dots(shape, centers, radius, *, blur=1.0, affine=None, bg=40.0, contrast=160.0):
    """Dots with an erf edge integrated over each pixel (8x8 Gauss-Legendre, exact to
    1e-10 grey levels for blur >= 0.5 px); ``centers`` (m, 2) (row, col); ``affine``
    maps reference (row, col) offsets to image offsets."""
    img = np.full(shape, bg)
    a = np.eye(2) if affine is None else np.asarray(affine, float)
    ai = np.linalg.inv(a)
    x, wq = np.polynomial.legendre.leggauss(8)
    qr, qc = np.meshgrid(0.5 * x, 0.5 * x, indexing="ij")
    qw = np.outer(0.5 * wq, 0.5 * wq)
    ext = int(np.ceil((radius + 5 * blur + 2) * np.abs(a).sum(1).max()))
    for cr, cc in np.asarray(centers, float).reshape(-1, 2):
        r0, r1 = max(int(cr) - ext, 0), min(int(cr) + ext + 1, shape[0])
        c0, c1 = max(int(cc) - ext, 0), min(int(cc) + ext + 1, shape[1])
        rr, ccg = np.mgrid[r0:r1, c0:c1]
        dr = rr[..., None, None] + qr - cr
        dc = ccg[..., None, None] + qc - cc
        rho = np.hypot(ai[0, 0] * dr + ai[0, 1] * dc, ai[1, 0] * dr + ai[1, 1] * dc)
        img[r0:r1, c0:c1] += contrast * (
            0.5 * erfc((rho - radius) / (np.sqrt(2) * blur)) * qw
        ).sum((-1, -2))
    return img


SIZE, R_DOT = 48, 7.0
C0 = np.array([23.7, 24.2])
C_INT = np.rint(C0).astype(int)
RAD = 14


def crop(stack, half):
    r0, c0 = C_INT - half
    return stack[:, r0 : r0 + 2 * half + 1, c0 : c0 + 2 * half + 1], np.tile(
        [r0, c0], (len(stack), 1)
    )


def run_icgn(refs, curs, order=5, p0=None):
    rw, ro = crop(refs, RAD + order + 3)
    ref = sp.icgn_reference(rw, ro, RAD, order=order)
    cw, co = crop(curs, SIZE // 2 - 2)
    p0 = np.zeros((len(refs), 6)) if p0 is None else p0
    p, z, st, _ = sp.icgn(ref, sp.prefilter_windows(cw, order), co, p0, order=order)
    d = C0 - C_INT  # read the warp out at the dot centre
    pos = np.stack(
        [p[:, 3] + p[:, 4] * d[1] + p[:, 5] * d[0], p[:, 0] + p[:, 1] * d[1] + p[:, 2] * d[0]], 1
    )
    return pos, p, z, st, ref


def sum_grad2(blur):
    """Exact sum (dI/du)^2 of the pixel-integrated dot: central difference of the renderer."""
    h = 1e-3
    ip = render_dots((SIZE, SIZE), [C0 + np.array([0, h])], R_DOT, blur=blur)
    im = render_dots((SIZE, SIZE), [C0 - np.array([0, h])], R_DOT, blur=blur)
    return float((((ip - im) / (2 * h)) ** 2).sum())


@pytest.fixture(scope="module")
def sweep():
    frac = np.linspace(0, 1, 6)
    shifts = np.array([(a, b) for a in frac for b in frac])
    ref = render_dots((SIZE, SIZE), [C0], R_DOT, blur=0.8)
    curs = np.stack([render_dots((SIZE, SIZE), [C0 + s], R_DOT, blur=0.8) for s in shifts])
    return shifts, np.broadcast_to(ref, curs.shape).copy(), curs


def test_icgn_translation_sweep_unbiased(sweep):
    shifts, refs, curs = sweep
    pos, _, z, st, _ = run_icgn(refs, curs)
    assert (st == S.ok).all()
    # the bar: |bias| <= 0.005 px over a whole-pixel sweep (quintic B-spline)
    assert_allclose(pos, shifts, rtol=0, atol=0.005)
    assert (z > 0.999).all()


def test_biquadratic_sweep_pixel_locking_bounded(sweep):
    shifts, refs, curs = sweep
    r = RAD
    t = refs[:, C_INT[0] - r : C_INT[0] + r + 1, C_INT[1] - r : C_INT[1] + r + 1]
    w = curs[:, C_INT[0] - r - 2 : C_INT[0] + r + 3, C_INT[1] - r - 2 : C_INT[1] + r + 3]
    shift, _, st = sp.biquadratic(t, w)
    assert (st == S.ok).all()
    err = shift - shifts
    # ALGORITHMS.md: S-shaped pixel-locking bias of 0.01-0.07 px; zero at 0 and 0.5 px
    assert np.abs(err).max() < 0.07
    half = np.isclose(shifts % 0.5, 0).all(axis=1)
    assert_allclose(err[half], 0, atol=1e-3)


def test_icgn_recovers_affine_deformation():
    a = np.array([[1.08, 0.03], [-0.02, 0.96]])  # (row, col) offsets -> image offsets
    shift = np.array([0.4, -0.7])
    ref = render_dots((SIZE, SIZE), [C0], R_DOT, blur=1.0)[None]
    cur = render_dots((SIZE, SIZE), [C0 + shift], R_DOT, blur=1.0, affine=a)[None]
    pos, p, _, st, _ = run_icgn(ref, cur)
    assert st[0] == S.ok
    assert_allclose(pos[0], shift, rtol=0, atol=0.005)
    # p = (u, u_x, u_y, v, v_x, v_y); u is the column: u_x = a[1,1]-1, u_y = a[1,0], ...
    # the stretch and the shear are recovered; the rotation of a round dot is not
    # observable and is deliberately left out of the Gauss-Newton steps
    ux, uy, vx, vy = p[0, [1, 2, 4, 5]]
    assert_allclose([ux, vy], [a[1, 1] - 1, a[0, 0] - 1], rtol=0, atol=2e-3)
    assert_allclose(0.5 * (uy + vx), 0.5 * (a[1, 0] + a[0, 1]), rtol=0, atol=2e-3)


def test_icgn_scatter_at_the_cramer_rao_bound(rng):
    sigma, blur, m = 2.0, 1.0, 300
    ref0 = render_dots((SIZE, SIZE), [C0], R_DOT, blur=blur)
    cur0 = render_dots((SIZE, SIZE), [C0 + np.array([0.25, 0.35])], R_DOT, blur=blur)
    refs = ref0 + rng.normal(0, sigma, (m, SIZE, SIZE))
    curs = cur0 + rng.normal(0, sigma, (m, SIZE, SIZE))
    pos, _, _, st, _ = run_icgn(refs, curs)
    assert (st == S.ok).all()
    crb = np.sqrt(2) * sigma / np.sqrt(sum_grad2(blur))
    ratio = pos[:, 1].std() / crb
    # the std of 300 samples is known to +/-4 % (1 sigma): 0.85..1.2 is the bound
    # within sampling error, and 1.2 is the bar
    assert 0.85 < ratio < 1.2
    assert abs(pos[:, 1].mean() - 0.35) < 4 * crb / np.sqrt(m) + 0.002


def test_icgn_flags_flat_and_out_of_window():
    flat = np.full((2, SIZE, SIZE), 50.0)
    dot = render_dots((SIZE, SIZE), [C0], R_DOT)
    rw, ro = crop(flat, RAD + 8)
    ref = sp.icgn_reference(rw, ro, RAD)
    assert (ref.status == S.flat).all()
    refs = np.stack([dot, dot])
    p0 = np.zeros((2, 6))
    p0[1, 0] = 40.0  # start far outside the window
    _, p, _, st, _ = run_icgn(refs, refs, p0=p0)
    assert st[0] == S.ok and st[1] == S.out_of_window
    assert np.isnan(p[1]).all()


def test_fit_quadric_peak_exact_on_a_quadric():
    # c = 1 - 0.3 (x - 0.2)^2 - 0.2 (y + 0.35)^2 + 0.05 (x - 0.2)(y + 0.35)
    y, x = np.mgrid[-1:2, -1:2]
    c = 1 - 0.3 * (x - 0.2) ** 2 - 0.2 * (y + 0.35) ** 2 + 0.05 * (x - 0.2) * (y + 0.35)
    off, peak, st = sp.fit_quadric_peak(c[None])
    assert st[0] == S.ok
    assert_allclose(off[0], [-0.35, 0.2], rtol=0, atol=1e-12)
    assert_allclose(peak[0], 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "surface",
    [
        lambda x, y: x**2 - y**2,  # saddle
        lambda x, y: x**2 + y**2,  # minimum
        lambda x, y: 0 * x,  # flat
        lambda x, y: -(x**2),  # ridge: no maximum in y
    ],
)
def test_fit_quadric_rejects_surfaces_without_maximum(surface):
    y, x = np.mgrid[-1:2, -1:2].astype(float)
    off, peak, st = sp.fit_quadric_peak(surface(x, y)[None])
    assert st[0] == S.no_maximum
    assert np.isnan(off).all() and np.isnan(peak).all()


def test_fit_quadric_flags_peak_outside_the_patch():
    y, x = np.mgrid[-1:2, -1:2].astype(float)
    _, _, st = sp.fit_quadric_peak((-((x - 1.8) ** 2) - y**2)[None])
    assert st[0] == S.peak_outside


def test_biquadratic_flags_peak_at_search_border():
    dot = render_dots((SIZE, SIZE), [C0], R_DOT)
    far = render_dots((SIZE, SIZE), [C0 + np.array([0, 2.6])], R_DOT)
    r = RAD
    t = dot[None, C_INT[0] - r : C_INT[0] + r + 1, C_INT[1] - r : C_INT[1] + r + 1]
    w = far[None, C_INT[0] - r - 2 : C_INT[0] + r + 3, C_INT[1] - r - 2 : C_INT[1] + r + 3]
    shift, _, st = sp.biquadratic(t, w)
    assert st[0] == S.peak_outside and np.isnan(shift).all()


def test_ptv_centroid_nearest_blob_and_polarity():
    img = render_dots((SIZE, 2 * SIZE), [C0, C0 + np.array([0, 40])], R_DOT)
    win = img[None, :, :]
    # prediction near the second dot picks the second dot
    cen, area, st = sp.ptv_centroids(win, np.array([[C0[0], C0[1] + 37]]), np.array([1.0]))
    assert st[0] == S.ok
    # binarised centroid: the paper's +/-0.3 px
    assert_allclose(cen[0], C0 + np.array([0, 40]), rtol=0, atol=0.3)
    assert abs(area[0] - np.pi * R_DOT**2) < 0.15 * np.pi * R_DOT**2
    # dark dots on a bright background with polarity -1
    dark = 255 - img
    cen2, _, st2 = sp.ptv_centroids(dark[None], np.array([C0]), np.array([-1.0]))
    assert st2[0] == S.ok
    assert_allclose(cen2[0], C0, rtol=0, atol=0.3)
    # a flat window has no blob
    _, _, st3 = sp.ptv_centroids(np.full((1, 20, 20), 7.0), np.array([[10.0, 10.0]]), np.ones(1))
    assert st3[0] == S.no_blob


def test_extract_windows_flags_outside():
    img = np.arange(100.0).reshape(10, 10)
    win, org, inside = sp.extract_windows(img, np.array([[5, 5], [1, 8]]), 2)
    assert inside.tolist() == [True, False]
    assert_allclose(win[0], img[3:8, 3:8])
    assert_allclose(win[1], img[org[1, 0] : org[1, 0] + 5, org[1, 1] : org[1, 1] + 5])


@pytest.mark.skipif(not sp.has_compiled_kernels(), reason="numba not installed")
@pytest.mark.parametrize("order", [3, 5])
def test_compiled_and_numpy_backends_agree(rng, order):
    a = np.array([[1.03, 0.01], [0.0, 0.98]])
    ref0 = render_dots((SIZE, SIZE), [C0], R_DOT)
    cur0 = render_dots((SIZE, SIZE), [C0 + np.array([0.3, -0.6])], R_DOT, affine=a)
    refs = ref0 + rng.normal(0, 2, (20, SIZE, SIZE))
    curs = cur0 + rng.normal(0, 2, (20, SIZE, SIZE))
    rw, ro = crop(refs, RAD + order + 3)
    ref = sp.icgn_reference(rw, ro, RAD, order=order)
    cw, co = crop(curs, SIZE // 2 - 2)
    ca = sp.prefilter_windows(cw, order, backend="numpy")
    cb = sp.prefilter_windows(cw, order, backend="numba")
    assert_allclose(ca, cb, rtol=0, atol=1e-8)
    ra = sp.icgn(ref, ca, co, np.zeros((20, 6)), order=order, backend="numpy")
    rb = sp.icgn(ref, cb, co, np.zeros((20, 6)), order=order, backend="numba")
    assert (ra[2] == S.ok).all() and (ra[2] == rb[2]).all()
    assert_allclose(ra[0], rb[0], rtol=0, atol=1e-9)
    assert_allclose(ra[1], rb[1], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="backend must be one of"):
        sp.prefilter_windows(cw, order, backend="gpu")


@pytest.mark.skipif(not sp.has_compiled_kernels(), reason="numba not installed")
@pytest.mark.parametrize("order", [3, 5])
@pytest.mark.parametrize("dtype", [np.uint8, np.float64])
def test_icgn_image_equals_windows_then_icgn(rng, order, dtype):
    """The fused kernel (cut, prefilter, IC-GN in one pass) against the NumPy/SciPy
    reference path, on a frame with several dots, one of them too near the border."""
    a = np.array([[1.02, 0.0], [0.01, 0.99]])
    centers = np.array([[30.3, 31.6], [30.8, 90.2], [88.1, 60.4], [9.0, 100.0]])
    shape, shift = (120, 128), np.array([0.4, -0.7])
    ref_img = render_dots(shape, centers, R_DOT) + rng.normal(0, 2, shape)
    cur_img = render_dots(shape, centers + shift, R_DOT, affine=a)
    cur_img = np.clip(np.rint(cur_img + rng.normal(0, 2, shape)), 0, 255).astype(dtype)
    hw = RAD + order + 3
    rwin, rorg, _ = sp.extract_windows(ref_img, np.rint(centers).astype(int), hw)
    ref = sp.icgn_reference(rwin, rorg, RAD, order=order)
    half = RAD + 5
    org, inside = sp.window_origins(shape, np.rint(centers + shift).astype(int), half)
    assert inside.tolist() == [True, True, True, False]
    p0 = np.zeros((len(centers), 6))
    p0[:, 0], p0[:, 3] = -0.7, 0.4
    kw = {"order": order, "active": inside}
    pa, za, sa, ia, (loa, hia, mea) = sp.icgn_image(
        ref, cur_img, org, half, p0, backend="numpy", **kw
    )
    pb, zb, sb, ib, (lob, hib, meb) = sp.icgn_image(
        ref, cur_img, org, half, p0, backend="numba", **kw
    )
    assert (sa[:3] == S.ok).all() and (sa == sb).all() and (ia == ib).all()
    assert_allclose(pa, pb, rtol=0, atol=1e-9)
    assert_allclose(za, zb, rtol=0, atol=1e-9)
    # the window statistics, for every target (the one outside the frame too)
    win, _, _ = sp.extract_windows(cur_img, org + half, half)
    for got in ((loa, hia, mea), (lob, hib, meb)):
        assert_allclose(got[0], win.min((1, 2)), rtol=0, atol=1e-12)
        assert_allclose(got[1], win.max((1, 2)), rtol=0, atol=1e-12)
        assert_allclose(got[2], win.mean((1, 2)), rtol=0, atol=1e-9)
    assert_allclose(sp.window_stats(cur_img, org, half)[2], mea, rtol=0, atol=1e-9)
    # and the same as icgn on the windows cut the usual way
    pc = sp.icgn(ref, sp.prefilter_windows(win, order), org, p0, **kw)[0]
    assert_allclose(pc, pb, rtol=0, atol=1e-9)


def test_cramer_rao_bound_formula():
    assert_allclose(sp.cramer_rao_bound(400.0, 2.0), np.sqrt(2) * 2 / 20)
    assert_allclose(sp.cramer_rao_bound(400.0, 2.0, images=1), 0.1)


def test_icgn_converges_quadratically_with_central_difference_gradients(sweep):
    # the estimate uses the reference's central differences, the Gauss-Newton matrix
    # the interpolant's own derivative: few iterations to 1e-6 px from up to 1 px away
    # on sharp dots (measured 4; with J^T J of the central differences alone, 9, and
    # 20 and more on the rendered series of test_tracking's 15 % strain test)
    _, refs, curs = sweep
    order = 5
    rw, ro = crop(refs, RAD + order + 3)
    cw, co = crop(curs, SIZE // 2 - 2)
    out = {}
    for gradient in ("central", "spline"):
        ref = sp.icgn_reference(rw, ro, RAD, order=order, gradient=gradient)
        p, _, st, n_iter = sp.icgn(
            ref, sp.prefilter_windows(cw, order), co, np.zeros((len(refs), 6)), tol=1e-6
        )
        assert (st == S.ok).all()
        out[gradient] = (p, n_iter)
    assert out["central"][1].max() <= out["spline"][1].max() + 1 <= 7
    # the two test functions give estimates within a few 1e-4 px on these dots
    assert_allclose(out["central"][0][:, [0, 3]], out["spline"][0][:, [0, 3]], atol=1e-3)


def test_icgn_reference_refuses_unknown_options():
    win = np.zeros((2, 31, 31))
    for kw, name in (({"pixels": "some"}, "pixels"), ({"gradient": "sobel"}, "gradient")):
        with pytest.raises(ValueError, match=name):
            sp.icgn_reference(win, np.zeros((2, 2), int), 10, **kw)


def test_edge_pixels_leave_out_the_neighbours_cut_by_the_subset():
    # a 5 px dot among neighbours 12 px away (the real photographs' spacing, 2.4
    # diameters): a subset of half side 9 holds the tails of the four nearest
    # neighbours' edges and cuts them. The edge mask keeps the central dot's edge only,
    # so the neighbours change no estimate: the crowded dot's errors over a sweep of
    # shifts equal the lone dot's (with the neighbours' cut tails in, the bias on
    # real photographs binned to such dots was 0.009 px, benchmarks/subpixel_real.py)
    size, r_dot, pitch, radius, order = 48, 2.5, 12.0, 9, 5
    c0 = np.array([23.6, 24.3])
    ci = np.rint(c0).astype(int)
    offs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]) * pitch
    frac = np.linspace(0, 1, 6)
    shifts = np.array([(a, b) for a in frac for b in frac])
    pos = {}
    for name, centres in (("crowded", c0 + offs), ("alone", c0[None])):
        ref = render_dots((size, size), centres, r_dot, blur=0.35)
        curs = np.stack([render_dots((size, size), centres + s, r_dot, blur=0.35) for s in shifts])
        half = radius + order + 3
        n = len(shifts)
        win = ref[ci[0] - half : ci[0] + half + 1, ci[1] - half : ci[1] + half + 1]
        rw = np.broadcast_to(win, (n, *win.shape))
        rr = sp.icgn_reference(rw, np.tile(ci - half, (n, 1)), radius, order=order)
        dist = np.hypot(rr.xi, rr.eta)[rr.weight > 0]
        assert dist.max() <= r_dot + 5  # the dot's edge band only: no neighbour pixel
        assert dist.min() <= 1.5  # ... and the whole of it (the dot's interior included)
        hc = size // 2 - 2
        cw = curs[:, ci[0] - hc : ci[0] + hc + 1, ci[1] - hc : ci[1] + hc + 1]
        coeffs = sp.prefilter_windows(cw, order)
        p, _, st, _ = sp.icgn(rr, coeffs, np.tile(ci - hc, (n, 1)), np.zeros((n, 6)), order=order)
        assert (st == S.ok).all()
        d = c0 - ci
        pos[name] = np.stack(
            [p[:, 3] + p[:, 4] * d[1] + p[:, 5] * d[0], p[:, 0] + p[:, 1] * d[1] + p[:, 2] * d[0]],
            axis=1,
        )
    assert_allclose(pos["crowded"], pos["alone"], rtol=0, atol=2e-4)
    assert_allclose(pos["alone"], shifts, rtol=0, atol=0.01)
