"""Standard uncertainties against what the code under test did not compute.

Monte Carlo draws of the noise the formulas describe, finite differences of the library's
own triangulation and strains, the forward projection through the cell, analytic
geometry of the sheet. Tolerances come from the sampling error of a standard deviation
estimated from ``m`` draws (relative sd ``1 / sqrt(2 m)``), said at each test.
"""

import dataclasses

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose
from scipy import ndimage as ndi
from test_subpixel import C0, C_INT, R_DOT, RAD, SIZE, crop, render_dots

from stereotriax import subpixel as sp
from stereotriax import uncertainty as unc
from stereotriax.camera import PinholeCamera
from stereotriax.refraction import RefractiveCell
from stereotriax.sheet import CalibrationSheet
from stereotriax.strain import StrainMesh, regression_axial_strain
from stereotriax.triangulate import triangulate
from stereotriax.uncertainty._strains import _regression, strain_jacobian
from stereotriax.vocabulary import STATUS

# --- image: the IC-GN covariance against Monte Carlo ------------------------------------


def _noise(rng, m, kernel):
    n = rng.normal(0, 1, (m, SIZE + 8, SIZE + 8))
    return ndi.convolve(n, kernel[None], mode="wrap")[:, 4:-4, 4:-4]


def _mc(rng, *, order, pixels, shift, kernel, sig_ref=2.0, sig_cur=2.0, m=160, estimate=True):
    """Observed and predicted (u, v) standard deviations of ``m`` noisy matches."""
    ref0 = render_dots((SIZE, SIZE), [C0], R_DOT, blur=1.0)
    cur0 = render_dots((SIZE, SIZE), [C0 + np.asarray(shift)], R_DOT, blur=1.0)
    refs = ref0 + sig_ref * _noise(rng, m, kernel)
    curs = cur0 + sig_cur * _noise(rng, m, kernel)
    rw, ro = crop(refs, RAD + order + 3)
    ref = sp.icgn_reference(rw, ro, RAD, order=order, pixels=pixels)
    cw, co = crop(curs, SIZE // 2 - 2)
    p, z, st, _ = sp.icgn(
        ref, sp.prefilter_windows(cw, order), co, np.zeros((m, 6)), order=order, tol=1e-6
    )
    d = C0 - C_INT
    pos = np.stack(
        [p[:, 0] + p[:, 1] * d[1] + p[:, 2] * d[0], p[:, 3] + p[:, 4] * d[1] + p[:, 5] * d[0]], 1
    )
    interp = sp.interpolation_correlation(order, p[:, [0, 3]])
    # every target's current image side by side in one mosaic: one residual call
    k = int(np.ceil(np.sqrt(m)))
    mosaic = np.zeros((k * SIZE, k * SIZE))
    at = np.stack(np.divmod(np.arange(m), k), 1) * SIZE
    for i, (r0, c0) in enumerate(at):
        mosaic[r0 : r0 + SIZE, c0 : c0 + SIZE] = curs[i]
    res = sp.icgn_residuals(ref._replace(center=ref.center + at), mosaic, p, order)
    noise = sp.estimate_noise(ref, res, interp) if estimate else sp.NoiseModel.white()
    err = sp.icgn_error_model(ref, noise)
    cov = sp.icgn_match_covariance(
        err, sp.residual_sum_of_squares(ref.fnorm, z), p[:, [0, 3]], p[:, [1, 2, 4, 5]],
        np.tile(d, (m, 1)), order,
    )  # fmt: skip
    assert (st == 0).all()
    return pos.std(axis=0), np.sqrt(cov[:, [0, 1], [0, 1]].mean(axis=0)), noise


_WHITE = np.pad([[1.0]], 1)
_LOW = np.ones((3, 3)) / 3
_LOW[1, 1] = 1.0
_LOW /= np.sqrt((_LOW**2).sum())


@pytest.mark.parametrize(
    ("order", "pixels", "shift", "kernel"),
    [
        (5, "edge", (0.0, 0.0), _WHITE),
        (3, "edge", (0.5, 0.5), _WHITE),
        (5, "edge", (0.3, 0.45), _LOW),  # correlated noise: 2.5 x the white-noise figure
    ],
)
def test_icgn_covariance_matches_monte_carlo(rng, order, pixels, shift, kernel):
    obs, pred, noise = _mc(rng, order=order, pixels=pixels, shift=shift, kernel=kernel)
    # sd of 160 draws is known to +/-5.6 % (1 sigma): 0.83-1.17 is 3 sigma
    assert_allclose(obs / pred, 1.0, atol=0.17)
    if kernel is _LOW:  # the estimated correlations are those of the kernel
        assert noise.correlation[1] == pytest.approx(0.577, abs=0.05)


def test_residual_holds_both_photos_noise(rng):
    """The right factor: the residual carries both photos' noise.

    White noise stated (no estimate): two noisy photos and a noise-free reference both
    give their own scatter from the same formula, with no factor typed in (the second
    photo's noise is in the residual, not in a ``sqrt(2)``).
    """
    kw = {"order": 5, "pixels": "edge", "shift": (0, 0), "kernel": _WHITE, "estimate": False}
    o1, p1, _ = _mc(rng, sig_ref=0.0, **kw)
    o2, p2, _ = _mc(rng, **kw)
    assert_allclose(o1 / p1, 1.0, atol=0.17)  # 160 draws: see above
    assert_allclose(o2 / p2, 1.0, atol=0.17)
    assert (p2 > 1.2 * p1).all()  # the second photo's noise is in the prediction


def test_biquadratic_covariance_is_the_translation_bound(rng):
    """The bi-quadratic's own estimate (the noise through its quadric fit) holds.

    Towards half a pixel the residual at the quadric's peak counts some of the
    correlation's curvature as noise: the estimate grows conservative (measured 0.82-0.88
    of the observed scatter's inverse at 0.4 px, 0.78-0.83 at 0.5 px over 200 draws); it
    is tested where it holds.
    """
    m, sig = 200, 2.0
    ratios = []
    for shift in (0.0, 0.25):
        ref0 = render_dots((SIZE, SIZE), [C0], R_DOT, blur=1.0)
        cur0 = render_dots((SIZE, SIZE), [C0 + np.array([0.0, shift])], R_DOT, blur=1.0)
        refs = ref0 + sig * rng.normal(0, 1, (m, SIZE, SIZE))
        curs = cur0 + sig * rng.normal(0, 1, (m, SIZE, SIZE))
        r = RAD
        t = refs[:, C_INT[0] - r : C_INT[0] + r + 1, C_INT[1] - r : C_INT[1] + r + 1]
        w = curs[:, C_INT[0] - r - 2 : C_INT[0] + r + 3, C_INT[1] - r - 2 : C_INT[1] + r + 3]
        got, _, _ = sp.biquadratic(t, w)
        cov = sp.biquadratic_covariance(t, w, got)
        ratios.append(got.std(axis=0)[::-1] / np.sqrt(cov[:, [0, 1], [0, 1]].mean(0)))
    # 200 draws: sd known to +/-5 % (1 sigma)
    assert_allclose(ratios, 1.0, atol=0.16)


# --- through the cell to 3D ------------------------------------------------------------


@pytest.fixture(scope="module")
def stereo():
    rig_mod = pytest.importorskip("stereotriax.synthetic.rig")
    rig = rig_mod.paper_rig(scale=0.25, faces=["front"])
    rng = np.random.default_rng(0)
    th = rng.uniform(np.pi - 0.5, np.pi + 0.5, 30)
    x = np.stack([37.5 * np.sin(th), rng.uniform(20, 130, 30), 37.5 * np.cos(th)], 1)
    cams = list(rig.cameras.values())
    uv = np.stack([rig.cell.project(c, x)[0] for c in cams])
    return cams, rig.cell, x, uv


@pytest.mark.parametrize("refine", [False, True])
def test_point_jacobian_against_finite_differences_and_projection(stereo, refine):
    cams, cell, x, uv = stereo
    jac = unc.point_jacobian(cams, uv, cell, refine=refine)
    fd = np.zeros_like(jac)
    h = 1e-3
    for k in range(2):
        for a in range(2):
            up, dn = uv.copy(), uv.copy()
            up[k, :, a] += h
            dn[k, :, a] -= h
            d = triangulate(cams, up, cell, refine=refine).points
            fd[k, ..., a] = (d - triangulate(cams, dn, cell, refine=refine).points) / (2 * h)
    # refine=True converges to 1e-10 mm per step: its differences carry ~1e-7 relative
    assert_allclose(jac, fd, rtol=0, atol=1e-6 * np.abs(jac).max())
    # an independent path: triangulating the projections returns the point, so the
    # triangulation's Jacobian is a left inverse of the forward projection's
    proj = np.zeros((len(x), 4, 3))
    for k, c in enumerate(cams):
        for a in range(3):
            e = np.zeros(3)
            e[a] = 1e-4
            proj[:, 2 * k : 2 * k + 2, a] = (
                cell.project(c, x + e)[0] - cell.project(c, x - e)[0]
            ) / 2e-4
    t = np.concatenate([jac[0], jac[1]], axis=2)
    assert_allclose(t @ proj, np.broadcast_to(np.eye(3), (len(x), 3, 3)), rtol=0, atol=1e-6)


def test_point_covariance_against_monte_carlo(stereo, rng):
    cams, cell, x, uv = stereo
    m, s = 400, 0.05
    draws = uv[:, None] + rng.normal(0, s, (2, m, *uv.shape[1:]))
    pts = triangulate(cams, draws, cell).points  # (m, n, 3)
    cov = unc.point_covariance(
        unc.point_jacobian(cams, uv, cell), np.broadcast_to(s**2 * np.eye(2), (2, len(x), 2, 2))
    )
    ratio = pts.std(axis=0) / np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
    # 400 draws: sd known to +/-3.5 % per point; the median of 30 points far closer
    assert np.median(ratio) == pytest.approx(1.0, abs=0.05)


# --- parameters and the calibration -------------------------------------------------------


def test_parameters_round_trip_and_generators():
    cam = PinholeCamera.look_at(eye=(0, 75, -250), target=(0, 75, 0), f_px=900, size=(912, 1216))
    names = unc.CAMERA_PARAMETERS
    back = unc.camera_from_vector(cam, names, unc.camera_vector(cam, names))
    assert_allclose(back.P, cam.P, rtol=1e-12, atol=1e-9)
    cell = unc.cell_from_vector(RefractiveCell(), ("outer_radius", "axis_x"), [0.5, 1.0])
    assert cell.outer_radius == 133.5 and cell.axis_point[0] == 1.0
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 4))
    pc = unc.ParameterCovariance(names=("fx", "fy", "cx", "cy"), covariance=a @ a.T)
    g = pc.generators()
    assert_allclose(g.T @ g, pc.covariance, rtol=1e-10, atol=1e-12)
    assert unc.ParameterCovariance.from_dict(pc.to_dict()).names == pc.names
    with pytest.raises(ValueError, match="names"):
        unc.camera_vector(cam, ["fx", "bogus"])


