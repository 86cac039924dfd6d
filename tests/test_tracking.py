"""HybridTracker on synthetic dot series with known motion (analytic ground truth)."""

import logging
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose
from scipy.special import erfc

from stereotriax import _ptv_step
from stereotriax import subpixel as sp
from stereotriax.errors import ImageReadError, TrackingError
from stereotriax.tracking import HybridTracker
from stereotriax.vocabulary import STATUS

T = STATUS["tracking"]
F = STATUS["frame"]
R_DOT, PITCH, SHAPE = 7.0, 26.0, (180, 180)


def render(centers, *, affine=None, blur=1.0, noise=0.0, rng=None, bg=40.0, contrast=160.0):
    """Pixel-integrated erf-edged dots (8x8 Gauss-Legendre per pixel); (row, col) centres;
    ``affine`` (2, 2) maps reference (row, col) offsets to image offsets."""
    img = np.full(SHAPE, bg)
    a = np.eye(2) if affine is None else np.asarray(affine, float)
    ai = np.linalg.inv(a)
    x, wq = np.polynomial.legendre.leggauss(8)
    qr, qc = np.meshgrid(0.5 * x, 0.5 * x, indexing="ij")
    qw = np.outer(0.5 * wq, 0.5 * wq)
    ext = int(np.ceil((R_DOT + 5 * blur + 2) * np.abs(a).sum(1).max()))
    for cr, cc in np.asarray(centers, float).reshape(-1, 2):
        r0, r1 = max(int(cr) - ext, 0), min(int(cr) + ext + 1, SHAPE[0])
        c0, c1 = max(int(cc) - ext, 0), min(int(cc) + ext + 1, SHAPE[1])
        if r0 >= r1 or c0 >= c1:
            continue
        rr, ccg = np.mgrid[r0:r1, c0:c1]
        dr = rr[..., None, None] + qr - cr
        dc = ccg[..., None, None] + qc - cc
        rho = np.hypot(ai[0, 0] * dr + ai[0, 1] * dc, ai[1, 0] * dr + ai[1, 1] * dc)
        prof = 0.5 * erfc((rho - R_DOT) / (np.sqrt(2) * blur))
        img[r0:r1, c0:c1] += contrast * (prof * qw).sum((-1, -2))
    if noise:
        img = img + rng.normal(0, noise, SHAPE)
    return img


@pytest.fixture(scope="module")
def grid():
    g = np.random.default_rng(7)
    rr, cc = np.mgrid[0:5, 0:5]
    centre = np.array([SHAPE[0] / 2, SHAPE[1] / 2])
    pos = np.stack([rr.ravel(), cc.ravel()], 1) * PITCH - 2 * PITCH + centre
    pos = pos + g.uniform(-0.5, 0.5, pos.shape)  # sub-pixel start positions
    return pos, rr.ravel(), cc.ravel(), centre


def start_ds(pos, rows, cols):
    n = len(pos)
    return xr.Dataset(
        {
            "u": ("target", pos[:, 1]),
            "v": ("target", pos[:, 0]),
            "area": ("target", np.full(n, np.pi * R_DOT**2)),
            "circularity": ("target", np.ones(n)),
            "kind": ("target", np.zeros(n, np.int8)),
        },
        coords={"target": np.arange(n), "row": ("target", rows), "col": ("target", cols)},
    )


def crb(sigma, blur=1.0):
    """sqrt(2) sigma / sqrt(sum f_u^2), sum from the renderer's exact derivative."""
    c = np.array([[SHAPE[0] / 2 + 0.3, SHAPE[1] / 2 + 0.2]])
    h = 1e-3
    e = np.array([0, h])
    d = (render(c + e, blur=blur) - render(c - e, blur=blur)) / (2 * h)
    return np.sqrt(2) * sigma / np.sqrt((d**2).sum())


def errors(ds, truth):
    return ds.u.values - truth[..., 1], ds.v.values - truth[..., 0]


def test_stationary_series_zero_motion_and_scatter_at_bound(grid, rng):
    pos, rows, cols, _ = grid
    sigma, n_t = 2.0, 8
    clean = render(pos)
    frames = [clean + rng.normal(0, sigma, SHAPE) for _ in range(n_t)]
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    du = ds.u.values[1:] - ds.u.values[0]  # displacement from frame 0: two noisy images
    dv = ds.v.values[1:] - ds.v.values[0]
    bound = crb(sigma)
    m = du.size
    # zero mean motion within 4 standard errors
    assert abs(du.mean()) < 4 * bound / np.sqrt(m) * 2  # x2: frames share frame 0's noise
    assert abs(dv.mean()) < 4 * bound / np.sqrt(m) * 2
    # the scatter of the displacement is the two-image Cramer-Rao bound: with 175
    # samples (25 targets x 7 frames, correlated through frame 0 by 1/2) the std is
    # known to ~8 %; 0.75..1.3 leaves room for that and the 1.2 bar of the benchmark
    for d in (du, dv):
        assert 0.75 < d.std() / bound < 1.3


