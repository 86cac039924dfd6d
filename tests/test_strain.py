"""Tests of stereotriax.strain against analytic deformation fields.

Ground truth: points on a cylinder (R = 37.5 mm, H = 150 mm) built here from closed
forms, moved by analytic fields (rigid motion, homogeneous stretch, barrelling).
"""

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from stereotriax.strain import (
    StrainMesh,
    face_average,
    fit_axis,
    moving_average,
    regression_axial_strain,
    row_profile,
    to_log_strain,
    vertical_displacement,
)

R = 37.5
H = 150.0
PITCH = 10.0
FACES = {"front": 0.0, "right": np.pi / 2, "rear": np.pi, "left": -np.pi / 2}


def grid(n_rows=13, cols=range(-4, 5), *, staggered=False):
    rc = [(r, c) for r in range(n_rows) for c in cols if not staggered or (c - r) % 2 == 0]
    return np.array(rc)


def reference_points(rc, *, staggered=False):
    """(face, target, 3) positions on the cylinder; staggered cols count half pitches."""
    dth = PITCH / R / (2 if staggered else 1)
    th = np.array([FACES[f] + rc[:, 1] * dth for f in FACES])  # (F, N)
    y = np.broadcast_to(15.0 + PITCH * rc[:, 0], th.shape)
    return np.stack([R * np.sin(th), y, R * np.cos(th)], axis=-1)


def make_points(deform, times, *, rc=None, staggered=False, hide=None):
    """Points Dataset over (time, face, target): deform(xyz0, t) -> xyz."""
    rc = grid(staggered=staggered) if rc is None else rc
    p0 = reference_points(rc, staggered=staggered)
    pos = np.stack([deform(p0, t) for t in times])  # (T, F, N, 3)
    if hide is not None:
        pos[hide] = np.nan
    ds = xr.Dataset(
        {v: (("time", "face", "target"), pos[..., i]) for i, v in enumerate("xyz")},
        coords={
            "time": np.asarray(times, float),
            "face": list(FACES),
            "target": np.arange(len(rc)),
            "row": ("target", rc[:, 0]),
            "col": ("target", rc[:, 1]),
            "Y0": (("face", "target"), p0[..., 1]),
            "theta0": (("face", "target"), np.arctan2(p0[..., 0], p0[..., 2])),
        },
    )
    return ds


