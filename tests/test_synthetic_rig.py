"""The paper's rig: camera geometry, scaling, stages, calibration sheet, Lame cell."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereotriax.refraction import RefractiveCell
from stereotriax.synthetic import FACE_THETA, FACES, Specimen
from stereotriax.synthetic.rig import (
    PIXEL_PITCH_MM,
    calibration_sheet,
    cell_under_pressure,
    dummy_cylinder,
    lame_radial_displacement,
    paper_rig,
    scale_camera,
    stage_path,
)

# --- cameras ------------------------------------------------------------------------------


def test_paper_rig_cameras():
    rig = paper_rig()
    assert list(rig.cameras) == [f"{f}_{s}" for f in FACES for s in ("left", "right")]
    assert rig.cell == RefractiveCell()
    for cam in rig.cameras.values():
        assert cam.size == (3648, 4864)  # portrait: height along the specimen
        # 9 mm on 2.412 um pixels (13.2 mm / 5472 px)
        assert cam.fx == pytest.approx(9.0 / (13.2 / 5472), rel=1e-12)
        assert cam.fx == pytest.approx(3730.9, abs=0.1)
        assert np.hypot(cam.center[0], cam.center[2]) == pytest.approx(37.5 + 225.0)
        assert cam.center[1] == pytest.approx(75.0)
    assert pytest.approx(0.0024123, abs=1e-7) == PIXEL_PITCH_MM


def test_stereo_angle_and_sides():
    rig = paper_rig(cell=False)
    for face in rig.faces:
        assert face.stereo_angle == pytest.approx(45.0, abs=1e-9)
        left, right = (face.cameras[f"{face.name}_{s}"] for s in ("left", "right"))
        # both look at the axis at mid-height
        for cam in (left, right):
            to_axis = np.array([0.0, 75.0, 0.0]) - cam.center
            assert_allclose(cam.optical_axis, to_axis / np.linalg.norm(to_axis), atol=1e-12)
        # the right camera is at the larger azimuth: theta increases to the right
        az = [math.atan2(c.center[0], c.center[2]) for c in (left, right)]
        gap = (az[1] - az[0] + math.pi) % (2 * math.pi) - math.pi
        assert gap == pytest.approx(math.radians(45.0))
        mid = (az[0] + gap / 2 - FACE_THETA[face.name] + math.pi) % (2 * math.pi) - math.pi
        assert mid == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("cell", [True, False])
def test_each_camera_sees_the_whole_specimen_height_on_its_face(cell):
    rig = paper_rig(cell=cell)
    sp = Specimen()
    th = np.linspace(-math.radians(50), math.radians(50), 11)
    Y = np.array([0.0, 75.0, 150.0])
    for face in rig.faces:
        T, YY = np.meshgrid(FACE_THETA[face.name] + th, Y)
        xyz = np.stack([sp.radius * np.sin(T), YY, sp.radius * np.cos(T)], -1)
        for cam in face.cameras.values():
            uv = cam.project(xyz) if rig.cell is None else rig.cell.project(cam, xyz)[0]
            w, h = cam.size
            assert np.isfinite(uv).all()
            assert (uv[..., 0] > 0).all() and (uv[..., 0] < w - 1).all()
            assert (uv[..., 1] > 0).all() and (uv[..., 1] < h - 1).all()
            # the height fills a good part of the frame: > 50 % (58 % through the cell)
            span = uv[2, 5, 1] - uv[0, 5, 1]
            assert -span / h > (0.55 if cell else 0.5)


def test_scale_keeps_the_field_of_view():
    full = paper_rig(faces=("front",))
    small = paper_rig(scale=0.25, faces=("front",))
    xyz = np.array([[5.0, 20.0, -30.0], [-10.0, 140.0, -35.0]])
    for name in full.cameras:
        a, b = full.cameras[name], small.cameras[name]
        assert b.size == (912, 1216)
        # pixel centres at integers: u' = k (u + 1/2) - 1/2
        assert_allclose(b.project(xyz), 0.25 * (a.project(xyz) + 0.5) - 0.5, atol=1e-9)
        assert_allclose(scale_camera(a, 0.25).K, b.K, atol=1e-9)
    assert full.scaled(0.25).cameras["front_left"].size == (912, 1216)
    with pytest.raises(ValueError, match="scale"):
        scale_camera(full.cameras["front_left"], 0.0)


def test_rig_rejects_bad_options():
    with pytest.raises(ValueError, match="face"):
        paper_rig(faces=("top",))
    with pytest.raises(ValueError, match="inside the cell"):
        paper_rig(distance=50.0)
    with pytest.raises(KeyError, match="faces are"):
        paper_rig(faces=("front",)).face("rear")


# --- calibration sheet, dummies and stages -------------------------------------------------


def test_calibration_sheet_on_the_cell_surface():
    cell = RefractiveCell()
    sheet = calibration_sheet(cell)
    tg = sheet.targets()
    assert_allclose(np.hypot(tg.x, tg.z), cell.outer_radius, rtol=0, atol=1e-9)
    assert sheet.circumferential_pitch == pytest.approx(10.0, abs=0.1)
    assert sheet.vertical_pitch == 10.0
    assert np.ptp(tg.y.values) > 120
    assert calibration_sheet(140.0).radius == 140.0


def test_stage_paths():
    p3 = stage_path(3)
    a = 0.05
    assert_allclose(p3.positions[:5], [[0, 0, 0], [a, 0, 0], [a, a, 0], [a, a, a], [0, 0, 0]])
    assert p3.positions.shape == (13, 3)
    assert p3.positions[:, :].max() == 5.0
    p2 = stage_path(2, steps=(5.0,), repeat=2)
    assert (p2.positions[:, 1] == 0).all()  # the 2-DOF (X-Z) stage has no Y
    assert_allclose(p2.positions[::2], [[0, 0, 0], [5, 0, 0], [5, 0, 5], [0, 0, 0]])
    dummy = dummy_cylinder()
    tg = dummy.targets()
    xyz = np.stack([tg[k].values for k in "xyz"], -1)
    for t in p2.times:
        moved = p2.motion(xyz, t)
        assert_allclose(moved - xyz, np.broadcast_to(p2.positions[int(t)], xyz.shape), atol=1e-12)
    with pytest.raises(ValueError, match="dof"):
        stage_path(4)


# --- the cell under pressure ----------------------------------------------------------------


def _lame_bvp(r, a, b, p, E, nu):
    """Independent closed form: solve u = C1 r + C2 / r with the boundary conditions.

    Plane stress (open ends): sigma_r = E / (1 - nu^2) (u' + nu u / r);
    sigma_r(a) = -p, sigma_r(b) = 0.
    """
    k = E / (1 - nu**2)

    def sr_coeffs(r_):  # sigma_r = k [C1 (1 + nu) - C2 (1 - nu) / r^2]
        return np.array([k * (1 + nu), -k * (1 - nu) / r_**2])

    A = np.stack([sr_coeffs(a), sr_coeffs(b)])
    C1, C2 = np.linalg.solve(A, [-p, 0.0])
    return C1 * r + C2 / r


def test_lame_matches_independent_solution():
    a, b = 115.0, 133.0
    r = np.linspace(a, b, 7)
    for p_kpa, E, nu in ((400.0, 3000.0, 0.37), (100.0, 3300.0, 0.35), (1000.0, 2500.0, 0.4)):
        got = lame_radial_displacement(
            r, inner_radius=a, outer_radius=b, pressure_kPa=p_kpa, E_MPa=E, nu=nu
        )
        assert_allclose(got, _lame_bvp(r, a, b, p_kpa / 1000.0, E, nu), rtol=1e-12, atol=0)


def test_closed_ends_add_axial_stress():
    a, b, p, E, nu = 115.0, 133.0, 0.4, 3000.0, 0.37
    open_ = lame_radial_displacement(b, inner_radius=a, outer_radius=b, pressure_kPa=400.0)
    closed = lame_radial_displacement(
        b, inner_radius=a, outer_radius=b, pressure_kPa=400.0, ends="closed"
    )
    sigma_z = p * a * a / (b * b - a * a)
    assert float(open_ - closed) == pytest.approx(nu * b * sigma_z / E, rel=1e-12)


def test_paper_cell_expansion_at_400_kpa():
    cell = RefractiveCell()
    c = cell_under_pressure(cell, 400.0)
    # Lame with E = 3 GPa: 0.105 mm on the outer radius, 0.21 mm on the diameter
    # (the paper's "0.1 mm" matches the radius; see cell_under_pressure's Notes)
    assert c.outer_radius - 133.0 == pytest.approx(0.1051, abs=1e-4)
    assert c.inner_radius - 115.0 == pytest.approx(0.1119, abs=1e-4)
    assert (c.n_wall, c.n_water, c.axis_direction) == (cell.n_wall, cell.n_water, (0, 1, 0))
    # linear in pressure, identity at zero
    c2 = cell_under_pressure(cell, 200.0)
    assert (c2.outer_radius - 133.0) * 2 == pytest.approx(c.outer_radius - 133.0, rel=1e-12)
    assert cell_under_pressure(cell, 0.0) == cell
    with pytest.raises(ValueError, match="ends"):
        cell_under_pressure(cell, 400.0, ends="sealed")


def test_cell_deflection_apparent_displacement_is_small_as_in_the_paper():
    # the paper saw < 0.02 mm (about 0.005 mm/100 kPa) of apparent displacement of a
    # rigid cylinder when the cell pressure rose to 400 kPa
    from stereotriax.synthetic import Identity, ground_truth
    from stereotriax.triangulate import triangulate

    rig = paper_rig(faces=("front",))
    pts = ground_truth(Specimen(), Identity(), [0.0], ["front"])
    xyz = np.stack([pts[k].isel(time=0, face=0).values for k in "xyz"], -1)
    xyz = xyz[np.isfinite(xyz).all(-1)]
    cams = list(rig.cameras.values())
    moved = []
    for p in (200.0, 400.0):
        pressurised = cell_under_pressure(rig.cell, p)
        uv = np.stack([pressurised.project(c, xyz)[0] for c in cams])
        tri = triangulate(cams, uv, rig.cell)  # processed with the unpressurised cell
        moved.append(np.linalg.norm(tri.points - xyz, axis=-1).max())
    assert 0.001 < moved[1] < 0.02
    assert moved[1] / moved[0] == pytest.approx(2.0, rel=0.1)  # elastic: linear