@pytest.mark.parametrize("method,atol", [("icgn", 0.01), ("biquadratic", 0.05)])
def test_known_translation_recovered(grid, rng, method, atol):
    pos, rows, cols, _ = grid
    step = np.array([0.63, -0.41])  # (row, col) per frame, sub-pixel and > 1 px in total
    truth = np.stack([pos + t * step for t in range(6)])
    frames = [render(c, noise=0.5, rng=rng) for c in truth]
    ds = HybridTracker(method, progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    eu, ev = errors(ds, truth)
    # icgn: 4 x the noise bound (0.0016 px) plus bias < 0.005; biquadratic: its
    # pixel-locking bias (a few 0.01 px, ALGORITHMS.md)
    assert_allclose(eu, 0, atol=atol)
    assert_allclose(ev, 0, atol=atol)


def test_known_homogeneous_strain_recovered(grid, rng):
    pos, rows, cols, centre = grid
    truth, frames = [], []
    for t in range(6):
        e = 0.004 * t
        a = np.array([[1 - e, 0.3 * e], [0.3 * e, 1 + 0.5 * e]])  # (row, col) map
        c = centre + (pos - centre) @ a.T + [0.2 * t, 0.1 * t]
        truth.append(c)
        frames.append(render(c, affine=a, noise=0.5, rng=rng))
    truth = np.stack(truth)
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    eu, ev = errors(ds, truth)
    assert_allclose(eu, 0, atol=0.01)
    assert_allclose(ev, 0, atol=0.01)


@pytest.mark.parametrize("template", ["reference", "previous", "auto"])
def test_fifteen_percent_axial_strain_no_target_lost(grid, rng, template):
    pos, rows, cols, centre = grid
    eps = np.linspace(0, 0.15, 11)
    truth, frames = [], []
    for e in eps:
        a = np.diag([1 + e, 1 + 0.5 * e])  # stretch in v, lateral expansion in u
        c = centre + (pos - centre) @ a.T
        truth.append(c)
        frames.append(render(c, affine=a, noise=1.0, rng=rng))
    truth = np.stack(truth)
    ds = HybridTracker(template=template, progress=False).track(frames, start_ds(pos, rows, cols))
    assert np.isin(ds.status.values, [T.tracked, T.corrected]).all()
    assert np.isfinite(ds.u.values).all()
    eu, ev = errors(ds, truth)
    # reference template: noise-bound precision throughout; previous: a random walk
    # of 10 steps, sqrt(10) x larger
    tol = 0.02 if template != "previous" else 0.05
    assert_allclose(eu, 0, atol=tol)
    assert_allclose(ev, 0, atol=tol)


def test_dark_dots_on_a_bright_membrane(grid, rng):
    pos, rows, cols, _ = grid
    step = np.array([-0.35, 0.55])
    truth = np.stack([pos + t * step for t in range(4)])
    frames = [255.0 - render(c, noise=0.5, rng=rng) for c in truth]
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    eu, ev = errors(ds, truth)
    assert_allclose(eu, 0, atol=0.01)
    assert_allclose(ev, 0, atol=0.01)


def test_ptv_step_finds_a_dim_dot_beside_a_bright_one():
    """A dot of a third of its neighbour's contrast (a red reference dot beside a white
    dot): against the window's extremes it is a dark dot, or no blob at all; judged
    against its own look (polarity against the median, window clipped to its level)
    its blob is found where it is. Two dots merged into one blob are no estimate."""
    dim, bright = np.array([[90.2, 90.4]]), np.array([[90.0, 108.0]])
    img = render(bright, bg=40.0, contrast=160.0) + render(dim, bg=0.0, contrast=50.0)
    half = 21
    win, org, _ = sp.extract_windows(img, np.rint(dim).astype(int), half)
    c = win[:, half, half]
    assert c < 0.5 * (win.min() + win.max())  # the old polarity: a dark dot
    pol = _ptv_step.polarity(win)
    assert pol.tolist() == [1.0]
    cent, _, st = sp.ptv_centroids(win, dim - org, pol)  # the window's mid level
    assert st[0] != sp.OK or np.abs(cent + org - dim).max() > 5  # not the dim dot
    level = _ptv_step.own_level(img, dim, pol, R_DOT)
    assert 85 < level[0] < 95  # its own peak: 40 + 50
    state = SimpleNamespace(polarity=pol, level_t0=level, area_t0=None, r_dot=R_DOT)
    est, found, area = _ptv_step.estimates(img, dim, half, [0], state)
    assert found[0] and np.abs(est - dim).max() < 0.3  # a binarised centroid: +/-0.3 px
    assert abs(area[0] / (np.pi * R_DOT**2) - 1) < 0.1
    # the same blob with a frame-0 area of half its size: two merged dots, no estimate
    state.area_t0 = area / 2
    assert not _ptv_step.estimates(img, dim, half, [0], state)[1][0]


def test_dim_column_between_white_dots_tracked_at_uneven_steps(rng):
    """A column of dots at a third of the contrast (a coloured reference column, its
    middle one brighter, like the origin), white columns 20 px either side, moved by
    uneven steps (the prediction from the last velocity off by 1 to 5 px, so the PTV
    step is needed): every target is tracked in the first pass, none is corrected or
    lost (they were corrected in every such frame before the PTV step judged each
    target against its own look)."""
    rr, cc = np.mgrid[0:5, 0:5]
    rows, cols = rr.ravel(), cc.ravel()
    centre = np.array([SHAPE[0] / 2, SHAPE[1] / 2])
    pos = np.stack([rows * PITCH, cols * 20.0], 1) - [2 * PITCH, 40.0] + centre
    pos = pos + np.random.default_rng(7).uniform(-0.5, 0.5, pos.shape)
    dim, origin = cols == 2, (cols == 2) & (rows == 2)
    shifts = np.array([0, 1, 5, 6, 11, 12])[:, None] * np.array([1.0, 0.3])
    truth = pos[None] + shifts[:, None]
    frames = [
        render(c[~dim], noise=0.5, rng=rng)
        + render(c[dim & ~origin], bg=0.0, contrast=50.0)
        + render(c[origin], bg=0.0, contrast=90.0)
        for c in truth
    ]
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    eu, ev = errors(ds, truth)
    assert_allclose(eu, 0, atol=0.02)  # the dim dots' noise bound is ~3x a white dot's
    assert_allclose(ev, 0, atol=0.02)


def test_biquadratic_auto_template_follows_large_strain(grid, rng):
    pos, rows, cols, centre = grid
    truth, frames = [], []
    for e in np.linspace(0, 0.15, 11):
        a = np.diag([1 + e, 1 + 0.5 * e])
        c = centre + (pos - centre) @ a.T
        truth.append(c)
        frames.append(render(c, affine=a, noise=1.0, rng=rng))
    ds = HybridTracker("biquadratic", template="auto", zncc_threshold=0.97, progress=False).track(
        frames, start_ds(pos, rows, cols)
    )
    assert np.isin(ds.status.values, [T.tracked, T.corrected]).all()
    eu, ev = errors(ds, np.stack(truth))
    assert np.abs(eu).max() < 0.1 and np.abs(ev).max() < 0.1


@pytest.mark.parametrize("ptv", ["always", "auto"])
def test_swapped_target_is_detected_and_corrected(grid, rng, monkeypatch, caplog, ptv):
    pos, rows, cols, _ = grid
    step = np.array([0.3, 0.2])
    truth = np.stack([pos + t * step for t in range(5)])
    frames = [render(c, noise=0.5, rng=rng) for c in truth]
    victim, bad_frame = 12, 3  # the centre target
    calls = {"n": 0}
    if ptv == "always":  # its PTV estimate lands on a neighbour
        real = sp.ptv_centroids

        def corrupt(windows, predicted, polarity, **kw):
            cen, area, st = real(windows, predicted, polarity, **kw)
            if len(cen) == len(pos):
                calls["n"] += 1  # call 1: frame 0's own blobs (their areas)
                if calls["n"] == bad_frame + 1:  # main pass of that frame
                    cen[victim] += [0.0, PITCH]  # the neighbour to the right
            return cen, area, st

        monkeypatch.setattr(sp, "ptv_centroids", corrupt)
    else:  # "auto" correlates from the prediction: its match slips by 1.5 px, a
        # plausible match on its own (within the search range) but not next to its
        # neighbours' motion
        real = sp.icgn_image

        def corrupt(ref, image, origin, half, p0, **kw):
            out = real(ref, image, origin, half, p0, **kw)
            if len(out[0]) == len(pos):
                calls["n"] += 1
                if calls["n"] == bad_frame:
                    out[0][victim, 0] += 1.5  # p = (u, ...): the column
            return out

        monkeypatch.setattr(sp, "icgn_image", corrupt)
    with caplog.at_level(logging.DEBUG, logger="stereotriax.tracking"):
        ds = HybridTracker(progress=False, ptv=ptv).track(frames, start_ds(pos, rows, cols))
    # the fault was injected, in the main pass (PTV: frame 0's areas are one more call)
    assert calls["n"] == len(frames) - 1 + (ptv == "always")
    st = ds.status.values
    assert st[bad_frame, victim] == T.corrected
    # the DEBUG record of the re-search: the bad first match, the neighbours' prediction
    # at the truth (a uniform translation), the departure between them, the outcome
    (rec,) = [r.research for r in caplog.records if hasattr(r, "research")]
    assert rec["target"].tolist() == [victim]
    want = truth[bad_frame, victim]
    # the first match: on the neighbour's dot (to the right), or slipped by 1.5 px
    match = truth[bad_frame, victim + 1] if ptv == "always" else want + np.array([0.0, 1.5])
    assert abs(rec["match_u"][0] - match[1]) < 0.05 and abs(rec["match_v"][0] - match[0]) < 0.05
    assert abs(rec["pred_u"][0] - want[1]) < 0.05 and abs(rec["pred_v"][0] - want[0]) < 0.05
    assert abs(rec["departure"][0] - np.hypot(*(match - want))) < 0.05
    assert abs(rec["rematch_u"][0] - want[1]) < 0.01 and rec["rezncc"][0] > 0.99
    assert rec["status"][0] == T.corrected
    others = np.ones_like(st, bool)
    others[bad_frame, victim] = False
    assert (st[others] == T.tracked).all()
    eu, ev = errors(ds, truth)
    assert_allclose(eu, 0, atol=0.01)
    assert_allclose(ev, 0, atol=0.01)


def test_ptv_auto_equals_always_and_catches_a_sudden_jump(grid, rng, monkeypatch):
    """``ptv="auto"`` skips the PTV step where the prediction is good: the same
    positions as ``"always"``; a sudden jump of the whole grid (a knock on the rig, 4 px,
    beyond the correlation's reach from the prediction) still ends tracked, through the
    PTV estimate computed on demand."""
    pos, rows, cols, _ = grid
    shifts = np.array([[0.0, 0.0], [0.3, 0.2], [0.6, 0.4], [4.6, -3.6], [4.9, -3.4], [5.2, -3.2]])
    truth = pos[None] + shifts[:, None]
    frames = [render(c, noise=0.5, rng=rng) for c in truth]
    start = start_ds(pos, rows, cols)
    n_ptv = []
    real = sp.ptv_centroids

    def count(windows, *a, **kw):
        n_ptv.append(len(windows))
        return real(windows, *a, **kw)

    monkeypatch.setattr(sp, "ptv_centroids", count)
    auto = HybridTracker(progress=False).track(frames, start)
    n_auto = sum(n_ptv)
    n_ptv.clear()
    always = HybridTracker(progress=False, ptv="always").track(frames, start)
    assert (auto.status.values == T.tracked).all()
    assert (always.status.values == T.tracked).all()
    eu, ev = errors(auto, truth)
    assert_allclose(eu, 0, atol=0.01)
    assert_allclose(ev, 0, atol=0.01)
    # the frames before the jump: identical; after it, the same to round-off
    assert_allclose(auto.u.values, always.u.values, rtol=0, atol=1e-6)
    assert_allclose(auto.v.values, always.v.values, rtol=0, atol=1e-6)
    # PTV was run for the jump frame (on demand) and the one after it (fast movers)
    # only; "always" runs it for every target in every frame (both: and on frame 0,
    # for the area of each target's own blob)
    assert n_auto <= 3 * len(pos)
    assert sum(n_ptv) == len(frames) * len(pos)


def test_flash_and_dark_frames_flagged_tracking_continues(grid, rng):
    pos, rows, cols, _ = grid
    step = np.array([0.5, -0.3])
    truth = np.stack([pos + t * step for t in range(7)])
    frames = [render(c, noise=0.5, rng=rng) for c in truth]
    frames[2] = np.full(SHAPE, 255.0)  # flash: saturated everywhere
    frames[4] = frames[4] * 0.01 + rng.normal(0, 0.5, SHAPE)  # dark frame
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    fs = ds.frame_status.values
    assert fs.tolist() == [F.ok, F.ok, F.flash, F.ok, F.dark, F.ok, F.ok]
    st = ds.status.values
    assert (st[[2, 4]] == T.lost).all()
    assert np.isnan(ds.u.values[[2, 4]]).all()
    good = [0, 1, 3, 5, 6]
    assert (st[good] == T.tracked).all()
    eu, ev = errors(ds, truth)
    assert_allclose(eu[good], 0, atol=0.01)
    assert_allclose(ev[good], 0, atol=0.01)


def test_occluded_target_is_predicted_then_found_again(grid, rng):
    pos, rows, cols, _ = grid
    step = np.array([0.45, 0.3])
    truth = np.stack([pos + t * step for t in range(6)])
    hidden = 7
    frames = []
    for t, c in enumerate(truth):
        keep = np.arange(len(pos)) != hidden if t == 3 else slice(None)
        frames.append(render(c[keep], noise=0.5, rng=rng))
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    st = ds.status.values
    assert st[3, hidden] == T.predicted
    # not a measurement, but the neighbours' motion: right for a uniform translation
    assert abs(ds.u.values[3, hidden] - truth[3, hidden, 1]) < 0.05
    assert np.isnan(ds.zncc.values[3, hidden])
    assert (st[4:, hidden] == T.tracked).all()
    eu, _ = errors(ds, truth)
    assert np.abs(eu[4:, hidden]).max() < 0.01


def test_hidden_block_found_again_after_uneven_steps(grid, rng):
    """Nine dots hidden for one frame while the steps change (2.5 px, then 0.5, then
    3.5): the centre one, with no visible neighbour, is lost; the others are predicted
    from their neighbours' motion, up to half a pixel off (a fit from neighbours on one
    side). In the next frame the eight are found again where their fresh neighbours'
    motion since frame 0 puts them, and the centre, whose displacement spans two
    unequal steps (3 px short of twice the last one) and whose neighbours are not
    fresh, in the frame after (they stayed predicted, 3.1 and 0.5 px off, to the end
    of the series before: held to the mis-track tolerance of a fresh measurement)."""
    pos, rows, cols, _ = grid
    shifts = np.array([0, 1, 2, 2.5, 6, 9.5, 13, 16.5])[:, None] * np.array([1.0, 0.2])
    truth = pos[None] + shifts[:, None]
    block = (abs(rows - 2) <= 1) & (abs(cols - 2) <= 1)
    hide = 3
    frames = [
        render(c[~block] if t == hide else c, noise=0.5, rng=rng) for t, c in enumerate(truth)
    ]
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    st = ds.status.values
    centre = (rows == 2) & (cols == 2)
    assert (st[hide, centre] == T.lost).all()
    assert (st[hide, block & ~centre] == T.predicted).all()
    assert (st[hide + 1, ~centre] == T.tracked).all()
    assert (st[hide + 1, centre] == T.lost).all()  # no fresh neighbour to say where
    assert (st[hide + 2 :] == T.tracked).all()
    eu, ev = errors(ds, truth)
    found = st == T.tracked
    found[: hide + 1] = False
    assert_allclose(eu[found], 0, atol=0.01)
    assert_allclose(ev[found], 0, atol=0.01)


def test_target_leaving_the_image_is_out_of_view(rng):
    pos = np.array([[90.0, 30.0], [90.0, 90.0], [90.0, 150.0], [60.0, 90.0], [120.0, 90.0]])
    step = np.array([0.0, 6.0])  # everything moves right; the rightmost dot leaves
    truth = np.stack([pos + t * step for t in range(6)])
    frames = [render(c, noise=0.5, rng=rng) for c in truth]
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, np.zeros(5), np.arange(5)))
    st = ds.status.values
    assert st[-1, 2] == T.out_of_view and np.isnan(ds.u.values[-1, 2])
    assert (st[:, [0, 1, 3, 4]] == T.tracked).all()