def rotation(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def stretch(la, lr, y_fix=0.0):
    def f(p, t):
        s = np.array([lr(t), la(t), lr(t)])
        out = p * s
        out[..., 1] = y_fix + (p[..., 1] - y_fix) * la(t)
        return out

    return f


# --- mesh construction ------------------------------------------------------------


def test_square_mesh_node_order():
    pts = make_points(lambda p, t: p, [0.0])
    mesh = StrainMesh.from_grid(pts)
    assert mesh.n_elements == 12 * 8
    rc = np.stack([pts.row.values, pts.col.values], -1)
    n = rc[mesh.nodes]  # (E, 4, 2)
    # nodes 1-2 and 3-4: same column, next row; 1-3 and 2-4: same row, next column
    assert_allclose(n[:, 1] - n[:, 0], [[1, 0]] * mesh.n_elements)
    assert_allclose(n[:, 3] - n[:, 2], [[1, 0]] * mesh.n_elements)
    assert_allclose(n[:, 2] - n[:, 0], [[0, 1]] * mesh.n_elements)
    assert_allclose(n[:, 3] - n[:, 1], [[0, 1]] * mesh.n_elements)
    assert_allclose(mesh.row, n[:, 0, 0])
    assert_allclose(mesh.col, n[:, 0, 1])


def test_mesh_does_not_bridge_gaps():
    rc = grid(cols=[-3, -2, -1, 1, 2, 3])  # column 0 hidden (a drainage strip)
    pts = make_points(lambda p, t: p, [0.0], rc=rc)
    mesh = StrainMesh.from_grid(pts)
    assert mesh.n_elements == 12 * 4
    assert not np.isin(mesh.col, [-1]).any()


def test_staggered_mesh():
    rc = grid(staggered=True)
    pts = make_points(lambda p, t: p, [0.0], staggered=True)
    mesh = StrainMesh.from_grid(pts, layout="staggered")
    n = rc[mesh.nodes]
    assert mesh.n_elements > 0
    assert_allclose(n[:, 1] - n[:, 0], [[2, 0]] * mesh.n_elements)
    assert_allclose(n[:, 2] - n[:, 0], [[0, 2]] * mesh.n_elements)  # half-pitch columns
    # a square mesh of a staggered grid finds no quads
    with pytest.raises(ValueError, match="layout='staggered'"):
        StrainMesh.from_grid(pts, layout="square")


def test_staggered_homogeneous_stretch():
    la, lr = 0.97, 1.02
    pts = make_points(
        stretch(lambda t: 1 - t * (1 - la), lambda t: 1 + t * (lr - 1)), [0, 1], staggered=True
    )
    s = StrainMesh.from_grid(pts, layout="staggered").strains(pts)
    assert_allclose(s.eps_a.isel(time=1), 1 - la, rtol=0, atol=1e-13)
    assert_allclose(s.eps_theta.isel(time=1), 1 - lr, rtol=0, atol=1e-13)
    assert_allclose(s.eps_theta_surface.isel(time=1), 1 - lr, rtol=0, atol=1e-13)


def test_bad_inputs():
    pts = make_points(lambda p, t: p, [0.0, 1.0])
    mesh = StrainMesh.from_grid(pts)
    with pytest.raises(ValueError, match="layout must be one of"):
        StrainMesh.from_grid(pts, layout="hex")
    with pytest.raises(ValueError, match="measure must be one of"):
        mesh.strains(pts, measure="true")
    with pytest.raises(ValueError, match="axis must be one of"):
        mesh.strains(pts, axis="tilted")
    with pytest.raises(ValueError, match="dims"):
        mesh.strains(pts.isel(time=0))
    with pytest.raises(ValueError, match="variables"):
        mesh.strains(pts.drop_vars("z"))
    with pytest.raises(TypeError, match="Dataset"):
        mesh.strains(pts.x)
    with pytest.raises(ValueError, match="out of range"):
        mesh.strains(pts, reference=5)
    with pytest.raises(ValueError, match="target labels"):
        mesh.strains(pts.isel(target=slice(0, 20)))
    with pytest.raises(ValueError, match="shape"):
        StrainMesh(nodes=np.zeros((3, 3), int), row=np.zeros(3, int), col=np.zeros(3, int))
    dup = pts.assign_coords(row=("target", np.zeros(pts.sizes["target"], int)))
    with pytest.raises(ValueError, match="unique"):
        StrainMesh.from_grid(dup)


# --- rigid motion -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("axis", "angle"),
    [((0, 1, 0), 0.3), ((1, 0, 0), 0.05), ((0.3, -0.5, 0.8), 0.2), ((1, 1, 0), -0.1)],
)
def test_rigid_motion_zero_strain(axis, angle):
    shift = np.array([1.7, -2.3, 0.9])

    def rigid(p, t):
        return (p - [0, 80, 0]) @ rotation(axis, angle * t).T + [0, 80, 0] + t * shift

    pts = make_points(rigid, [0.0, 0.5, 1.0])
    mesh = StrainMesh.from_grid(pts)
    for measure in ("nominal", "log", "green"):
        s = mesh.strains(pts, measure=measure)
        for v in ("eps_a_surface", "eps_theta_surface", "gamma"):
            assert_allclose(s[v], 0.0, rtol=0, atol=1e-12)
    # the specimen frame following the rigid motion removes it from Fig. 11 strains
    s = mesh.strains(pts, axis="rigid")
    for v in ("eps_a", "eps_theta", "eps_r"):
        assert_allclose(s[v], 0.0, rtol=0, atol=1e-12)
    assert (s.status == 0).all()