def test_sheet_scale_derivative_is_the_printed_sheet_scaled():
    sheet = CalibrationSheet(outer_radius=133.0, reference_angle=np.pi)
    s = 1e-4
    big = dataclasses.replace(sheet, pitch=sheet.pitch * (1 + s))
    a, b = sheet.known_xyz(), big.known_xyz()
    keys = sorted(a)
    xyz = np.array([a[k] for k in keys])
    moved = np.array([b[k] for k in keys])
    d = unc.sheet_scale_derivative(xyz, np.array(keys))
    # the heights scale about the reference row, the arcs about the reference column
    assert_allclose(d, (moved - xyz) / s, rtol=0, atol=2e-3 * np.abs(d).max())


def test_calibration_covariance_against_monte_carlo(rng):
    cam = PinholeCamera.look_at(eye=(0, 75, -262), target=(0, 75, 0), f_px=930, size=(912, 1216))
    th = np.linspace(np.pi - 0.6, np.pi + 0.6, 12)
    yy = np.linspace(20, 130, 10)
    t, y = np.meshgrid(th, yy)
    xyz = np.stack([133 * np.sin(t.ravel()), y.ravel(), 133 * np.cos(t.ravel())], 1)
    uv0 = cam.project(xyz)
    names = ("fx", "fy", "cx", "cy", "rx", "ry", "rz", "tx", "ty", "tz")
    s, m = 0.1, 60
    fits, preds = [], []
    for _ in range(m):
        uv = uv0 + rng.normal(0, s, uv0.shape)
        fit, _ = cam.refine(uv, xyz, loss="linear")
        fits.append(unc.camera_vector(fit, names))
        preds.append(
            np.diag(unc.calibration_covariance(fit, uv, xyz, names=names).parameters.covariance)
        )
    ratio = np.std(fits, axis=0) / np.sqrt(np.mean(preds, axis=0))
    # the rotation vector of a camera looking along +z with v down is near |r| = pi,
    # where it wraps from fit to fit: intrinsics and translation are compared
    keep = [names.index(k) for k in ("fx", "fy", "cx", "cy", "tx", "ty", "tz")]
    # 60 fits: each parameter's sd to +/-9 % (1 sigma)
    assert_allclose(ratio[keep], 1.0, atol=0.3)
    assert np.median(ratio[keep]) == pytest.approx(1.0, abs=0.12)