def test_output_metadata(grid):
    pos, rows, cols, _ = grid
    frames = [render(pos)] * 2
    ds = HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols), times=[0.0, 10.0])
    assert ds.u.dims == ("time", "target")
    assert ds.u.attrs["units"] == "pixel" and ds.zncc.attrs["units"] == "1"
    assert ds.status.attrs["flag_meanings"] == " ".join(T.meanings)
    assert ds.frame_status.attrs["flag_meanings"] == " ".join(F.meanings)
    assert_allclose(ds.row.values, rows)
    assert_allclose(ds.col.values, cols)
    assert_allclose(ds.time.values, [0.0, 10.0])
    assert_allclose(ds.u.values[0], pos[:, 1])


def test_frames_from_paths_and_dask(grid, tmp_path, rng):
    pos, rows, cols, _ = grid
    truth = np.stack([pos + t * np.array([0.4, 0.7]) for t in range(3)])
    imgs = [np.clip(np.rint(render(c)), 0, 255).astype(np.uint8) for c in truth]
    paths = []
    for i, im in enumerate(imgs):
        p = tmp_path / f"f{i}.png"
        cv2.imwrite(str(p), np.dstack([im] * 3))  # colour file, read back as greyscale
        paths.append(p)
    start = start_ds(pos, rows, cols)
    a = HybridTracker(progress=False).track(paths, start)
    b = HybridTracker(progress=False).track(np.stack(imgs), start)
    assert_allclose(a.u.values, b.u.values, rtol=0, atol=1e-9)
    eu, ev = errors(a, truth)
    assert np.abs(eu).max() < 0.02 and np.abs(ev).max() < 0.02  # 8-bit rounding
    da = pytest.importorskip("dask.array")
    c = HybridTracker(progress=False).track(
        da.from_array(np.stack(imgs), chunks=(1, 90, 90)), start
    )
    assert_allclose(c.u.values, b.u.values, rtol=0, atol=1e-9)