def test_translation_and_vertical_spin():
    def move(p, t):
        return p @ rotation((0, 1, 0), 0.4 * t).T + t * np.array([1.5, 0.7, -2.0])

    pts = make_points(move, [0.0, 1.0])
    mesh = StrainMesh.from_grid(pts)
    cell = mesh.strains(pts, axis="cell")
    # axial and circumferential strains are invariant in the world frame
    assert_allclose(cell.eps_a, 0.0, rtol=0, atol=1e-12)
    assert_allclose(cell.eps_theta, 0.0, rtol=0, atol=1e-12)
    # nominal radial strain about the cell axis is corrupted by the translation ...
    assert np.abs(cell.eps_r.isel(time=1)).max() > 0.03
    # ... exactly by the node radii about the cell axis after spin and shift
    th = pts.theta0.values[:, mesh.nodes] + 0.4  # (F, E, 4) current node angles
    rad = np.hypot(R * np.sin(th) + 1.5, R * np.cos(th) - 2.0)
    assert_allclose(cell.eps_r.isel(time=1), -((rad - R) / R).mean(-1), rtol=0, atol=1e-13)
    # ... and vanishes about the fitted axis
    fitted = mesh.strains(pts, axis="fitted")
    assert_allclose(fitted.eps_r, 0.0, rtol=0, atol=1e-12)
    ax = fit_axis(pts)
    assert_allclose(ax.axis_x, [0.0, 1.5], rtol=0, atol=1e-10)
    assert_allclose(ax.axis_z, [0.0, -2.0], rtol=0, atol=1e-10)


def test_fitted_axis_on_one_face_with_bulging():
    """One face (a 90 degree arc) bulging and translating: the circle fit separates them."""

    def move(p, t):
        r = np.hypot(p[..., 0], p[..., 2])
        s = 1 + 0.02 * t * np.sin(np.pi * p[..., 1] / H)
        out = p.copy()
        out[..., 0] *= s
        out[..., 2] *= s
        return out + t * np.array([0.8, 0.0, 1.1]) + 0 * r[..., None]

    pts = make_points(move, [0.0, 1.0]).sel(face=["front"])
    ax = fit_axis(pts)
    assert_allclose(ax.axis_x, [0.0, 0.8], rtol=0, atol=1e-9)
    assert_allclose(ax.axis_z, [0.0, 1.1], rtol=0, atol=1e-9)
    s = StrainMesh.from_grid(pts).strains(pts, axis="fitted")
    y0 = pts.Y0.values[0][StrainMesh.from_grid(pts).nodes]  # (E, 4)
    expect = -0.25 * np.sum(0.02 * np.sin(np.pi * y0 / H), axis=-1)
    assert_allclose(s.eps_r.isel(time=1, face=0), expect, rtol=0, atol=1e-12)


def test_fit_axis_rigid_follows_tilt():
    def tilt(p, t):
        return p @ rotation((1, 0, 0), 0.1 * t).T + t * np.array([0.5, 0, 0])

    pts = make_points(tilt, [0.0, 1.0])
    ax = fit_axis(pts, method="rigid")
    assert_allclose(ax.axis_tilt, [0.0, 0.1], rtol=0, atol=1e-12)
    assert_allclose(ax.axis_x, [0.0, 0.5], rtol=0, atol=1e-10)
    assert_allclose(ax.axis_rms, 0.0, rtol=0, atol=1e-10)


# --- homogeneous and barrelling fields --------------------------------------------


def test_homogeneous_stretch_every_element():
    la, lr = 0.9, 1.0 / np.sqrt(0.9)  # undrained 10 % compression

    pts = make_points(stretch(lambda t: 1 - t * 0.1, lambda t: (1 - t * 0.1) ** -0.5), [0, 1])
    mesh = StrainMesh.from_grid(pts)
    exp = {
        "nominal": (1 - la, 1 - lr),
        "log": (-np.log(la), -np.log(lr)),
        "green": (-(la**2 - 1) / 2, -(lr**2 - 1) / 2),
    }
    for measure, (ea, et) in exp.items():
        s = mesh.strains(pts, measure=measure).isel(time=1)
        assert_allclose(s.eps_a_surface, ea, rtol=0, atol=1e-13)
        assert_allclose(s.eps_theta_surface, et, rtol=0, atol=1e-13)
        assert_allclose(s.gamma, 0.0, rtol=0, atol=1e-13)
        assert_allclose(s.eps_a, 1 - la, rtol=0, atol=1e-13)
        assert_allclose(s.eps_theta, 1 - lr, rtol=0, atol=1e-13)
        assert_allclose(s.eps_r, 1 - lr, rtol=0, atol=1e-13)
    # signs: compression shortens (positive eps_a), the specimen bulges (negative eps_r)
    s = mesh.strains(pts).isel(time=1)
    assert (s.eps_a > 0).all()
    assert (s.eps_r < 0).all()
    assert (s.eps_theta < 0).all()
    # log strain is the conversion of the nominal one for a pure stretch
    assert_allclose(to_log_strain(s.eps_a), -np.log(la), rtol=0, atol=1e-13)