# --- to strains --------------------------------------------------------------------------


def _grid_points(rng, n_time=3):
    rows, cols = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    th = np.pi + 0.12 * (cols.ravel() - 2)
    y0 = 30 + 12.0 * rows.ravel()
    base = np.stack([37.5 * np.sin(th), y0, 37.5 * np.cos(th)], -1)
    stretch = np.array([5e-4, -1e-3, 5e-4])[None] * np.arange(n_time)[:, None]  # (T, 3)
    xyz = base[None] * (1 + stretch[:, None, :]) + rng.normal(0, 1e-3, (n_time, *base.shape))
    return xr.Dataset(
        {v: (("time", "face", "target"), xyz[:, None, :, i]) for i, v in enumerate("xyz")},
        coords={"time": np.arange(n_time) * 1.0, "face": ["front"], "target": np.arange(30),
                "row": ("target", rows.ravel()), "col": ("target", cols.ravel())},
    )  # fmt: skip


def test_strain_jacobian_against_one_node_at_a_time(rng):
    points = _grid_points(rng)
    mesh = StrainMesh.from_grid(points)
    jac = strain_jacobian(mesh, points)  # (6, T, F, E, 4, 3)
    ref = points.isel(time=0)
    base = mesh.strains(points, reference=ref)
    h = 1e-4
    e = 7  # an inner element: its four nodes are shared with others
    for k, node in enumerate(mesh.nodes[e]):
        for a, v in enumerate("xyz"):
            sel = xr.DataArray((points.target.values == node) * h, dims="target")
            s = mesh.strains(points.assign({v: points[v] + sel}), reference=ref)
            fd = (s["eps_a"] - base["eps_a"]).isel(element=e, face=0).values / h
            assert_allclose(jac[0, :, 0, e, k, a], fd, rtol=1e-3, atol=1e-6)


