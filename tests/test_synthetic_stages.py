"""Deformation presets, the degradation law, the test stages and the ground truth.

Checks are analytic or independent formulations: pairwise distances, chords, a
closed-mesh volume (divergence theorem) and adaptive quadrature of the profile,
finite differences, scipy's rotation as a peer library.
"""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st_
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import quad
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from stereotriax.synthetic import (
    FACE_THETA,
    Apparatus,
    Barrelling,
    HomogeneousStrain,
    Lubricated,
    ModifiedHyperbola,
    RigidMotion,
    SliceBarrelling,
    Specimen,
    compose,
    creep,
    ground_truth,
    isotropic,
    masing_response,
    monotonic_undrained,
    paper_programme,
    rotation_matrix,
    small_strain_cycles,
)

H, R = 150.0, 37.5


@pytest.fixture(scope="module")
def targets():
    t = Specimen().targets()
    return t, np.stack([t["x"].values, t["y"].values, t["z"].values], -1)


def _mesh_volume_at(deformation, t, n_theta, n_y, height, radius):
    th = np.linspace(0, 2 * np.pi, n_theta)
    Y = np.linspace(0, height, n_y)
    TH, YY = np.meshgrid(th, Y, indexing="ij")
    P = np.stack([radius * np.sin(TH), YY, radius * np.cos(TH)], -1)
    Q = deformation(P, t)
    Q[-1] = Q[0]  # close the seam exactly
    a, b, c, d = Q[:-1, :-1], Q[1:, :-1], Q[1:, 1:], Q[:-1, 1:]
    vol = 0.0
    for p, q, r in ((a, b, c), (a, c, d)):
        vol += np.einsum("...i,...i", p, np.cross(q, r)).sum()
    centres = deformation(np.array([[0.0, 0.0, 0.0], [0.0, height, 0.0]]), t)
    bottom, top = Q[:, 0], Q[:, -1]
    for ring, centre, sign in ((bottom, centres[0], 1.0), (top, centres[1], -1.0)):
        p, q = ring[:-1], ring[1:]
        vol += sign * np.einsum("i,...i", centre, np.cross(q, p)).sum()
    return abs(vol) / 6.0


def _mesh_volume(deformation, t, *, n_theta=181, n_y=121, height=H, radius=R):
    """Volume enclosed by the deformed specimen surface (divergence theorem).

    The lateral surface is a (theta, Y) grid mapped by the deformation; the end caps
    are fans to the mapped centres of the platens. Sum of signed tetrahedra to the
    origin: V = sum det[a, b, c] / 6 over consistently oriented triangles. The
    O(h^2) error of the chords along Y is removed by Richardson extrapolation
    (meshes of n_y and 2 n_y - 1 rows); the error along theta is a fixed factor
    (polygon / circle) common to every axisymmetric shape, which ratios cancel.
    """
    v1 = _mesh_volume_at(deformation, t, n_theta, n_y, height, radius)
    v2 = _mesh_volume_at(deformation, t, n_theta, 2 * n_y - 1, height, radius)
    return (4 * v2 - v1) / 3


# --- deformations ------------------------------------------------------------------------