def test_shear_sign_and_value():
    """A simple shear of the surface: circumferential displacement k * y."""
    k = 0.01

    def shear(p, t):
        th = np.arctan2(p[..., 0], p[..., 2]) + t * k * p[..., 1] / R
        r = np.hypot(p[..., 0], p[..., 2])
        return np.stack([r * np.sin(th), p[..., 1], r * np.cos(th)], -1)

    pts = make_points(shear, [0, 1])
    s = StrainMesh.from_grid(pts).strains(pts, measure="green").isel(time=1)
    # Exact for the bilinear quad on the cylinder (half angle h, half twist
    # d = k pitch / 2R between the rows): in the current (axial, circumferential)
    # frame F_a = y + g e_theta, F_t = cos(d) e_theta with g = 2R sin(d) cos(h) / pitch,
    # so E_at = g cos(d)/2, E_aa = g^2/2, E_tt = -sin(d)^2/2 (tension positive).
    # Compression positive: gamma = -g cos(d), eps_a = -g^2/2, eps_theta = sin(d)^2/2.
    h = PITCH / R / 2
    d = k * PITCH / (2 * R)
    g = 2 * R * np.sin(d) * np.cos(h) / PITCH
    assert_allclose(s.gamma, -g * np.cos(d), rtol=0, atol=1e-13)
    assert_allclose(s.eps_a_surface, -(g**2) / 2, rtol=0, atol=1e-13)
    assert_allclose(s.eps_theta_surface, np.sin(d) ** 2 / 2, rtol=0, atol=1e-13)
    # positive twist (theta grows with height) gives negative gamma, and ~ -k
    assert_allclose(s.gamma, -k, rtol=0.01, atol=0)


def test_barrelling_profile():
    delta = 0.8  # mm radial bulge at mid-height, none at the ends

    def barrel(p, t):
        s = 1 + t * delta * np.sin(np.pi * p[..., 1] / H) / R
        out = p.copy()
        out[..., 0] *= s
        out[..., 2] *= s
        return out

    pts = make_points(barrel, [0.0, 1.0])
    mesh = StrainMesh.from_grid(pts)
    s = mesh.strains(pts).isel(time=1)
    y = pts.Y0.values[:, mesh.nodes]  # (F, E, 4) node heights
    prof = delta * np.sin(np.pi * y / H) / R  # radial displacement / R at the nodes
    assert_allclose(s.eps_r, -prof.mean(-1), rtol=0, atol=1e-13)
    assert_allclose(s.eps_theta, -(prof[..., 0] + prof[..., 1]) / 2, rtol=0, atol=1e-13)
    assert_allclose(s.eps_a, 0.0, rtol=0, atol=1e-13)
    # deformation gradient: circumferential = mean row stretch; axial fibre lengthened
    # by the slope of the barrel, lambda_a = sqrt(1 + (dr cos(half angle) / h)^2)
    assert_allclose(s.eps_theta_surface, s.eps_theta, rtol=0, atol=1e-13)
    dr = delta * (np.sin(np.pi * y[..., 1] / H) - np.sin(np.pi * y[..., 0] / H))
    lam = np.sqrt(1 + (dr * np.cos(PITCH / R / 2) / PITCH) ** 2)
    assert_allclose(s.eps_a_surface, 1 - lam, rtol=0, atol=1e-13)
    assert_allclose(s.gamma, 0.0, rtol=0, atol=1e-13)
    # row profile follows sin(pi y / H): peak at mid-height, same on every face
    prof_ds = row_profile(mesh.strains(pts))
    pr = prof_ds.eps_r.isel(time=1)
    expect = -delta / R * np.sin(np.pi * prof_ds.Y0 / H) * np.cos(np.pi * PITCH / 2 / H)
    assert_allclose(pr, expect, rtol=0, atol=1e-13)