def test_regression_on_arrays_is_the_library_regression(rng):
    points = _grid_points(rng)
    ref = regression_axial_strain(points, domain="middle_third", specimen_height=100.0)
    lo, hi = ref.attrs["height"]
    y = points["y"].transpose("time", "face", "target").values
    y0 = y[0]
    third = (hi - lo) / 3
    inside = (y0 >= lo + third) & (y0 <= hi - third)
    eps, grad = _regression(y, y0, inside)
    assert_allclose(eps, ref["eps_a"].values, rtol=1e-12, atol=1e-15)
    dy = np.zeros_like(y)
    dy[2, 0, np.flatnonzero(inside[0])[0]] = 1e-3
    e2, _ = _regression(y + dy, y0, inside)
    assert_allclose((e2 - eps)[2, 0] / 1e-3, grad[2, 0, np.flatnonzero(inside[0])[0]], rtol=1e-8)


def test_increment_variance_against_the_share_model(rng):
    a = np.array([0.0, 1.0, 1.5, 2.0, 2.5])  # frame 0: the reference photo, no error
    share, m = 0.5, 200_000
    common = rng.normal(size=(m, 1))
    e = a * (np.sqrt(share) * common + np.sqrt(1 - share) * rng.normal(size=(m, a.size)))
    for window in (slice(0, 1), slice(1, 3), slice(0, 3)):
        inc = e - e[:, window].mean(axis=1, keepdims=True)
        got = unc.increment_variance(a**2, window, share)
        assert_allclose(got, inc.var(axis=0), rtol=0.02, atol=1e-3)
        b = 0.5 * e + rng.normal(size=e.shape) * 0.0  # B = A / 2: covariance = var / 2
        cov = unc.increment_covariance(a**2, 0.25 * a**2, 0.5 * a**2, window, share)
        incb = b - b[:, window].mean(axis=1, keepdims=True)
        assert_allclose(cov, (inc * incb).mean(axis=0), rtol=0.02, atol=1e-3)


