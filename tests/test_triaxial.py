"""Tests of stereotriax.triaxial against an analytic undrained stage.

The stage is built here: a modified hyperbola secant law E(eps) = E0/(1+(eps/eps_ref)^a),
undrained (constant volume), with its own test log (load, ram, volume, pressures) and
the surface points of the homogeneously deforming specimen at photo times.
"""

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax.strain import StrainMesh, face_average
from stereotriax.triaxial import (
    align,
    degradation_curve,
    fit_modified_hyperbola,
    global_strains,
    loading_branches,
    modified_hyperbola,
    modulus_at,
    p_eff,
    poisson_ratio,
    read_test_log,
    secant_modulus,
    tangent_modulus,
    undrained_shear,
)

H0, D0 = 150.0, 75.0
A0 = np.pi * D0**2 / 4
E0, EPS_REF, A_EXP = 150.0, 5e-4, 0.9  # MPa, 1, 1
RATE = 0.006 / 3600  # 0.6 %/hour


def e_true(eps):
    return E0 / (1 + (np.abs(eps) / EPS_REF) ** A_EXP)


def q_true(eps):
    return 1000.0 * e_true(eps) * eps  # kPa


def stage_log(t, eps, *, dv=None):
    """A DataFrame test log for an axial strain history eps(t), undrained by default."""
    dv = np.zeros_like(eps) if dv is None else dv
    v0 = A0 * H0
    area = A0 * (1 - dv / v0) / (1 - eps)
    q = q_true(eps)
    return pd.DataFrame(
        {
            "time": t,
            "axial_load": q * area / 1e6,
            "ram_displacement": eps * H0,
            "cell_pressure": np.full_like(t, 450.0),
            "pore_pressure": 200.0 + 0.4 * q,
            "volume_change": dv,
        }
    )


@pytest.fixture
def monotonic():
    t = np.arange(0.0, 0.15 / RATE + 1, 30.0)
    return t, RATE * t


# --- the log ----------------------------------------------------------------------


def test_read_test_log_dataframe_csv_and_mapping(tmp_path, monotonic):
    t, eps = monotonic
    df = stage_log(t, eps)
    log = read_test_log(df)
    assert log.sizes["time"] == t.size
    assert log.axial_load.attrs["units"] == "kN"
    assert log.volume_change.attrs["units"] == "mm3"
    assert_allclose(log.ram_displacement, eps * H0, rtol=0, atol=1e-12)
    renamed = df.rename(columns={"axial_load": "Load (kN)", "time": "t_s"})
    path = tmp_path / "log.csv"
    renamed.drop(columns="pore_pressure").to_csv(path, index=False)
    log2 = read_test_log(
        path, columns={"axial_load": "Load (kN)", "time": "t_s", "pore_pressure": None}
    )
    assert "pore_pressure" not in log2
    assert_allclose(log2.axial_load, log.axial_load, rtol=1e-14, atol=0)


def test_read_test_log_bad_input(monotonic):
    t, eps = monotonic
    df = stage_log(t, eps)
    with pytest.raises(ValueError, match="lacks the columns"):
        read_test_log(df.drop(columns="volume_change"))
    with pytest.raises(ValueError, match="unknown keys"):
        read_test_log(df, columns={"load": "axial_load"})
    bad = df.copy()
    bad.loc[5, "time"] = bad.loc[3, "time"]
    with pytest.raises(ValueError, match="strictly increasing"):
        read_test_log(bad)
    bad = df.astype({"axial_load": object})
    bad.loc[2, "axial_load"] = "n/a"
    with pytest.raises(ValueError, match="not numeric"):
        read_test_log(bad)
    with pytest.raises(TypeError, match="DataFrame"):
        read_test_log(42)


def test_read_test_log_datetimes():
    df = stage_log(np.arange(5.0), np.linspace(0, 1e-3, 5))
    df["time"] = pd.date_range("2026-12-13 09:00", periods=5, freq="10s").astype(str)
    log = read_test_log(df)
    assert np.issubdtype(log.time.dtype, np.datetime64)
    assert_allclose(log.elapsed, [0, 10, 20, 30, 40], rtol=0, atol=0)