def test_missing_nodes_are_nan_with_status():
    hide = (slice(1, None), 3, 10)  # left face loses target 10 after the first frame
    pts = make_points(lambda p, t: p * [1, 1 - 0.01 * t, 1], [0, 1, 2], hide=hide)
    mesh = StrainMesh.from_grid(pts)
    s = mesh.strains(pts)
    has = (mesh.nodes == 10).any(-1)
    assert has.sum() > 0
    left = s.sel(face="left")
    assert (left.status.isel(time=slice(1, None))[:, has] == 1).all()
    assert left.eps_a.isel(time=slice(1, None))[:, has].isnull().all()
    assert (left.status[:, ~has] == 0).all()
    assert_allclose(left.eps_a.isel(time=2)[~has], 0.02, rtol=0, atol=1e-13)
    assert (s.sel(face="front").status == 0).all()


def test_reference_dataset_and_attrs():
    pts = make_points(stretch(lambda t: 1 - 0.01 * t, lambda t: 1.0), [0, 1, 2])
    mesh = StrainMesh.from_grid(pts)
    s = mesh.strains(pts, reference=pts.isel(time=1))
    # nominal w.r.t. frame 1: (l1 - l2)/l1
    assert_allclose(s.eps_a.isel(time=2), (0.99 - 0.98) / 0.99, rtol=0, atol=1e-13)
    assert s.eps_a.attrs["units"] == "1"
    assert s.Y0.attrs["units"] == "mm"
    assert s.eps_a.dims == ("time", "face", "element")
    assert set(s.status.attrs["flag_meanings"].split()) >= {"ok", "missing_node"}
    # element coordinates: Y0 and theta0 are the node means
    y = pts.Y0.values[:, mesh.nodes].mean(-1)
    assert_allclose(s.Y0, y, rtol=0, atol=1e-12)
    assert_allclose(
        s.theta0.sel(face="front"), pts.theta0.values[0][mesh.nodes].mean(-1), rtol=0, atol=1e-12
    )


# --- regression axial strain ------------------------------------------------------


def test_regression_axial_strain_whole_and_middle_third():
    # axial strain concentrated at the ends: 0.1 % in the middle third, 0.3 % outside
    def field(p, t):
        y = p[..., 1]
        lo, hi = 15 + 120 / 3, 15 + 2 * 120 / 3
        e_mid, e_end = 0.001 * t, 0.003 * t
        dy = np.where(
            y < lo,
            -e_end * (y - 15),
            np.where(
                y < hi,
                -e_end * (lo - 15) - e_mid * (y - lo),
                -e_end * (lo - 15) - e_mid * (hi - lo) - e_end * (y - hi),
            ),
        )
        out = p.copy()
        out[..., 1] = y + dy
        return out

    pts = make_points(field, [0.0, 1.0, 2.0])
    mid = regression_axial_strain(pts, domain="middle_third")
    assert_allclose(mid.eps_a, [[0.0] * 4, [0.001] * 4, [0.002] * 4], rtol=0, atol=1e-14)
    whole = regression_axial_strain(pts)
    # whole-height regression of the piecewise profile: between the two, > middle
    assert (whole.eps_a.isel(time=1) > 0.0015).all()
    assert mid.n_targets.isel(time=0, face=0) == 5 * 9
    assert mid.eps_a.dims == ("time", "face")
    fa = face_average(mid)
    assert_allclose(fa.eps_a, [0.0, 0.001, 0.002], rtol=0, atol=1e-14)


def test_regression_exact_for_homogeneous_strain_and_reference_target():
    pts = make_points(stretch(lambda t: 1 - 0.0005 * t, lambda t: 1.0, y_fix=60.0), [0, 1])
    reg = regression_axial_strain(pts)
    assert_allclose(reg.eps_a.isel(time=1), 0.0005, rtol=0, atol=1e-15)
    # intercept: dy = -eps (Y0 - 60) -> dy0 = 60 eps
    assert_allclose(reg.dy0.isel(time=1), 0.03, rtol=0, atol=1e-13)
    dy = vertical_displacement(pts, relative_to=0)
    assert_allclose(dy.dy.isel(time=1, target=0), 0.0, rtol=0, atol=0)
    y0 = dy.Y0.values
    assert_allclose(dy.dy.isel(time=1), -0.0005 * (y0 - y0[:, :1]), rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="relative_to"):
        vertical_displacement(pts, relative_to=9999)
    with pytest.raises(ValueError, match="domain must be one of"):
        regression_axial_strain(pts, domain="top")