def test_log_uncertainty_checks_its_table():
    with pytest.raises(ValueError, match="axial_lode"):
        unc.LogUncertainty({"axial_lode": {"resolution": 0.1}})
    with pytest.raises(ValueError, match="resolution"):
        unc.LogUncertainty({"axial_load": {"resolution": -1.0}})
    u = unc.LogUncertainty({"axial_load": {"resolution": 0.01, "accuracy": 0.005}})
    assert u.random("axial_load") == pytest.approx(0.01 / np.sqrt(12))
    assert u.relative("ram_displacement") == 0.0


# --- the tracker and the pipeline: on, off, and what the results carry --------------------


@pytest.mark.parametrize("method", ["icgn", "biquadratic"])
def test_tracker_covariance_leaves_positions_bit_identical(rng, method):
    from test_tracking import SHAPE, render, start_ds

    from stereotriax.tracking import HybridTracker

    rr, cc = np.mgrid[0:5, 0:5]
    pos = np.stack([rr.ravel(), cc.ravel()], 1) * 26.0 - 52.0 + np.array(SHAPE) / 2
    pos = pos + rng.uniform(-0.5, 0.5, pos.shape)
    clean = render(pos)
    frames = [clean + rng.normal(0, 2.0, SHAPE) for _ in range(6)]
    start = start_ds(pos, rr.ravel(), cc.ravel())
    off = HybridTracker(method, progress=False).track(frames, start)
    on = HybridTracker(method, progress=False, covariance=True).track(frames, start)
    for v in ("u", "v", "zncc", "status"):
        assert np.array_equal(off[v].values, on[v].values, equal_nan=True)
    assert not any(k.endswith("_error") for k in off.data_vars)
    assert "covariance" not in off.attrs["tracker"]  # a default tracker's repr is unchanged
    assert (on["u_random_error"].values[0] == 0).all()  # the reference photo
    assert on["u"].attrs["ancillary_variables"] == "u_random_error"
    # frames 1-5 at rest: scatter of the positions about their mean is the current
    # photos' half of the predicted variance (25 targets x 5 frames: sd to +/-7 %)
    du = on["u"].values[1:] - on["u"].values[1:].mean(0)
    pred = np.sqrt(0.5 * np.mean(on["u_random_error"].values[1:] ** 2))
    assert 0.7 < du.std(ddof=1) * np.sqrt(5 / 4) / pred < 1.4


@pytest.fixture(scope="module")
def small_lab():
    """The front pair through the cell, 1/4 scale: frame 0 and a rest photo, then 1e-3."""
    synthetic = pytest.importorskip("stereotriax.synthetic")
    import importlib

    import cv2

    rig = importlib.import_module("stereotriax.synthetic.rig").paper_rig(
        scale=0.25, faces=("front",)
    )
    eps = np.array([0.0, 0.0, 1e-3])
    times = np.array([0.0, 60.0, 120.0])
    deformation = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    spec = synthetic.Specimen()
    noise = synthetic.CameraNoise(psf_sigma=0.8)
    g = np.random.default_rng(3)
    rgb = {}
    for n, cam in rig.cameras.items():
        rest = synthetic.render(cam, spec, deformation, 0.0, cell=rig.cell)
        moved = synthetic.render(cam, spec, deformation, 120.0, cell=rig.cell)
        rgb[n] = [noise.apply(f, rng=g) for f in (rest, rest, moved)]
    grey = {n: [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in fr] for n, fr in rgb.items()}
    return rig, times, grey, {n: fr[0] for n, fr in rgb.items()}