def test_align_interpolates_and_flags(monotonic):
    t = np.array([0.0, 10.0, 20.0, 30.0, 200.0, 210.0])  # a gap from 30 s to 200 s
    df = stage_log(t, RATE * t)
    log = read_test_log(df)
    photos = np.array([-5.0, 0.0, 5.0, 25.0, 100.0, 205.0, 210.0, 220.0])
    al = align(log, photos)
    ok = al.status.values == 0
    assert_allclose(al.status, [1, 0, 0, 0, 2, 0, 0, 1], rtol=0, atol=0)
    # ram displacement is linear in time: interpolation is exact
    assert_allclose(al.ram_displacement[ok], RATE * photos[ok] * H0, rtol=0, atol=1e-12)
    assert al.ram_displacement[~ok].isnull().all()
    assert "flag_meanings" in al.status.attrs
    with pytest.raises(ValueError, match="strictly increasing"):
        align(log, [0.0, 5.0, 4.0])
    with pytest.raises(TypeError, match="datetime64"):
        align(log, np.array(["2026-12-13T09:00"], dtype="datetime64[s]"))
    wide = align(log, photos, max_gap=500.0)
    assert wide.status.values[4] == 0
    # a photo at a logged row is no gap, the log's last row after a long step too (a log
    # that grows while the test is watched ends there)
    short = read_test_log(stage_log(t[:5], RATE * t[:5]))
    end = align(short, np.array([0.0, 25.0, 100.0, 200.0]))
    assert_allclose(end.status, [0, 0, 2, 0], rtol=0, atol=0)
    assert_allclose(end.ram_displacement[3], RATE * 200.0 * H0, rtol=0, atol=1e-12)


def test_align_datetimes():
    df = stage_log(np.arange(5.0), np.linspace(0, 1e-3, 5))
    df["time"] = pd.date_range("2026-12-13 09:00", periods=5, freq="10s")
    log = read_test_log(df)
    photos = np.datetime64("2026-12-13T09:00:05") + np.arange(3) * np.timedelta64(10, "s")
    al = align(log, photos)
    assert_allclose(al.ram_displacement, H0 * np.array([1, 3, 5]) * 1e-3 / 8, rtol=0, atol=1e-12)


# --- global strains and stresses ----------------------------------------------------


def test_global_strains_undrained_identities(monotonic):
    t, eps = monotonic
    gs = global_strains(read_test_log(stage_log(t, eps)), H0=H0, D0=D0)
    assert_allclose(gs.eps_a, eps, rtol=0, atol=1e-15)
    assert_allclose(gs.eps_v, 0.0, rtol=0, atol=0)
    # eps_v = 0: eps_r = 1 - 1/sqrt(1 - eps_a); A = A0/(1 - eps_a)
    assert_allclose(gs.eps_r, 1 - 1 / np.sqrt(1 - eps), rtol=0, atol=1e-15)
    assert_allclose(gs.area_corrected, A0 / (1 - eps), rtol=1e-14, atol=0)
    assert_allclose(gs.q, q_true(eps), rtol=1e-12, atol=1e-9)
    s3 = 450.0 - (200.0 + 0.4 * q_true(eps))
    assert_allclose(gs.sigma3_eff, s3, rtol=0, atol=1e-9)
    assert_allclose(gs.p_eff, s3 + q_true(eps) / 3, rtol=0, atol=1e-9)
    assert_allclose(p_eff(300.0, 150.0), 200.0, rtol=0, atol=1e-12)
    # signs: shortening is positive axial strain, the undrained specimen bulges
    assert (gs.eps_a[1:] > 0).all()
    assert (gs.eps_r[1:] < 0).all()
    assert gs.q.attrs["units"] == "kPa"
    # at 10 %: eps_r = -0.054093 (paper Eq. 7 corrected; the misprint would give 1.0)
    k = np.argmin(np.abs(eps - 0.1))
    assert_allclose(gs.eps_r[k], 1 - 1 / np.sqrt(1 - eps[k]), rtol=0, atol=1e-15)