def test_moving_average():
    pts = make_points(stretch(lambda t: 1 - 0.001 * t**2, lambda t: 1.0), np.arange(9.0))
    reg = regression_axial_strain(pts)
    ma = moving_average(reg, n=5)
    t = np.arange(9.0)
    expect = 0.001 * np.array([np.mean(t[i - 2 : i + 3] ** 2) for i in range(2, 7)])
    assert_allclose(ma.eps_a.isel(face=0, time=slice(2, 7)), expect, rtol=0, atol=1e-15)
    assert ma.eps_a.isel(time=0).isnull().all()
    assert ma.eps_a.attrs["units"] == "1"
    with pytest.raises(ValueError, match="positive integer"):
        moving_average(reg, n=0)


def test_periodic_columns_wrap():
    """Global column labels round the perimeter: the last-first column quads exist."""
    n = 24
    rows, cols = np.meshgrid(np.arange(5), np.arange(n), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    th = cols * 2 * np.pi / n
    p0 = np.stack([R * np.sin(th), 20.0 + PITCH * rows, R * np.cos(th)], -1)
    pos = np.stack([p0, p0 * [1.01, 0.98, 1.01]])[:, None]  # (time, face, target, 3)
    pts = xr.Dataset(
        {v: (("time", "face", "target"), pos[..., i]) for i, v in enumerate("xyz")},
        coords={
            "time": [0.0, 1.0],
            "face": ["front"],
            "target": np.arange(rows.size),
            "row": ("target", rows),
            "col": ("target", cols),
        },
    )
    assert StrainMesh.from_grid(pts).n_elements == 4 * (n - 1)
    mesh = StrainMesh.from_grid(pts, n_columns=n)
    assert mesh.n_elements == 4 * n
    s = mesh.strains(pts).isel(time=1)
    assert_allclose(s.eps_theta, -0.01, rtol=0, atol=1e-13)
    assert_allclose(s.eps_theta_surface, -0.01, rtol=0, atol=1e-13)
    assert_allclose(s.eps_a, 0.02, rtol=0, atol=1e-13)
    wrap = s.sel(element=mesh.col == n - 1)
    assert wrap.sizes["element"] == 4
    assert_allclose(wrap.theta0, -np.pi / n, rtol=0, atol=1e-12)  # mean angle across 0
    with pytest.raises(ValueError, match="n_columns"):
        StrainMesh.from_grid(pts, n_columns=10)


def test_degenerate_element_is_flagged():
    pts = make_points(lambda p, t: p * [1, 1 - 0.01 * t, 1], [0, 1])
    mesh = StrainMesh.from_grid(pts)
    # collapse target 0 onto its upper neighbour on the front face (same row/col + 1 row)
    up = int(np.flatnonzero((pts.row.values == 1) & (pts.col.values == pts.col.values[0]))[0])
    for v in "xyz":
        pts[v][:, 0, 0] = pts[v].values[:, 0, up]
    s = mesh.strains(pts)
    has = (mesh.nodes == 0).any(-1)
    front = s.sel(face="front")
    assert (front.status[:, has] == 2).all()
    assert front.eps_a[:, has].isnull().all()
    assert (front.status[:, ~has] == 0).all()
    assert_allclose(front.eps_a.isel(time=1)[~has], 0.01, rtol=0, atol=1e-13)
    ma = moving_average(s, n=1)
    assert "status" not in ma


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    angle=st.floats(-0.5, 0.5),
    shift=st.tuples(*[st.floats(-5, 5)] * 3),
)
def test_rigid_motion_property(axis, angle, shift):
    def rigid(p, t):
        return p @ rotation(axis, angle * t).T + t * np.asarray(shift)

    pts = make_points(rigid, [0.0, 1.0], rc=grid(n_rows=4, cols=range(-2, 3)))
    mesh = StrainMesh.from_grid(pts)
    s = mesh.strains(pts, axis="rigid", measure="log")
    for v in ("eps_a", "eps_theta", "eps_r", "eps_a_surface", "eps_theta_surface", "gamma"):
        assert_allclose(s[v], 0.0, rtol=0, atol=1e-12)