def test_progress_bar_can_be_switched_off(grid, capsys):
    pos, rows, cols, _ = grid
    frames = [render(pos)] * 3
    HybridTracker(progress=False).track(frames, start_ds(pos, rows, cols))
    assert capsys.readouterr().err == ""
    HybridTracker(progress=True).track(frames, start_ds(pos, rows, cols))
    assert "tracking" in capsys.readouterr().err


def test_bad_inputs_raise_clear_errors(grid, tmp_path):
    pos, rows, cols, _ = grid
    start = start_ds(pos, rows, cols)
    img = render(pos)
    tr = HybridTracker(progress=False)
    with pytest.raises(ValueError, match="method must be one of"):
        HybridTracker("sad")
    with pytest.raises(ValueError, match="template must be one of"):
        HybridTracker(template="first")
    with pytest.raises(ValueError, match="search"):
        HybridTracker(search=0)
    with pytest.raises(ValueError, match="2D greyscale"):
        tr.track([np.dstack([img] * 3)], start)
    with pytest.raises(TrackingError, match="same size"):
        tr.track([img, img[:-10]], start)
    with pytest.raises(ValueError, match="no targets"):
        tr.track([img], start.isel(target=slice(0, 0)))
    with pytest.raises(ValueError, match="NaN"):
        tr.track([img], start.assign(u=start.u.where(start.target != 3)))
    with pytest.raises(TypeError, match="sequence"):
        tr.track(img.tolist()[0][0], start)
    with pytest.raises(ValueError, match=r"\(time, height, width\)"):
        tr.track(img, start)
    with pytest.raises(ValueError, match="empty"):
        tr.track([], start)
    with pytest.raises(TypeError, match=r"xarray\.Dataset"):
        tr.track([img], {"u": pos[:, 1]})
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    with pytest.raises(ImageReadError, match=r"broken\.jpg"):
        tr.track([img, bad], start)