def test_measure_uncertainty_off_is_bit_identical_and_on_is_linked(small_lab):
    from stereotriax.rig import Face, Test
    from stereotriax.targets import TargetGrid

    rig, times, grey, first = small_lab
    face = Face(name="front", cameras=dict(rig.cameras), cell=rig.cell)
    cell_tol = unc.ParameterCovariance.from_standard_errors(
        {"outer_radius": 0.2, "n_water": 0.002}
    )

    def run(u):
        t = Test([face], grid=TargetGrid(layout="square"), uncertainty=u)
        return t.measure(grey, times=times, first=first)

    off = run(False)
    on = run(unc.SystematicInputs(cell=cell_tol))
    for name in ("points", "strains", "axial"):
        a, b = getattr(off, name), getattr(on, name)
        for v in a.data_vars:
            assert np.array_equal(a[v].values, b[v].values, equal_nan=True), (name, v)
        assert not any(k.endswith("_error") for k in a.data_vars)
    p = on.points
    assert p["x"].attrs["ancillary_variables"] == "x_random_error x_systematic_error"
    assert p["x_random_error"].attrs["standard_name"] == "x standard_error"
    assert p["x_random_error"].attrs["units"] == "mm"
    assert (p["y_random_error"].isel(time=0) == 0).all()
    # the cell's error: large in absolute positions, almost gone in displacements
    sys_abs = float(p["z_systematic_error"].isel(time=2).median())
    sys_disp = float(p["dz_systematic_error"].isel(time=2).median())
    assert sys_abs > 0.005 and sys_disp < 0.01 * sys_abs
    # the cell refined from the first frame (fit_cell): its pose's standard errors and
    # the stated radius and index, one cell error
    kinds = p.attrs["uncertainty_covers"].split("systematic: ")[1].split(", ")
    assert "cell fitted by front" in kinds and "cell" not in kinds  # not the typed one
    assert on.cell["cell_fit_status"].sel(face="front") == STATUS["cell_fit"].fitted
    s = on.strains
    assert (s["eps_a_random_error"].isel(time=2) > 0).all()
    assert on.axial["eps_a_random_error"].sel(domain="whole").isel(time=2).item() > 0
    # the analysis carries them on, the log's channels from a stated resolution
    log = xr.Dataset({"axial_load": ("time", [0.0, 0.0, 0.44])}, coords={"time": times})
    lu = unc.LogUncertainty({"axial_load": {"resolution": 0.002}})
    a = on.analyse(test_log=log, height=150.0, diameter=75.0, log_uncertainty=lu)
    st = a.stiffness.sel(source="local_whole")
    assert np.isfinite(st["E_sec_random_error"].values[2])
    assert a.average["eps_a_regression_random_error"].sel(domain="whole").values[2] > 0
    assert "axial_load" in a.stiffness.attrs["log_uncertainty"]


def test_configuration_tables_build_the_inputs_and_refuse_unknown_keys():
    from stereotriax._schema import uncertainty_table
    from stereotriax.config import _uncertainty
    from stereotriax.errors import ConfigurationError

    table = uncertainty_table().read(
        {"print_scale": 0.001, "cell": {"outer_radius": 0.2},
         "log": {"axial_load": {"resolution": 0.001}}}
    )  # fmt: skip
    inputs, log_unc = _uncertainty({"uncertainty": table}, True, {})
    assert inputs.print_scale == 0.001 and inputs.cell.names == ("outer_radius",)
    assert np.sqrt(inputs.cell.covariance[0, 0]) == 0.2
    assert log_unc.random("axial_load") == pytest.approx(0.001 / np.sqrt(12))
    assert _uncertainty({"uncertainty": table}, False, {}) == (None, None)
    for bad, key in (
        ({"print_sacle": 0.1}, "print_sacle"),
        ({"cell": {"radius": 0.1}}, "radius"),
        ({"log": {"load": {}}}, "load"),
        ({"log": {"axial_load": {"resolution": -1.0}}}, "resolution"),
    ):
        with pytest.raises(ConfigurationError, match=key):
            uncertainty_table().read(bad)
    with pytest.raises(ConfigurationError, match="covariance"):
        _uncertainty({}, True, {"cameras.json": {"front_left": {"names": ["fx"]}}})


# --- the cell's covariance from its self-calibration (cellfit) -------------------------