def test_global_strains_drained_identities():
    e = np.linspace(0, 0.02, 11)
    v0 = A0 * H0
    # one-dimensional (K0) compression: eps_v = eps_a -> eps_r = 0
    log = read_test_log(stage_log(np.arange(11.0), e, dv=e * v0))
    gs = global_strains(log, H0=H0, D0=D0)
    assert_allclose(gs.eps_r, 0.0, rtol=0, atol=1e-15)
    assert_allclose(gs.area_corrected, A0, rtol=1e-14, atol=0)
    # isotropic: eps_a = eps_r = e -> eps_v = 1 - (1 - e)^3, water expelled positive
    log = read_test_log(stage_log(np.arange(11.0), e, dv=(1 - (1 - e) ** 3) * v0))
    gs = global_strains(log, H0=H0, D0=D0)
    assert_allclose(gs.eps_r, e, rtol=0, atol=1e-15)
    assert (gs.eps_v[1:] > 0).all()
    # reference: strains count from the stage start
    gs5 = global_strains(log, H0=H0, D0=D0, reference=5)
    assert_allclose(gs5.eps_a[5], 0.0, rtol=0, atol=0)
    with pytest.raises(ValueError, match="H0"):
        global_strains(log, H0=-1, D0=D0)
    with pytest.raises(ValueError, match="ram_displacement"):
        global_strains(log.drop_vars("ram_displacement"), H0=H0, D0=D0)


# --- stiffness ----------------------------------------------------------------------


def test_secant_and_tangent_modulus(monotonic):
    t, eps = monotonic
    gs = global_strains(read_test_log(stage_log(t, eps)), H0=H0, D0=D0)
    sec = secant_modulus(gs)
    assert sec.status.values[0] == 2 - 1  # strain_too_small at the start
    assert np.isnan(sec.E_sec.values[0])
    assert_allclose(sec.E_sec[1:], e_true(eps[1:]), rtol=1e-10, atol=0)
    assert sec.E_sec.attrs["units"] == "MPa"
    assert_allclose(modulus_at(sec, 1e-4), e_true(1e-4), rtol=0.01, atol=0)
    # tangent: d(q)/d(eps) = E0 (1 + (1 - a) x^a)/(1 + x^a)^2, x = eps/eps_ref
    tan = tangent_modulus(gs, n=5)
    x = eps / EPS_REF
    dq = E0 * (1 + (1 - A_EXP) * x**A_EXP) / (1 + x**A_EXP) ** 2
    sel = eps > 0.002
    assert_allclose(tan.E_tan.values[sel][:-2], dq[sel][:-2], rtol=0.01, atol=0)
    assert np.isnan(tan.E_tan.values[:2]).all()
    # exact for a straight line
    tl = tangent_modulus(np.linspace(0, 50, 9), np.linspace(0, 1e-3, 9), n=3)
    assert_allclose(tl.E_tan[1:-1], 50.0, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="odd"):
        tangent_modulus(gs, n=4)
    with pytest.raises(ValueError, match="same length"):
        secant_modulus(np.zeros(3), np.zeros(4))


def test_undrained_shear():
    sec = secant_modulus(np.array([0.0, 30.0, 50.0]), np.array([0.0, 1e-4, 2e-4]))
    sh = undrained_shear(sec)
    assert_allclose(sh.G_sec[1:], np.array([300.0, 250.0]) / 3, rtol=1e-12, atol=0)
    assert_allclose(sh.gamma_u, [0.0, 1.5e-4, 3e-4], rtol=0, atol=1e-18)
    assert sh.G_sec.attrs["units"] == "MPa"


# --- Poisson's ratio ----------------------------------------------------------------