def test_repr_and_no_state_between_calls(grid):
    pos, rows, cols, _ = grid
    tr = HybridTracker("biquadratic", template="auto", progress=False)
    assert repr(tr).startswith("HybridTracker('biquadratic', template='auto'")
    frames = [render(pos), render(pos + 0.3)]
    a = tr.track(frames, start_ds(pos, rows, cols))
    b = tr.track(frames, start_ds(pos, rows, cols))
    xr.testing.assert_identical(a, b)


@pytest.mark.parametrize(
    ("method", "template"),
    [("icgn", "reference"), ("icgn", "previous"), ("icgn", "auto"), ("biquadratic", "auto")],
)
def test_session_in_chunks_through_a_checkpoint_equals_one_call(
    grid, rng, tmp_path, method, template
):
    import json

    from stereotriax._session_state import read_session, write_session

    pos, rows, cols, _ = grid
    shifts = np.cumsum(np.full((9, 2), 0.37), axis=0) - 0.37
    frames = [render(pos + s, noise=2.0, rng=rng) for s in shifts]
    tracker = HybridTracker(method, template=template, progress=False)
    whole = tracker.track(frames, start_ds(pos, rows, cols))
    session = tracker.session(frames[0], start_ds(pos, rows, cols))
    parts = [session.first(), session.advance(frames[1:4], times=np.arange(1, 4))]
    # a checkpoint written and read back: arrays in an .npz, the rest through JSON
    meta = json.loads(json.dumps(write_session(session, tmp_path / "s.npz")))
    again = HybridTracker(method, template=template, progress=True)  # progress: no result
    session = read_session(tmp_path / "s.npz", meta, again, n=len(pos))
    session.tracker.progress = False
    parts.append(session.advance(frames[4:], times=np.arange(4, 9)))
    assert session.frames_done == 9
    xr.testing.assert_identical(xr.concat(parts, "time"), whole)