@pytest.fixture(scope="module")
def seated():
    """Exact pixels of the 1/4-scale front pair through a cell re-seated 0.4 mm, 0.1 deg."""
    synthetic = pytest.importorskip("stereotriax.synthetic")
    import importlib

    rig = importlib.import_module("stereotriax.synthetic.rig").paper_rig(
        scale=0.25, faces=("front",)
    )
    cams = list(rig.cameras.values())
    t = synthetic.Specimen().targets()
    X = np.stack([t[c].values for c in "xyz"], -1)
    c = np.mean([k.center for k in cams], 0)
    ang = np.angle(np.exp(1j * (np.arctan2(X[:, 0], X[:, 2]) - np.arctan2(c[0], c[2]))))
    X = X[np.abs(ang) < np.radians(40.0)][::3]
    d = np.array([np.tan(np.radians(0.1)), 1.0, 0.0])
    actual = dataclasses.replace(rig.cell, axis_point=(0.4, 0.0, 0.0), axis_direction=tuple(d))
    return rig.cell, actual, cams, X


def _pixels(cell, cams, X):
    uv = np.stack([cell.project(k, X)[0] for k in cams])
    assert np.isfinite(uv).all()
    return uv


def test_cell_fit_covariance_is_the_fits_pose_in_the_cells_parameters(seated):
    """Each of the fit's four pose directions, mapped to the cell's parameters, moves the
    triangulated points as cellfit's own parametrisation of the same move does."""
    from stereotriax import cellfit

    nominal, actual, cams, X = seated
    uv = _pixels(actual, cams, X)
    fit = cellfit.fit_cell([(cams, uv)], nominal)
    theta = np.array([fit.values[p] for p in cellfit.PARAMETERS])
    pose = cellfit._Pose(nominal, np.array([0.0, fit.reference_height, 0.0]))
    x0 = triangulate(cams, uv, fit.cell).points
    for j, step in enumerate((0.2, 0.2, 0.05, 0.05)):  # mm, mm, degree, degree
        d = np.zeros(4)
        d[j] = step
        one = dataclasses.replace(fit, covariance=np.outer(d, d), held=())
        cov = unc.cell_fit_covariance(one)
        assert cov.names == unc.POSE_PARAMETERS
        g = cov.generators()[0]
        want = triangulate(cams, uv, pose.cell(theta + d)).points - x0
        got = [triangulate(cams, uv, unc.cell_from_vector(fit.cell, cov.names, s * g)).points
               - x0 for s in (1.0, -1.0)]  # fmt: skip
        err = min(np.abs(v - want).max() for v in got)
        # the maps agree to first order: the rest is the tilt's second order (tan, norm)
        assert err < 0.01 * np.abs(want).max(), (cellfit.PARAMETERS[j], err)


def test_cell_fit_covariance_carries_the_index_error_the_fit_absorbs(seated):
    """A typed water index off by delta moves the refined pose; the covariance's cross
    term predicts that move (the regression of the pose on the index), against two fits."""
    from stereotriax import cellfit

    nominal, actual, cams, X = seated
    uv = _pixels(actual, cams, X)
    delta = 0.002
    exact = cellfit.fit_cell([(cams, uv)], nominal)
    typed = dataclasses.replace(nominal, n_water=nominal.n_water + delta)
    off = cellfit.fit_cell([(cams, uv)], typed)
    stated = unc.ParameterCovariance.from_standard_errors({"outer_radius": 0.1, "n_water": delta})
    cov = unc.cell_fit_covariance(off, stated)
    assert cov.names == ("outer_radius", "n_water", *unc.POSE_PARAMETERS)
    c = cov.covariance
    assert c[0, 0] == pytest.approx(0.01) and c[0, 1] == 0.0  # the radius as stated
    predicted = c[2:, 1] / c[1, 1] * delta  # E[pose | index error delta]
    p_off, p_ex = np.asarray(off.cell.axis_point), np.asarray(exact.cell.axis_point)
    d_off, d_ex = np.asarray(off.cell.axis_direction), np.asarray(exact.cell.axis_direction)
    moved = np.r_[(p_off - p_ex)[[0, 2]], (d_off / d_off[1] - d_ex / d_ex[1])[[0, 2]]]
    assert np.abs(moved).max() > 1e-3  # the fit did absorb part of the index error
    # linear in delta: the fit's move per unit index at its solution (at the nominal
    # pose, half a millimetre off, cellfit's confounding said 3x this move)
    assert_allclose(predicted, moved, atol=0.05 * np.abs(moved).max())