def test_poisson_ratio_nominal_drift_and_log():
    e = np.linspace(0, 0.1, 201)
    lat = 1 - 1 / np.sqrt(1 - e)  # undrained nominal radial strain
    log = poisson_ratio(e, lat, measure="log")
    assert_allclose(log.nu, 0.5, rtol=0, atol=1e-12)
    # nominal secant at 10 %: (1/sqrt(0.9) - 1)/0.1 = 0.540925...
    two = poisson_ratio(e[[0, -1]], lat[[0, -1]])
    assert_allclose(two.nu, (1 / np.sqrt(0.9) - 1) / 0.1, rtol=0, atol=1e-12)
    assert_allclose(two.nu, 0.5409, rtol=0, atol=1e-4)
    # over the whole path the nominal regression slope lies between 0.5 and 0.541
    nom = poisson_ratio(e, lat)
    assert 0.505 < float(nom.nu) < 0.541
    # tiny strains: nominal and log agree on 0.5
    small = poisson_ratio(e, lat, range=(0, 5e-4))
    assert_allclose(small.nu, 0.5, rtol=0, atol=2e-4)
    pair = poisson_ratio(e, (lat, lat), measure="log")
    assert_allclose(pair.nu, 0.5, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="measure must be one of"):
        poisson_ratio(e, lat, measure="green")
    with pytest.raises(ValueError, match="same shape"):
        poisson_ratio(e, lat[:-1])
    with pytest.raises(ValueError, match="at least"):
        poisson_ratio(e, lat, range=(0.5, 0.6))


def test_poisson_ratio_stderr_with_noise(rng):
    e = np.linspace(0, 5e-4, 360)
    lat = -0.45 * e + rng.normal(0, 1e-6, e.size)
    res = poisson_ratio(e, lat)
    se = float(res.nu_stderr)
    assert 0 < se < 0.01
    assert abs(float(res.nu) - 0.45) < 4 * se


# --- the synthetic stage end to end -------------------------------------------------