def test_reseeded_session_tracks_an_independent_time_chunk(grid, rng):
    pos, rows, cols, _ = grid
    n_t = 8
    stretch = np.linspace(0, 0.08, n_t)  # up to 8 % vertical stretch about the centre
    centre = pos.mean(0)
    truth = [centre + (pos - centre) * [1 + e, 1 - 0.5 * e] + [3 * e * 10, 0] for e in stretch]
    affs = [np.diag([1 + e, 1 - 0.5 * e]) for e in stretch]
    frames = [render(p, affine=a, noise=1.0, rng=rng) for p, a in zip(truth, affs, strict=True)]
    tracker = HybridTracker(progress=False)
    whole = tracker.track(frames, start_ds(pos, rows, cols))
    fresh = tracker.session(frames[0], start_ds(pos, rows, cols))
    seed = truth[5] + rng.normal(0, 0.3, pos.shape)  # a PTV-grade coarse pass
    seed[3] = np.nan  # one target the coarse pass missed
    chunk = fresh.reseeded(seed[:, 1], seed[:, 0], 5).advance(frames[5:], times=np.arange(5, 8))
    assert (chunk.status.values == T.tracked).all()
    for t in range(3):
        assert_allclose(chunk.u.values[t], whole.u.values[5 + t], atol=0.02)
        assert_allclose(chunk.v.values[t], whole.v.values[5 + t], atol=0.02)
    with pytest.raises(ValueError, match="frame_index"):
        fresh.reseeded(seed[:, 1], seed[:, 0], 0)


def test_default_tolerance_is_converged_well_below_the_noise(grid, rng):
    """The default IC-GN stop (last step < 1e-3 px) against running to 1e-8 px: the
    positions agree to 1 % of the noise bound (0.005 px at this noise)."""
    pos, rows, cols, _ = grid
    step = np.array([0.41, -0.27])
    frames = [render(pos + t * step, noise=2.0, rng=rng) for t in range(5)]
    start = start_ds(pos, rows, cols)
    loose = HybridTracker(progress=False).track(frames, start)
    tight = HybridTracker(progress=False, tol=1e-8, max_iter=50).track(frames, start)
    assert (loose.status.values == T.tracked).all()
    assert (tight.status.values == T.tracked).all()
    assert_allclose(loose.u.values, tight.u.values, rtol=0, atol=5e-5)
    assert_allclose(loose.v.values, tight.v.values, rtol=0, atol=5e-5)


@pytest.mark.skipif(not sp.has_compiled_kernels(), reason="numba not installed")
@pytest.mark.parametrize("ptv", ["auto", "always"])
def test_compiled_and_numpy_paths_track_the_same(grid, rng, monkeypatch, ptv):
    """The tracker with the numba kernels and with the NumPy/SciPy fallback (numba
    hidden): the same statuses and positions to round-off, through a jump of the grid
    (the PTV estimate on demand) and an 8-bit series."""
    pos, rows, cols, _ = grid
    shifts = np.array([[0.0, 0.0], [0.41, -0.27], [0.82, -0.54], [4.2, 2.9], [4.6, 2.6]])
    frames = [
        np.clip(np.rint(render(pos + s, noise=2.0, rng=rng)), 0, 255).astype(np.uint8)
        for s in shifts
    ]
    start = start_ds(pos, rows, cols)
    compiled = HybridTracker(progress=False, ptv=ptv).track(frames, start)
    monkeypatch.setattr(sp._kernels, "_numba", None)
    assert not sp._use_numba("auto")
    fallback = HybridTracker(progress=False, ptv=ptv).track(frames, start)
    assert (compiled.status.values == T.tracked).all()
    assert (compiled.status.values == fallback.status.values).all()
    assert_allclose(compiled.u.values, fallback.u.values, rtol=0, atol=1e-9)
    assert_allclose(compiled.v.values, fallback.v.values, rtol=0, atol=1e-9)
    assert_allclose(compiled.zncc.values, fallback.zncc.values, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("order", "bar"), [(3, 0.002), (5, 0.0005)])
def test_sub_pixel_bias_cubic_and_quintic(grid, order, bar):
    # sharp dots (erf edge of 0.6 px) moved by 0.1 px steps over a whole pixel, noise
    # free: every error is bias. Measured 0.0013 px (cubic) and 0.0003 px (quintic);
    # with the spline-derivative reference gradients 0.0021 and 0.0007 px
    pos, rows, cols, _ = grid
    steps = np.linspace(0.0, 1.0, 11)
    move = steps[:, None] * np.array([0.7, 1.0])  # (row, col)
    frames = np.stack([render(pos + d, blur=0.6) for d in move])
    ds = HybridTracker(order=order, progress=False).track(frames, start_ds(pos, rows, cols))
    assert (ds.status.values == T.tracked).all()
    truth = pos[None] + move[:, None]
    eu, ev = errors(ds, truth)
    bias = np.stack([eu.mean(axis=1), ev.mean(axis=1)])
    assert np.abs(bias).max() <= bar
    assert max(np.abs(eu).max(), np.abs(ev).max()) <= 1.5 * bar


def _bin(full, k, offset, shape):
    h, w = shape
    return full[offset : offset + h * k, offset : offset + w * k].reshape(h, k, w, k).mean((1, 3))


