"""The sheet as wrapped: its radius or print scale fitted with the cameras (sheetfit).

Synthetic sheet calibrations without images (tests/sheet_points.py) check the fit
against the geometry that made the dots, and that the photos determine the radius
over the scale only; one rendered project (1/8 scale, the typical laboratory's
cameras, the sheet on an outer radius 0.2 mm larger than its CSV says) goes through
``stereotriax calibrate`` with ``[calibration.sheet] fit = "radius"``, and with
``distortion = "none"`` to the refusal that points at the residual figure.
"""

import json
import math
import re

import numpy as np
import pytest
from sheet_points import sheet_calibration

from stereotriax import demo, io
from stereotriax.config import calibrate_config
from stereotriax.errors import CalibrationError
from stereotriax.sheet import CalibrationSheet
from stereotriax.sheetfit import fit_sheet, scaled_known, sheet_reference, wrapped_xyz
from stereotriax.synthetic import Laboratory
from stereotriax.synthetic.rig import paper_rig

CAMERAS = ("distortion", "blur", "camera_noise", "jpeg", "vignetting")


@pytest.fixture(scope="module")
def sheet():
    s = CalibrationSheet()
    known = s.known_xyz()
    R0, th, y = sheet_reference(known)
    return s, known, R0, (th, y)