def surface_points(eps_photo):
    """Front and rear faces of a homogeneously deforming undrained specimen."""
    R = D0 / 2
    rows, cols = np.meshgrid(np.arange(13), np.arange(-4, 5), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    th = np.array([0.0, np.pi])[:, None] + cols[None] * 10.0 / R  # (F, N)
    y = np.broadcast_to(15.0 + 10.0 * rows, th.shape)
    la = 1 - eps_photo[:, None, None]  # axial stretch about the base y = 0
    lr = 1 / np.sqrt(la)  # constant volume
    x = lr * R * np.sin(th)
    z = lr * R * np.cos(th)
    return xr.Dataset(
        {
            "x": (("time", "face", "target"), x),
            "y": (("time", "face", "target"), la * y),
            "z": (("time", "face", "target"), z),
        },
        coords={
            "face": ["front", "rear"],
            "target": np.arange(rows.size),
            "row": ("target", rows),
            "col": ("target", cols),
            "Y0": (("face", "target"), y),
            "theta0": (("face", "target"), th),
        },
    )


def test_synthetic_stage_secant_modulus_and_poisson():
    # the log every 5 s (interpolating a 30 s log at the photo times would already
    # cost 1 % of the secant modulus at 0.006 % strain, where q is most curved)
    t = np.arange(0.0, 0.011 / RATE, 5.0)
    log = read_test_log(stage_log(t, RATE * t))
    # photos every 30 s to 1 %, offset 7 s from the log's samples
    tp = np.arange(7.0, 0.01 / RATE, 30.0)
    tp = np.concatenate([[0.0], tp])
    pts = surface_points(RATE * tp).assign_coords(time=tp)
    al = align(log, pts)
    assert (al.status == 0).all()
    gs = global_strains(al, H0=H0, D0=D0)
    strains = StrainMesh.from_grid(pts).strains(pts)
    avg = face_average(strains)
    # image axial strain replaces the ram's in the secant modulus
    sec = secant_modulus(gs.q.values, avg.eps_a.values)
    good = avg.eps_a.values > 2e-5
    assert_allclose(sec.E_sec.values[good], e_true(RATE * tp[good]), rtol=0.01, atol=0)
    assert_allclose(modulus_at(sec, 1e-4), e_true(1e-4), rtol=0.01, atol=0)
    # Poisson's ratio from eps_a against (eps_r + eps_theta)/2, small-strain range
    nu = poisson_ratio(avg.eps_a, (avg.eps_r, avg.eps_theta), range=(0, 5e-4))
    assert_allclose(nu.nu, 0.5, rtol=0.01, atol=0)
    nu_log = poisson_ratio(avg.eps_a, (avg.eps_r, avg.eps_theta), measure="log")
    assert_allclose(nu_log.nu, 0.5, rtol=0, atol=1e-9)


# --- degradation curve and the hyperbola --------------------------------------------


def cycle(n=360, peak=5e-4):
    """Load to peak along the law, unload along a Masing branch (stiffer)."""
    up = np.linspace(0, peak, n // 2)
    qp = q_true(peak)
    down = peak - np.linspace(0, peak, n // 2)[1:]
    qd = qp - 2 * q_true((peak - down) / 2)
    return np.concatenate([up, down]), np.concatenate([q_true(up), qd])


def test_degradation_curve_from_cycles_and_monotonic(monotonic):
    _, eps = monotonic
    stages = [cycle(), cycle(), (eps, q_true(eps))]
    curve = degradation_curve(stages, bins_per_decade=10, min_strain=1e-5)
    assert curve.E_sec.attrs["units"] == "MPa"
    assert (np.diff(curve.eps_a) > 0).all()
    # bin means of the true secant modulus over the loading samples that fall in each bin
    e_all = np.concatenate([cycle()[0][:180], cycle()[0][:180], eps])
    for lo, hi, got, n in zip(
        curve.bin_lower.values,
        curve.bin_upper.values,
        curve.E_sec.values,
        curve.n_points.values,
        strict=True,
    ):
        inside = e_all[(e_all >= lo) & (e_all < hi)]
        assert n == inside.size
        assert_allclose(got, e_true(inside).mean(), rtol=1e-9, atol=0)
    # log-spaced bins: ten per decade
    assert_allclose(np.log10(curve.bin_upper / curve.bin_lower), 0.1, rtol=0, atol=1e-12)
    # the curve follows the law within 1 %
    assert_allclose(curve.E_sec, e_true(curve.eps_a), rtol=0.01, atol=0)
    with pytest.raises(ValueError, match="empty"):
        degradation_curve([])


def test_fit_modified_hyperbola_recovers_parameters(rng):
    e = np.logspace(-5, -1, 40)
    fit = fit_modified_hyperbola(e, e_true(e))
    assert_allclose([fit.E0, fit.eps_ref, fit.a], [E0, EPS_REF, A_EXP], rtol=1e-6, atol=0)
    assert fit.rms < 1e-6
    noisy = e_true(e) * (1 + rng.normal(0, 0.01, e.size))
    fit = fit_modified_hyperbola(e, noisy)
    for got, se, true in [
        (fit.E0, fit.E0_stderr, E0),
        (fit.eps_ref, fit.eps_ref_stderr, EPS_REF),
        (fit.a, fit.a_stderr, A_EXP),
    ]:
        assert se > 0
        assert abs(got - true) < 4 * se
    assert_allclose(fit.eps_ref, EPS_REF, rtol=0.05, atol=0)
    fixed = fit_modified_hyperbola(e, e_true(e), E0=E0)
    assert fixed.E0_stderr == 0
    assert_allclose([fixed.eps_ref, fixed.a], [EPS_REF, A_EXP], rtol=1e-6, atol=0)
    ds = fit.to_dataset()
    assert ds.E0.attrs["units"] == "MPa"
    assert_allclose(fit.predict(fit.eps_ref), fit.E0 / 2, rtol=1e-12, atol=0)
    assert_allclose(modified_hyperbola(EPS_REF, E0=E0, eps_ref=EPS_REF, a=A_EXP), E0 / 2)
    with pytest.raises(ValueError, match="more than"):
        fit_modified_hyperbola(e[:3], e_true(e[:3]))


# --- the synthetic laboratory (stereotriax.synthetic.stages) -------------------------


def test_synthetic_laboratory_monotonic_stage():
    """Image strains of the lab's undrained stage + its log recover E_sec and nu_u."""
    syn = pytest.importorskip("stereotriax.synthetic")
    spec = syn.Specimen.paper()
    law = syn.ModifiedHyperbola.kasaoka()
    stage = syn.monotonic_undrained(law, case="L", eps_max=0.01, intervals=((0.01, 30.0),))
    pts = syn.ground_truth(spec, stage, faces=("front", "rear"))
    mesh = StrainMesh.from_grid(pts, layout=spec.grid, n_columns=spec.n_columns)
    s = mesh.strains(pts, axis="fitted")
    avg = face_average(s)
    log = read_test_log(stage.log.to_dataframe().reset_index())
    al = align(log, pts)
    assert (al.status == 0).all()
    gs = global_strains(al, H0=stage.height, D0=2 * stage.radius)
    # the log's ram includes bedding and compliance: the global modulus is too soft
    assert modulus_at(secant_modulus(gs), 1e-4) < 0.8 * float(law.secant(1e-4))
    sec = secant_modulus(gs.q.values, avg.eps_a.values)
    good = avg.eps_a.values > 2e-5
    true_eps = stage.truth.eps_a.values
    assert_allclose(avg.eps_a, true_eps, rtol=0, atol=1e-12)
    assert_allclose(sec.E_sec.values[good], law.secant(true_eps[good]), rtol=0.01, atol=0)
    assert_allclose(modulus_at(sec, 1e-4), law.secant(1e-4), rtol=0.01, atol=0)
    nu = poisson_ratio(avg.eps_a, (avg.eps_r, avg.eps_theta), range=(0, 5e-4))
    assert_allclose(nu.nu, 0.5, rtol=0.01, atol=0)
    # the lubricated specimen drifts: about the fitted axis eps_r is the true one
    assert_allclose(avg.eps_r, stage.truth.eps_r, rtol=0, atol=1e-9)
    cell = face_average(mesh.strains(pts, axis="cell"))
    assert np.abs(cell.eps_r - stage.truth.eps_r).max() > 1e-5


def test_loading_branches_and_degradation_from_the_lab():
    syn = pytest.importorskip("stereotriax.synthetic")
    law = syn.ModifiedHyperbola.kasaoka()
    cycles = syn.small_strain_cycles(law, case="uniform")
    branches = loading_branches(cycles.truth)
    assert len(branches) == 3
    assert all(b.eps_a.values[-1] == pytest.approx(5e-4, abs=1e-12) for b in branches)
    # Masing reloading from the cycle start: secant = E_backbone(strain increment / 2)
    sec = secant_modulus(branches[1])
    de = sec.eps_a.values[1:]
    assert_allclose(sec.E_sec.values[1:], law.secant(de / 2), rtol=1e-9, atol=0)
    mono = syn.monotonic_undrained(law, case="uniform")
    curve = degradation_curve([branches[0], mono.truth], min_strain=1e-5)
    assert_allclose(curve.E_sec, law.secant(curve.eps_a), rtol=0.01, atol=0)
    fit = fit_modified_hyperbola(curve.eps_a, curve.E_sec)
    assert_allclose([fit.E0, fit.eps_ref, fit.a], [law.E0, law.eps_ref, law.a], rtol=0.01)


def test_loading_branches_ignore_noise(rng):
    e, qq = cycle()
    e2 = np.concatenate([e, e[1:]])
    q2 = np.concatenate([qq, qq[1:]])
    noisy = e2 + rng.normal(0, 3e-6, e2.size)  # as large as a step
    assert len(loading_branches(q2, e2)) == 2
    assert len(loading_branches(q2, noisy)) > 2  # every jitter is a reversal
    br = loading_branches(q2, noisy, min_amplitude=3e-5)
    assert len(br) == 2
    assert br[0].eps_a.values.max() > 4.9e-4