def _plain_icgn(frames, pts, radius=10, tol=1e-5):
    """A textbook IC-GN written apart from the package: affine warp, ZNSSD, every pixel
    of a square subset, central-difference reference gradients, a quintic B-spline of
    the whole current image (scipy), iterated to a step below ``tol``."""
    from scipy import ndimage as ndi

    ref = frames[0]
    gy, gx = np.gradient(ref)
    c = np.rint(pts).astype(int)
    d = pts - c
    eta, xi = (g.ravel() for g in np.mgrid[-radius : radius + 1, -radius : radius + 1])
    rr, cc = c[:, :1] + eta, c[:, 1:] + xi
    f = ref[rr, cc]
    fz = f - f.mean(1, keepdims=True)
    df = np.sqrt((fz**2).sum(1, keepdims=True))
    fx, fy = gx[rr, cc], gy[rr, cc]
    jac = np.stack([fx, fx * xi, fx * eta, fy, fy * xi, fy * eta], axis=2)
    hinv = np.linalg.inv(np.einsum("nki,nkj->nij", jac, jac))
    out = [pts]
    p = np.zeros((len(pts), 6))
    for img in frames[1:]:
        coef = ndi.spline_filter(img, order=5)
        for _ in range(100):
            col = c[:, 1:] + xi + p[:, :1] + p[:, 1:2] * xi + p[:, 2:3] * eta
            row = c[:, :1] + eta + p[:, 3:4] + p[:, 4:5] * xi + p[:, 5:6] * eta
            g = ndi.map_coordinates(coef, [row, col], order=5, prefilter=False, mode="mirror")
            gz = g - g.mean(1, keepdims=True)
            res = fz - df / np.sqrt((gz**2).sum(1, keepdims=True)) * gz
            dp = -np.einsum("nij,nkj,nk->ni", hinv, jac, res)
            m = np.zeros((len(p), 3, 3))
            for k, q in enumerate((p, dp)):
                a = np.zeros((len(p), 3, 3))
                a[:, 0] = np.stack([1 + q[:, 1], q[:, 2], q[:, 0]], 1)
                a[:, 1] = np.stack([q[:, 4], 1 + q[:, 5], q[:, 3]], 1)
                a[:, 2, 2] = 1
                m = a if k == 0 else m @ np.linalg.inv(a)
            p = np.stack([m[:, 0, 2], m[:, 0, 0] - 1, m[:, 0, 1], m[:, 1, 2], m[:, 1, 0]], 1)
            p = np.concatenate([p, m[:, 1, 1:2] - 1], axis=1)
            if np.abs(dp[:, [0, 3]]).max() < tol and radius * np.abs(dp).max() < 10 * tol:
                break
        u = p[:, 0] + p[:, 1] * d[:, 1] + p[:, 2] * d[:, 0]
        v = p[:, 3] + p[:, 4] * d[:, 1] + p[:, 5] * d[:, 0]
        out.append(pts + np.stack([v, u], 1))
    return np.stack(out)


@pytest.mark.realdata
def test_real_photograph_sub_pixel_bias_and_rms_at_the_reference(shared_data):
    # a real photograph (DICe's dot plate) shifted by whole pixels and binned 8 x 8:
    # exact steps of 1/8 px with real optics, sensor and dot edges
    from stereotriax.targets import find_blobs

    photo = shared_data / "dice-dot-plate" / "CalB-sys2-0001_0.jpeg"
    full = cv2.imread(str(photo), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    k = 8
    shape = ((full.shape[0] - 2 * k) // k, (full.shape[1] - 2 * k) // k)
    frames = np.stack([_bin(full, k, k - s, shape) for s in range(k)])
    blobs = find_blobs(np.rint(frames[0]).astype(np.uint8), polarity="dark")
    pts = np.stack([blobs.v.values, blobs.u.values], 1)
    inner = ~blobs.ring.values & (
        np.abs(pts - np.array(shape) / 2) < np.array(shape) / 2 - 30
    ).all(1)
    pts, area = pts[inner][:30], blobs.area.values[inner][:30]
    assert len(pts) >= 20
    truth = pts[None] + (np.arange(k) / k)[:, None, None]
    start = xr.Dataset(
        {"u": ("target", pts[:, 1]), "v": ("target", pts[:, 0]), "area": ("target", area)}
    )
    ds = HybridTracker(progress=False).track(frames, start)
    assert (ds.status.values == T.tracked).all()
    est = np.stack([ds.v.values, ds.u.values], axis=2)
    err = (est - truth)[1:]
    ref_err = (_plain_icgn(frames, pts) - truth)[1:]
    bias = np.abs(err.mean(axis=1)).max()
    rms, ref_rms = np.sqrt((err**2).mean()), np.sqrt((ref_err**2).mean())
    # the bars: |bias| <= 0.003 px, RMS within 1.05x of the plain reference
    # (measured on these 30 dots: 0.0004 px, 0.81x; the old default, cubic with spline
    # reference gradients: 0.0041 px, 1.46x)
    assert bias <= 0.003
    assert rms <= 1.05 * ref_rms


#: The issue's uneven steps (20.3): 2 %, 1.5 %, 1.5 %, then 2 % to 15 % axial strain; the
#: prediction from the last velocity is off by a quarter of the step at each change
UNEVEN = np.array([0.0, 0.02, 0.035, 0.05, 0.07, 0.09, 0.11, 0.13, 0.15])


def _track_rendered(eps, *, seed=3, **specimen):
    """Track a rendered series through the cell: status and displacement error (pixel).

    An independent renderer (``stereotriax.synthetic``: dots on the membrane through
    the water-filled cell, camera noise, JPEG) at 1/4 scale, homogeneous strain ``eps``
    axial, er = -ea/2, one camera; the targets detected on frame 0 and matched to the
    truth (the image of each dot's centre), tracked with the default tracker.
    """
    import importlib

    from scipy.spatial import cKDTree

    from stereotriax import synthetic
    from stereotriax.synthetic.noise import CameraNoise
    from stereotriax.targets import TargetGrid

    render_mod = importlib.import_module("stereotriax.synthetic.render")
    rig_mod = importlib.import_module("stereotriax.synthetic.rig")
    spec = synthetic.Specimen(**specimen)
    rig = rig_mod.paper_rig(scale=0.25, faces=("front",))
    times = 60.0 * np.arange(eps.size)
    strain = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    series = render_mod.render_series(
        rig,
        spec,
        strain,
        times,
        rng=np.random.default_rng(seed),
        noise=CameraNoise(),
        cameras=["front_left"],
    )
    rgb = series.frames["front_left"]
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb])
    grid = TargetGrid(layout=spec.grid, row_colour="red", column_colour="green")
    start = grid.detect(rgb[0])
    tu = series.truth.u.sel(camera="front_left").values
    tv = series.truth.v.sel(camera="front_left").values
    seen = np.isfinite(tu[0])
    dist, j = cKDTree(np.stack([tu[0][seen], tv[0][seen]], 1)).query(
        np.stack([start.u.values, start.v.values], 1)
    )
    mine = np.flatnonzero(dist < 1.0)  # detected targets with a visible true dot
    start = start.isel(target=mine)
    tid = np.flatnonzero(seen)[j[mine]]
    assert len(mine) > 150 and (start.kind.values != 0).sum() >= 10  # coloured ones too
    ds = HybridTracker(progress=False).track(grey, start)
    status = np.where(np.isfinite(tu[:, tid]), ds.status.values, -1)  # -1: truth not seen
    du = (ds.u.values - ds.u.values[:1]) - (tu[:, tid] - tu[:1, tid])
    dv = (ds.v.values - ds.v.values[:1]) - (tv[:, tid] - tv[:1, tid])
    return status, np.hypot(du, dv)