def test_rotation_matrix_matches_scipy(rng):
    for _ in range(5):
        w = rng.normal(size=3)
        assert_allclose(rotation_matrix(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-14)


def test_rigid_motion_keeps_all_pairwise_distances(targets, rng):
    _, X = targets
    d0 = pdist(X)
    motion = RigidMotion(
        translation=lambda t: np.array([0.3, -1.0, 2.0]) * t,
        rotation=lambda t: np.array([0.02, 0.3, -0.05]) * t,
        centre=(1.0, 75.0, -2.0),
    )
    for t in (0.0, 0.5, 3.0):
        Xc = motion(X, t)
        assert_allclose(pdist(Xc), d0, rtol=1e-12, atol=0)
        assert_allclose(motion.inverse(Xc, t), X, rtol=0, atol=1e-11)
    # and it moved: rotation about y by 0.9 rad is not the identity
    assert np.abs(motion(X, 3.0) - X).max() > 10
    ea, er = motion.strain(np.array([0.0, 75.0]), 3.0)
    assert_array_equal(ea, 0) and assert_array_equal(er, 0)


_vec = st_.lists(st_.floats(-3.0, 3.0), min_size=3, max_size=3)


@settings(max_examples=40, deadline=None)
@given(rotation=_vec, translation=_vec)
def test_rigid_motion_property(rotation, translation):
    X = np.array([[R, 0.0, 0.0], [0.0, H, -R], [-R, 75.0, 1.0], [3.0, 20.0, R], [0.0, 0, 0]])
    motion = RigidMotion(rotation=rotation, translation=translation, centre=(0.0, 75.0, 0.0))
    Xc = motion(X)
    assert_allclose(pdist(Xc), pdist(X), rtol=1e-12, atol=1e-12)
    # orientation preserved (proper rotation): signed volume of a tetrahedron kept
    v0 = np.linalg.det(X[1:4] - X[0])
    assert_allclose(np.linalg.det(Xc[1:4] - Xc[0]), v0, rtol=1e-10)


def test_homogeneous_strain_gives_its_strain(targets):
    t, X = targets
    eps_a, eps_r = 0.012, -0.004
    d = HomogeneousStrain(eps_a=eps_a, eps_r=eps_r)
    Xc = d(X, 0.0)
    # vertical distances between targets of one column
    col = (t["col"].values == 5).nonzero()[0]
    L0 = np.diff(X[col, 1])
    L = np.diff(Xc[col, 1])
    assert_allclose(-(L - L0) / L0, eps_a, rtol=0, atol=1e-14)
    # chords between neighbours of a row
    row = (t["row"].values == 2).nonzero()[0]
    c0 = np.linalg.norm(np.diff(X[row], axis=0), axis=-1)
    c = np.linalg.norm(np.diff(Xc[row], axis=0), axis=-1)
    assert_allclose(-(c - c0) / c0, eps_r, rtol=0, atol=1e-14)
    # bottom platen fixed
    assert_allclose(d(np.array([[10.0, 0.0, 5.0]]))[0, 1], 0.0, atol=1e-15)


def test_homogeneous_undrained_keeps_volume():
    d = HomogeneousStrain(eps_a=lambda t: 0.15 * t)  # eps_r from constant volume
    v0 = _mesh_volume(d, 0.0)
    for t in (0.003, 0.3, 1.0):
        assert_allclose(_mesh_volume(d, t) / v0, 1.0, rtol=0, atol=1e-12)
    # and the mesh volume is the cylinder's to discretisation accuracy
    assert_allclose(v0, np.pi * R**2 * H, rtol=1e-3)


@pytest.mark.parametrize(
    ("shape", "f"),
    [("sine", lambda xi: np.sin(np.pi * xi)), ("parabolic", lambda xi: 4 * xi * (1 - xi))],
)
@pytest.mark.parametrize("end_ratio", [0.0, 0.4])
@pytest.mark.parametrize("eps_v", [0.0, 0.02])
def test_barrelling_profile_and_volume(shape, f, end_ratio, eps_v):
    eps_a = 0.1
    b = Barrelling(eps_a=eps_a, eps_v=eps_v, height=H, end_ratio=end_ratio, shape=shape)
    Y = np.linspace(0, H, 31)
    pts = np.stack([R * np.sin(0.4 + 0 * Y), Y, R * np.cos(0.4 + 0 * Y)], -1)
    cur = b(pts)
    w = np.hypot(cur[:, 0], cur[:, 2]) / R - 1
    w_mid = w[15]
    # stated analytic form
    assert_allclose(w, w_mid * (end_ratio + (1 - end_ratio) * f(Y / H)), rtol=0, atol=1e-14)
    assert_allclose(b.radial_profile(Y), w, rtol=0, atol=1e-15)
    assert_allclose(b.strain(Y)[1], -w, rtol=0, atol=1e-15)
    assert_allclose(cur[:, 1], Y * (1 - eps_a), rtol=0, atol=1e-12)
    # volume by adaptive quadrature of pi r'(y')^2 dy' over the current height

    def area(yc):
        Y0 = yc / (1 - eps_a)
        p = b(np.array([[R, Y0, 0.0]]))[0]
        return np.pi * (p[0] ** 2 + p[2] ** 2)

    vol, _ = quad(area, 0, H * (1 - eps_a), epsabs=0, epsrel=1e-13, limit=200)
    assert_allclose(vol / (np.pi * R**2 * H), 1 - eps_v, rtol=0, atol=1e-11)
    # barrelling: mid-height expands more than the ends
    assert w_mid > w[0] + 0.01


@pytest.mark.parametrize("shape", ["sine", "parabolic"])
@pytest.mark.parametrize("eps_v", [0.0, 0.03])
def test_slice_barrelling_shortens_keeps_slice_volumes_and_concentrates(shape, eps_v):
    eps_a = 0.08
    b = SliceBarrelling(eps_a=eps_a, eps_v=eps_v, height=H, end_ratio=0.25, shape=shape)
    Y = np.linspace(0, H, 61)
    P = np.stack([R * np.ones_like(Y), Y, np.zeros_like(Y)], -1)
    Q = b(P)
    assert_allclose(Q[-1, 1], H * (1 - eps_a), rtol=0, atol=1e-12)  # total shortening
    assert_allclose(Q[0, 1], 0.0, atol=1e-15)
    # local axial strain = -d y'/dY by central differences
    h = 1e-4
    dh = np.array([0.0, h, 0.0])
    up = b(P + dh)[:, 1]
    dn = b(P - dh)[:, 1]
    e_loc = 1 - (up - dn) / (2 * h)
    ea, er = b.strain(Y)
    assert_allclose(ea[1:-1], e_loc[1:-1], rtol=0, atol=1e-8)
    assert_allclose(ea[0] / ea[30], 0.25, rtol=1e-12)  # end_ratio
    # each slice keeps its volume share: (r'/r)^2 (1 - e_a) = 1 - eps_v
    ratio = Q[:, 0] / R
    assert_allclose(ratio**2 * (1 - ea), 1 - eps_v, rtol=0, atol=1e-13)
    assert_allclose(-er, ratio - 1, rtol=0, atol=1e-15)

    def area(yc):  # total volume by quadrature in the current height
        Y0 = b.inverse(np.array([[0.0, yc, 0.0]]))[0, 1]
        p = b(np.array([[R, Y0, 0.0]]))[0]
        return np.pi * p[0] ** 2

    vol, _ = quad(area, 0, H * (1 - eps_a), epsabs=0, epsrel=1e-12, limit=200)
    assert_allclose(vol / (np.pi * R**2 * H), 1 - eps_v, rtol=0, atol=1e-10)
    assert_allclose(b.inverse(Q), P, rtol=0, atol=1e-10)
    # the middle third strains more than the whole height (paper, Table 3, Case NL)
    dY = Q[:, 1] - Y
    whole = -np.polyfit(Y, dY, 1)[0]
    mid = (Y >= H / 3) & (Y <= 2 * H / 3)
    third = -np.polyfit(Y[mid], dY[mid], 1)[0]
    assert third > 1.1 * whole


def test_lubricated_drifts_toward_front_right_with_uniform_strain(targets):
    t, X = targets
    d = Lubricated(eps_a=lambda s: 0.01 * s, drift=10.0)
    Xc = d(X, 10.0)  # eps_a = 0.1, drift 1 mm
    ring = t["row"].values == 0
    centre = Xc[ring][:, [0, 2]].mean(axis=0)
    # midway from Front (pi) to Right (-pi/2 = 3 pi/2), the short way round
    a = 0.5 * (FACE_THETA["front"] + FACE_THETA["right"] + 2 * np.pi)
    assert_allclose(centre, [np.sin(a), np.cos(a)], rtol=0, atol=1e-12)
    assert centre[0] < 0 and centre[1] < 0  # toward Front (-z) and Right (-x)
    # rigid drift does not change chords: uniform constant-volume radial strain
    row = np.flatnonzero(ring)
    c0 = np.linalg.norm(np.diff(X[row], axis=0), axis=-1)
    c = np.linalg.norm(np.diff(Xc[row], axis=0), axis=-1)
    assert_allclose(1 - c / c0, 1 - 1 / np.sqrt(0.9), rtol=0, atol=1e-14)
    assert_allclose(_mesh_volume(d, 10.0) / _mesh_volume(d, 0.0), 1, rtol=0, atol=1e-12)
    assert_allclose(d.inverse(Xc, 10.0), X, rtol=0, atol=1e-12)


def test_composition_applies_in_order_and_inverts(targets):
    _, X = targets
    a = HomogeneousStrain(eps_a=0.05, eps_r=0.01)
    b = RigidMotion(translation=(1.0, 2.0, 3.0), rotation=(0.0, 0.2, 0.0))
    c = Barrelling(eps_a=0.02)
    comp = compose(c, a).then(b)
    assert_allclose(comp(X, 0.0), b(a(c(X))), rtol=0, atol=1e-13)
    assert_allclose(comp.inverse(comp(X)), X, rtol=0, atol=1e-11)
    ea, _ = compose(c, a).strain(np.array([0.0, 75.0]))
    assert_allclose(ea, 1 - (1 - 0.02) * 0.95, rtol=0, atol=1e-15)
    with pytest.raises(NotImplementedError):
        compose(a, c).strain(np.array([0.0, 75.0]))


# --- the degradation law ----------------------------------------------------------------


def test_modified_hyperbola_is_consistent():
    law = ModifiedHyperbola(E0=120.0, eps_ref=1e-3, a=0.9)
    eps = np.logspace(-6, -0.8, 50)
    assert_allclose(law.secant(1e-3), 60.0, rtol=1e-15)  # E0/2 at eps_ref
    assert_allclose(law.q(eps), 1000 * law.secant(eps) * eps, rtol=1e-15)
    assert_allclose(law.q(eps) / eps / 1000, 120.0 / (1 + (eps / 1e-3) ** 0.9), rtol=1e-14)
    assert_allclose(law.q(-eps), -law.q(eps), rtol=0, atol=0)
    h = eps * 1e-6
    fd = (law.q(eps + h) - law.q(eps - h)) / (2 * h) / 1000
    assert_allclose(law.tangent(eps), fd, rtol=1e-7)
    # Vucetic-Dobry-like: about 89 % of E0 at 0.01 %
    assert_allclose(ModifiedHyperbola.kasaoka(250.0).secant(1e-4) / 120.0, 0.888, atol=1e-3)


def test_masing_cycles_close_and_start_stiff():
    law = ModifiedHyperbola(E0=100.0, eps_ref=1e-3, a=1.0)
    up = np.linspace(0, 5e-4, 101)
    path = np.concatenate([up, up[::-1][1:], up[1:], up[::-1][1:]])
    q = masing_response(law, path)
    assert_allclose(q[:101], law.q(up), rtol=0, atol=1e-12)
    q_top = law.q(5e-4)
    # unloading: q_r - 2 f(d/2); reloading closes the loop at the reversal point
    assert_allclose(q[200], q_top - 2 * law.q(2.5e-4), rtol=0, atol=1e-10)
    assert_allclose(q[300], q_top, rtol=0, atol=1e-10)
    # initial unloading stiffness equals E0 (Masing doubling)
    assert_allclose((q[100] - q[101]) / (path[100] - path[101]) / 1000, 100.0, rtol=1e-2)


# --- stages --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cycles():
    return small_strain_cycles(ModifiedHyperbola.kasaoka(250.0), case="uniform")


def test_small_strain_cycles_timing_and_strain(cycles):
    st = cycles
    # paper: 0.05 % at 0.2 %/h -> 1800 s a cycle -> 360 photos at 5 s; three cycles
    assert st.times.size == 3 * 360 + 1
    assert_allclose(np.diff(st.times), 5.0, rtol=0, atol=1e-9)
    ea = st.truth["eps_a"].values
    assert_allclose(ea.max(), 5e-4, rtol=0, atol=1e-15)
    assert_allclose(ea[[0, 360, 720, 1080]], 0, atol=1e-15)
    assert_allclose(ea[[180, 540, 900]], 5e-4, rtol=0, atol=1e-15)
    assert_allclose(np.abs(np.diff(ea)), 5e-4 / 180, rtol=1e-9)
    assert_array_equal(st.truth["eps_v"], 0.0)
    # second and third cycles identical (Masing loops closed)
    q = st.truth["q"].values
    assert_allclose(q[360:720], q[720:1080], rtol=0, atol=1e-9)
    assert q[180] > 30


def test_log_ram_minus_bedding_and_compliance_gives_axial_shortening(cycles):
    st = cycles
    log = st.log
    app = st.apparatus
    ea = st.truth["eps_a"].values
    # the documented error model, recomputed from the logged load
    F = log["axial_load"].values
    bedding = app.bedding * (1 - np.exp(-np.maximum.accumulate(np.abs(F)) / app.bedding_load))
    compliance = app.compliance * F
    assert_allclose(
        log["ram_displacement"].values - bedding - compliance, ea * H, rtol=0, atol=1e-12
    )
    assert_allclose(st.truth["ram_bedding"], bedding, rtol=0, atol=1e-15)
    assert_allclose(st.truth["ram_compliance"], compliance, rtol=0, atol=1e-15)
    # the errors matter: the ram-based strain is soft by several per cent at the peak
    k = 180
    assert (log["ram_displacement"].values[k] / H) / ea[k] > 1.05
    # axial load is area corrected: q A0 / (1 - eps_a)
    q = st.truth["q"].values
    assert_allclose(F, q * np.pi * R**2 / (1 - ea) * 1e-6, rtol=1e-14, atol=0)
    assert log["ram_displacement"].attrs["units"] == "mm"
    assert log["axial_load"].attrs["units"] == "kN"


@pytest.mark.parametrize("case", ["NL", "L", "uniform"])
def test_undrained_stages_keep_volume(case):
    law = ModifiedHyperbola.kasaoka(250.0)
    st = monotonic_undrained(law, case=case)
    assert st.times.size == 1 + 200 + 140
    assert_allclose(st.truth["eps_a"].values[-1], 0.15, rtol=1e-12)
    d = st.deformation
    v0 = _mesh_volume(d, 0.0)
    for t in (st.times[10], st.times[200], st.times[-1]):
        assert_allclose(_mesh_volume(d, t) / v0, 1.0, rtol=0, atol=1e-9)
    assert_array_equal(st.log["volume_change"], 0.0)
    # undrained pore pressure: back pressure + A q; p' = p0 + q/3 - A q
    q = st.truth["q"].values
    assert_allclose(st.log["pore_pressure"], st.apparatus.back_pressure + 0.6 * q, atol=1e-12)
    assert_allclose(st.truth["p_eff"], 250 + q / 3 - 0.6 * q, atol=1e-12)
    assert_allclose(q[-1], law.q(0.15), rtol=1e-12)
    # global radial strain (ALGORITHMS.md) from the log equals the truth
    ea = st.truth["eps_a"].values
    ev = st.log["volume_change"].values / (np.pi * R**2 * H)
    assert_allclose(st.truth["eps_r"], 1 - np.sqrt((1 - ev) / (1 - ea)), atol=1e-15)


def test_small_strain_cycles_keep_volume_in_each_case():
    law = ModifiedHyperbola.kasaoka(70.0)
    for case, model in (("NL", "barrelling"), ("NL", "slice"), ("L", "barrelling")):
        st = small_strain_cycles(law, case=case, nl_model=model, photo_interval=60.0, p_eff=70.0)
        d = st.deformation
        k = int(np.argmax(st.truth["eps_a"].values))
        # a wrong radial strain would change the volume by ~eps_a = 5e-4
        assert_allclose(_mesh_volume(d, st.times[k]) / _mesh_volume(d, 0.0), 1, atol=1e-11)


def test_isotropic_stage_follows_its_compression_law():
    st = isotropic(
        p_start=70.0,
        p_end=300.0,
        lambda_=0.1,
        e0=1.04,
        strain_ratio=1.3,
        photo_interval=600.0,
        case="uniform",
    )
    p = st.truth["p_eff"].values
    assert_allclose(p[[0, -1]], [70.0, 300.0], rtol=0, atol=1e-9)
    assert_allclose(np.diff(st.times[:-1]), 600.0, atol=1e-9)
    ev = st.truth["eps_v"].values
    assert_allclose(ev, 0.1 / 2.04 * np.log(p / 70.0), rtol=1e-14, atol=0)
    ea = st.truth["eps_a"].values
    er = st.truth["eps_r"].values
    assert_allclose(er[1:] / ea[1:], 1.3, rtol=1e-10)
    assert_allclose((1 - ea) * (1 - er) ** 2, 1 - ev, rtol=0, atol=1e-14)
    V0 = np.pi * R**2 * H
    assert_allclose(st.log["volume_change"], ev * V0, rtol=1e-14)
    assert_allclose(st.log["cell_pressure"] - st.log["pore_pressure"], p, atol=1e-12)
    d = st.deformation
    assert_allclose(
        _mesh_volume(d, st.times[-1]) / _mesh_volume(d, 0.0), 1 - ev[-1], rtol=0, atol=1e-12
    )
    # swelling uses kappa, isotropic strain ratio 1 gives eps_a = eps_r
    sw = isotropic(p_start=300.0, p_end=250.0, kappa=0.02, e0=0.95, strain_ratio=1.0)
    assert_allclose(sw.truth["eps_v"][-1], 0.02 / 1.95 * np.log(250 / 300), rtol=1e-14)
    assert_allclose(sw.truth["eps_a"], sw.truth["eps_r"], rtol=0, atol=1e-15)
    assert sw.truth["eps_v"][-1] < 0


def test_barrelled_consolidation_keeps_its_volume_change():
    st = isotropic(case="NL", end_ratio=0.3)
    d = st.deformation
    ev = float(st.truth["eps_v"][-1])
    assert_allclose(_mesh_volume(d, st.times[-1]) / _mesh_volume(d, 0.0), 1 - ev, atol=1e-8)
    _, er = d.strain(np.array([0.0, 75.0, 150.0]), st.times[-1])
    # compression: the radius shrinks, least at the restrained ends (paper Fig. 13a)
    assert er[1] > er[0] > 0 and er[2] == pytest.approx(er[0], abs=1e-15)


def test_same_seed_same_log_and_noise_level():
    law = ModifiedHyperbola.kasaoka(250.0)
    a = small_strain_cycles(law, rng=np.random.default_rng(7))
    b = small_strain_cycles(law, rng=np.random.default_rng(7))
    c = small_strain_cycles(law, rng=np.random.default_rng(8))
    clean = small_strain_cycles(law)
    for k in a.log.data_vars:
        assert_array_equal(a.log[k], b.log[k])
        assert not np.array_equal(a.log[k], c.log[k])
    resid = a.log["ram_displacement"].values - clean.log["ram_displacement"].values
    assert_allclose(resid.std(), Apparatus().ram_noise, rtol=0.1)
    with pytest.raises(TypeError, match="Generator"):
        small_strain_cycles(law, rng=7)


def test_creep_is_drained_and_logarithmic():
    st = creep(c_alpha=0.004, e0=0.95, t_ref=3600.0)
    t = st.times
    assert_allclose(t[-1], 2700 * 60.0)
    assert_allclose(st.truth["eps_v"], 0.004 / 1.95 * np.log10(1 + t / 3600.0), rtol=1e-14)
    assert_array_equal(st.truth["q"], 0.0)


def test_paper_programme_chains_stages_continuously():
    prog = paper_programme(case="L", photo_scale=20.0)
    assert [s.name[:4] for s, _ in prog] == ["(i) ", "(ii)", "(iii", "(iv)", "(v) ", "(vi)"]
    X = np.array([[R, 10.0, 0.0], [0.0, 140.0, -R], [-R, 75.0, 0.0]])
    for (prev, dprev), (st, d) in itertools.pairwise(prog):
        assert_allclose(d(X, 0.0), dprev(X, prev.times[-1]), rtol=0, atol=1e-12)
        assert_allclose(st.height, prev.end_height, rtol=1e-15)
    # heights shrink through consolidation, the final stage ends at 15 % more
    assert prog[5][0].end_height < prog[1][0].height


# --- ground truth ---------------------------------------------------------------------------


def test_ground_truth_matches_the_3d_points_contract():
    sp = Specimen.paper()
    st = monotonic_undrained(
        ModifiedHyperbola.kasaoka(250.0), case="L", intervals=((0.01, 600.0), (0.15, 6000.0))
    )
    gt = ground_truth(sp, st, faces=("front", "rear"))
    assert gt["x"].dims == ("time", "face", "target")
    assert list(gt["face"].values) == ["front", "rear"]
    for name in ("row", "col"):
        assert gt[name].dims == ("target",)
    for name in ("Y0", "theta0", "face_row", "face_col"):
        assert gt[name].dims == ("face", "target")
    tg = sp.targets()
    X = np.stack([tg["x"], tg["y"], tg["z"]], -1)
    for f in ("front", "rear"):
        lab = sp.labels_for_face(f)
        vis = lab["visible"].values
        g = gt.sel(face=f)
        assert_array_equal(np.isfinite(g["x"].values), np.broadcast_to(vis, g["x"].shape))
        assert vis.sum() > 150
        # the face sees only targets within 50 degrees, none hidden
        rel = np.abs(
            ((np.arctan2(X[:, 0], X[:, 2]) - FACE_THETA[f] + np.pi) % (2 * np.pi)) - np.pi
        )
        assert rel[vis].max() <= np.radians(50) and not tg["hidden"].values[vis].any()
        k = -1
        cur = st.deformation(X, st.times[k])
        assert_allclose(
            np.stack([g["x"][k], g["y"][k], g["z"][k]], -1)[vis], cur[vis], rtol=0, atol=1e-12
        )
        o = (g["face_row"].values == 0) & (g["face_col"].values == 0)
        assert o.sum() == 1
        assert_allclose(
            g["theta0"].values[o],
            [FACE_THETA[f] % (2 * np.pi) - (2 * np.pi if FACE_THETA[f] >= np.pi else 0)],
            atol=1e-12,
        )
    assert gt["x"].attrs["units"] == "mm"
    with pytest.raises(ValueError, match="face must be one of"):
        ground_truth(sp, st, faces=("top",))


def test_stage_generators_refuse_bad_options():
    law = ModifiedHyperbola.kasaoka()
    with pytest.raises(ValueError, match="case must be one of"):
        small_strain_cycles(law, case="greased")
    with pytest.raises(ValueError, match="eps_max"):
        monotonic_undrained(law, eps_max=0.2)
    with pytest.raises(ValueError, match="E0"):
        ModifiedHyperbola(E0=-1.0, eps_ref=1e-3)
    assert math.isfinite(law.E0)


def test_log_is_consistent_with_the_triaxial_module():
    # an independent implementation of the global strains (stereotriax.triaxial)
    from stereotriax import triaxial

    law = ModifiedHyperbola.kasaoka(250.0)
    exact = Apparatus(bedding=0.0, compliance=0.0)
    for st in (
        monotonic_undrained(law, case="L", apparatus=exact),
        isotropic(case="NL", apparatus=exact),
    ):
        g = triaxial.global_strains(st.log, H0=H, D0=2 * R)
        for k in ("eps_a", "eps_v", "eps_r", "q", "p_eff"):
            assert_allclose(g[k].values, st.truth[k].values, rtol=0, atol=1e-9)
    assert_allclose(
        triaxial.modified_hyperbola(np.array([1e-4, 1e-2]), E0=law.E0, eps_ref=1e-3, a=0.9),
        law.secant(np.array([1e-4, 1e-2])),
        rtol=1e-14,
    )
