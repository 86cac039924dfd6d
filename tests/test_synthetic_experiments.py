"""Tests of the notebooks' shared set-up: measured points and chained stages."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereotriax.synthetic import (
    FACE_THETA,
    HomogeneousStrain,
    Specimen,
    ground_truth,
    isotropic,
)
from stereotriax.synthetic.experiments import (
    PAPER_PRECISION,
    PAPER_VOID_RATIO,
    chain,
    consolidation_swelling,
    measured_points,
)


@pytest.fixture(scope="module")
def still():
    """Ground truth of an undeformed specimen over 400 frames, two faces."""
    return ground_truth(
        Specimen(), HomogeneousStrain(eps_a=0.0), np.arange(400.0), faces=("front", "right")
    )


def _local(ds, face):
    """Displacement from the truth in the face frame (tangential, vertical, depth)."""
    th = FACE_THETA[face]
    f = ds.sel(face=face)
    x, y, z = (f[v].values for v in "xyz")
    return np.stack(
        [x * math.cos(th) - z * math.sin(th), y, x * math.sin(th) + z * math.cos(th)], -1
    )


def test_noise_in_the_face_frame(still, rng):
    noisy = measured_points(still, rng=rng, drift=0.0)
    for face in ("front", "right"):
        d = _local(noisy, face) - _local(still, face)
        ok = np.isfinite(d).all(-1)
        std = d[ok].std(axis=0)
        # ~40,000 samples: the std is known to ~0.4 %
        assert_allclose(std, PAPER_PRECISION, rtol=0.02, atol=0)


def test_nan_kept_and_truth_untouched(still, rng):
    before = still["x"].values.copy()
    noisy = measured_points(still, rng=rng)
    assert_allclose(still["x"].values, before, rtol=0, atol=0)
    assert (np.isnan(noisy["x"].values) == np.isnan(still["x"].values)).all()


def test_drift_is_common_to_a_face(still, rng):
    noisy = measured_points(still, rng=rng, sigma=(0.0, 0.0, 0.0), drift=0.005)
    d = (noisy["y"] - still["y"]).sel(face="front").values  # (time, target)
    cols = np.isfinite(d[0])
    spread = np.nanstd(d[:, cols], axis=1)
    assert spread.max() < 1e-12  # all targets of a face move together
    assert_allclose(d[0, cols], 0.0, rtol=0, atol=1e-15)  # starts at zero
    assert_allclose(np.sqrt(np.mean(d[:, cols][:, 0] ** 2)), 0.005, rtol=1e-9, atol=0)
    other = (noisy["y"] - still["y"]).sel(face="right").values
    assert np.nanmax(np.abs(np.nanmean(other, axis=1) - d[:, cols][:, 0])) > 1e-4


def test_measured_points_rejects_bad_input(still, rng):
    with pytest.raises(TypeError, match="Generator"):
        measured_points(still, rng=0)
    with pytest.raises(ValueError, match="sigma"):
        measured_points(still, rng=rng, sigma=(0.1, -1.0, 0.0))
    with pytest.raises(ValueError, match="face"):
        measured_points(still.assign_coords(face=["front", "top"]), rng=rng)


def _two_stages(case):
    s1 = isotropic(p_start=70.0, p_end=300.0, photo_interval=3600.0, case=case, end_ratio=0.3)
    kw = {"height": s1.end_height, "radius": s1.end_radius}
    if case == "L":
        kw["axis"] = tuple(s1.deformation.drift_vector(s1.times[-1])[[0, 2]])
    s2 = isotropic(
        p_start=300.0, p_end=250.0, photo_interval=3600.0, case=case, end_ratio=0.3, **kw
    )
    return s1, s2


@pytest.mark.parametrize("case", ["NL", "L"])
def test_chain_is_continuous_and_cumulative(case):
    s1, s2 = _two_stages(case)
    ch = chain([s1, s2])
    assert ch.times.size == s1.times.size + s2.times.size - 1
    assert (np.diff(ch.times) > 0).all()
    # cumulative strains: products of the stretches
    ea = 1 - (1 - s1.truth.eps_a.values[-1]) * (1 - s2.truth.eps_a.values[-1])
    assert_allclose(ch.truth.eps_a.values[-1], ea, rtol=0, atol=1e-15)
    # the deformation is continuous across the junction and ends where stage 2 ends
    xyz = Specimen().targets()
    p = np.stack([xyz[v].values for v in "xyz"], -1)
    t_j = s1.times[-1]
    assert_allclose(ch.deformation(p, t_j - 1e-9), ch.deformation(p, t_j), rtol=0, atol=1e-9)
    end = s2.deformation(s1.deformation(p, t_j), s2.times[-1])
    assert_allclose(ch.deformation(p, ch.times[-1]), end, rtol=0, atol=1e-12)
    assert_allclose(ch.deformation.inverse(end, ch.times[-1]), p, rtol=0, atol=1e-9)


@pytest.mark.parametrize("case", ["NL", "L"])
def test_chained_analytic_strain_matches_the_points(case):
    s1, s2 = _two_stages(case)
    ch = chain([s1, s2])
    sp = Specimen()
    gt = ground_truth(sp, ch, [ch.times[-1]], faces=("front",))
    y0 = gt["Y0"].values[0]
    ok = np.isfinite(y0)
    ax = np.array([ch.truth.axis_x.values[-1], ch.truth.axis_z.values[-1]])
    r = np.hypot(gt.x.values[0, 0] - ax[0], gt.z.values[0, 0] - ax[1])
    _, er = ch.deformation.strain(y0[ok], ch.times[-1])
    assert_allclose(1 - r[ok] / sp.radius, er, rtol=0, atol=1e-12)


def test_chained_log_gives_the_true_strains():
    from stereotriax.triaxial import global_strains

    ch = chain(list(_two_stages("L")))
    g = global_strains(ch.log, H0=ch.height, D0=2 * ch.radius)
    for v in ("eps_a", "eps_v", "eps_r"):
        assert_allclose(g[v].values, ch.truth[v].values, rtol=0, atol=1e-12)


@pytest.mark.parametrize("case", ["NL", "L"])
def test_consolidation_swelling_matches_the_paper_void_ratios(case):
    st = consolidation_swelling(case, photo_scale=6.0)
    e0, e1 = PAPER_VOID_RATIO[case]
    # the stages' slopes are set from the void ratios; creep and swelling are counted with
    # the start void ratio, so the match is to ~1e-4 in strain
    assert_allclose(st.truth.eps_v.values[-1], (e0 - e1) / (1 + e0), rtol=0, atol=2e-4)
    assert list(np.unique(st.truth.stage.values)) == [0, 1, 2]


def test_chain_needs_stages():
    with pytest.raises(ValueError, match="empty"):
        chain([])