def test_every_target_to_fifteen_percent_strain_rendered_through_the_cell():
    # the default grid, uneven steps: every visible target, the low-contrast coloured
    # reference dots included, is measured in every frame, reference templates
    status, err = _track_rendered(UNEVEN)
    seen = status >= 0
    measured = np.isin(status, (T.tracked, T.corrected))
    assert measured[seen].all(), np.argwhere(seen & ~measured)
    # and measured well: displacement from frame 0 against the truth's, in pixels
    # (the truth is the image of each dot's centre, so the growing offset between a
    # deformed dot's centroid and its centre is part of this error; measured 0.023-0.024
    # over render seeds 1-5)
    assert np.sqrt(np.mean(err[-1] ** 2)) < 0.05


def test_large_dots_beside_the_reference_row_to_fifteen_percent_at_uneven_steps():
    # 3.5 mm dots at the default 4.9 mm circumferential pitch: the tracker's windows
    # reach the neighbouring columns, and at 11-15 % the next rows. The red row's PTV
    # estimate was then a neighbour's blob, so an exact prediction was replaced by it:
    # the red row beside the green intersection, then the whole row, were predicted
    # (not measured) from 2 % or 11 % on (issue 20.3; with this seed from 2 %, and in
    # every 1 % and 2 % series, both cameras and every template policy, of
    # `benchmarks/large_strain.py --dot-diameter 3.5`)
    status, err = _track_rendered(UNEVEN, dot_diameter=3.5)
    seen = status >= 0
    measured = np.isin(status, (T.tracked, T.corrected))
    assert measured[seen].all(), np.argwhere(seen & ~measured)
    # and measured well (a match on another dot is 20 px or more off): RMS 0.040-0.041 px
    # over render seeds 1-5 (larger dots, a larger offset between centroid and centre),
    # 0.064-0.068 px with main's central-edge pixel mask (0e4c2e3) merged
    assert np.sqrt(np.mean(err[-1] ** 2)) < 0.1


def test_one_target_with_a_wild_shape_does_not_widen_every_window(grid, rng):
    """A target whose shape estimate went wild (a bad neighbour fit, a huge step between
    photos) must not make every window larger than the image: the frame is measured,
    not refused with a ValueError."""
    pos, rows, cols, _ = grid
    frames = [render(pos + s, noise=0.5, rng=rng) for s in ([0.0, 0.0], [0.3, 0.2], [0.5, 0.4])]
    session = HybridTracker(progress=False).session(frames[0], start_ds(pos, rows, cols))
    first = session.advance(frames[1:2])
    assert (first.status.values == T.tracked).all()
    run = session._run

    def wild():  # the neighbours' fit gives target 3 a nonsense shape: a 60x stretch
        run.affine[3] = [40.0, -25.0, 30.0, 60.0]

    run._shape_from_neighbours = wild
    out = session.advance(frames[2:])
    good = np.delete(np.arange(len(pos)), 3)
    assert (out.status.values[0, good] == T.tracked).all()
    eu, ev = errors(out.isel(target=good), np.add(pos, [0.5, 0.4])[None, good])
    assert_allclose(eu, 0, atol=0.02)
    assert_allclose(ev, 0, atol=0.02)


def test_a_tracking_state_field_not_declared_is_refused_when_written(grid, tmp_path):
    from stereotriax._session_state import write_session

    pos, rows, cols, _ = grid
    session = HybridTracker(progress=False).session(render(pos), start_ds(pos, rows, cols))
    session._run.new_field = np.zeros(len(pos))  # a field added to _Run, not declared
    with pytest.raises(TypeError, match=r"field\(s\) \['new_field'\].*declare them"):
        write_session(session, tmp_path / "s.npz")
    assert not (tmp_path / "s.npz").exists()