def _turn(a):
    """An angle difference in (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_wrapped_geometry(sheet):
    s, known, R0, ref = sheet
    assert abs(R0 - (s.outer_radius + s.thickness)) < 1e-9  # the dots on the paper
    xyz = np.array([known[(0, c)] for c in (0, 1)] + [known[(1, 0)]])
    X = wrapped_xyz(xyz, nominal_radius=R0, radius=R0 + 0.5, scale=1.002, reference=ref)
    # the reference dot keeps its angle and height; arc length and height scaled
    theta = np.arctan2(X[:, 0], X[:, 2])
    theta0 = np.arctan2(xyz[:, 0], xyz[:, 2])
    assert abs(_turn(theta[0] - ref[0])) < 1e-12 and X[0, 1] == pytest.approx(ref[1], abs=1e-12)
    arc = (R0 + 0.5) * abs(_turn(theta[1] - theta[0]))
    arc0 = R0 * abs(_turn(theta0[1] - theta0[0]))
    assert arc0 == pytest.approx(s.pitch, rel=1e-9)
    assert arc == pytest.approx(1.002 * arc0, rel=1e-12)
    assert X[2, 1] - X[0, 1] == pytest.approx(1.002 * (xyz[2, 1] - xyz[0, 1]), rel=1e-12)
    np.testing.assert_allclose(np.hypot(X[:, 0], X[:, 2]), R0 + 0.5, rtol=1e-12)
    # the scale bar's route: the same scaled arcs on the typed radius
    k = scaled_known(known, 1.002)
    np.testing.assert_allclose(
        np.array([k[(0, 1)]]), wrapped_xyz(xyz[1:2], nominal_radius=R0, radius=R0,
                                           scale=1.002, reference=ref), atol=1e-12)  # fmt: skip
    assert scaled_known(known, 1.0) is known


def test_bad_input(sheet):
    _, known, _, _ = sheet
    with pytest.raises(ValueError, match=r"scale must be .* got 1.05"):
        scaled_known(known, 1.05)
    with pytest.raises(CalibrationError, match="no reference dot"):
        sheet_reference({k: v for k, v in known.items() if k != (0, 0)})
    flat = {k: (v[0], v[1], 0.0) for k, v in known.items()}
    with pytest.raises(CalibrationError, match="not on one cylinder"):
        sheet_reference(flat)
    with pytest.raises(ValueError, match="fit"):
        fit_sheet({}, known, fit="both")


def _fitted(sheet, fit, radius, scale, seeds):
    _, known, R0, ref = sheet
    lab = Laboratory.typical()
    rig = paper_rig(scale=0.125, faces=("front",))
    csv = np.array(list(known.values()))
    X = wrapped_xyz(csv, nominal_radius=R0, radius=radius, scale=scale, reference=ref)
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        res = {
            n: sheet_calibration(lab.camera(n, c), known, rng=rng, true_xyz=X,
                                 distortion="k1k2p1p2", name=n)
            for n, c in rig.cameras.items()
        }  # fmt: skip
        out.append(fit_sheet(res, known, fit=fit))
    return out


def test_fit_recovers_the_radius_or_the_scale(sheet):
    """Two cameras at 1/8 scale, 0.02 px of noise: over 10 seeds the radius came
    0.212 +- 0.041 mm for 0.2 (standard error 0.044), the scale 1.00191 +- 0.00031
    for 1.002 (standard error 0.00033); within 3.5 standard errors on 2 seeds."""
    _, _, R0, _ = sheet
    for res, sh in _fitted(sheet, "radius", R0 + 0.2, 1.0, (0, 1)):
        assert sh.fitted == "radius" and sh.scale == 1.0
        assert 0.02 < sh.standard_error < 0.08
        assert abs(sh.radius_change - 0.2) < 3.5 * sh.standard_error
        # the cameras and their points hold the sheet as fitted
        r = res["front_left"]
        np.testing.assert_allclose(np.hypot(r.points.x, r.points.z), sh.radius, rtol=1e-12)
        assert r.report.parameter_names[-1] == "tz" and r.rms_px < 0.04
    for _, sh in _fitted(sheet, "scale", R0, 1.002, (2,)):
        assert sh.fitted == "scale" and sh.radius == R0
        assert abs(sh.scale - 1.002) < 3.5 * sh.standard_error < 0.002


def test_the_photos_fix_the_radius_over_the_scale(sheet):
    """A sheet printed 0.2 % large on the typed radius looks like one at 100 % on a
    radius 0.2 % smaller (the module's similarity): fitted with the scale typed 1 the
    radius comes R0 / 1.002 (-0.266 mm; over 10 seeds -0.253 +- 0.041)."""
    _, _, R0, _ = sheet
    for _, sh in _fitted(sheet, "radius", R0, 1.002, (3,)):
        assert abs(sh.radius - R0 / 1.002) < 3.5 * sh.standard_error


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """The typical laboratory's cameras and a sheet on an outer radius 0.2 mm larger
    than its CSV says, photographed at 1/8 scale."""
    lab = Laboratory.typical().only(*CAMERAS, "cell_radii")
    rig = paper_rig(scale=0.125, faces=("front",))
    out = tmp_path_factory.mktemp("sheetfit")
    (toml,) = demo.write_calibration(out, rig, rng=np.random.default_rng(7), laboratory=lab)
    return toml, lab.actual_rig(rig)


def _typed(toml, distortion, fit):
    text = re.sub(r'^distortion = "\w+"', f'distortion = "{distortion}"', toml.read_text(),
                  flags=re.M)  # fmt: skip
    text = text.replace("# fit = ", f'fit = "{fit}"  # ', 1)
    path = toml.with_name(f"calibrate-{distortion}-{fit}.toml")
    path.write_text(text)
    return path


def test_calibrate_fits_the_radius(project):
    toml, true = project
    cal = calibrate_config(_typed(toml, "k1k2p1p2", "radius"))
    sheet = cal["sheet"]
    # 1/8 scale, one photo per camera: the radius to about 0.02 mm (0.005 mm at 1/4)
    assert sheet["fitted"] == "radius" and abs(sheet["radius_change_mm"] - 0.2) < 0.06
    assert abs(sheet["radius_change_mm"] - 0.2) < 4 * sheet["standard_error"] + 0.01
    cams = io.load_cameras(cal["cameras"])
    for n, c in true.cameras.items():
        assert np.linalg.norm(cams[n].center - c.center) < 0.05, n
    summary = json.loads((cal["report"] / "summary.json").read_text())
    assert summary["sheet"]["radius_mm"] == pytest.approx(sheet["radius_mm"])
    assert "sheet radius fitted" in (cal["report"] / "report.txt").read_text()
    facts = json.loads(cal["cameras"].read_text())
    assert "sheet_geometry" in json.dumps(facts)


def test_calibrate_refuses_a_lens_left_out(project):
    toml, _ = project
    path = _typed(toml, "none", "none")
    with pytest.raises(CalibrationError, match=r"front_left_residuals\.png") as info:
        calibrate_config(path)
    assert 'Fit distortion (distortion = "k1k2p1p2")' in str(info.value)
    report = path.parent / "calibration-report"
    text = (report / "report.txt").read_text()
    # each camera's verdict and each refusal
    assert text.count("grow with the image radius (see front_") == 4
