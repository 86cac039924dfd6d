"""The laboratory as it is: each departure does what it says, the configuration stays nominal.

The lens and the re-seated cell are checked against independent projections in
test_synthetic_render (OpenCV's projectPoints, the forward projection through the
departed cell). Here: the ideal laboratory renders bit for bit what the renderer did
without one; light, highlight, clocks and the log; the project writers.
"""

import doctest
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import brentq

from stereotriax import demo, io, media
from stereotriax.refraction import RefractiveCell
from stereotriax.sheet import CalibrationSheet
from stereotriax.synthetic import (
    DEPARTURES,
    Apparatus,
    CameraDeparture,
    HomogeneousStrain,
    Laboratory,
    ModifiedHyperbola,
    Specimen,
    monotonic_undrained,
)
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.render import RenderOptions, render_calibration, render_series
from stereotriax.synthetic.rig import calibration_sheet, paper_rig


@pytest.fixture(scope="module")
def rig():
    return paper_rig(scale=0.125, faces=("front",))


@pytest.fixture(scope="module")
def typical_project(tmp_path_factory):
    """The demo's project folder of the typical laboratory: 1/16 scale, 3 photos."""
    out = tmp_path_factory.mktemp("typical")
    settings = demo.DemoSettings(
        scale=1 / 16,
        n_stationary=1,
        monotonic_max=0.002,
        monotonic_intervals=((0.002, 1200.0),),
        laboratory="typical",
    )
    truth = demo.make_project(out, settings=settings)
    return out, truth, settings


# --- the ideal laboratory is today's renderer ----------------------------------------


def test_ideal_laboratory_renders_bit_identical_photos():
    rig = paper_rig(scale=1 / 16, faces=("front",))
    sp = Specimen()
    dfm = HomogeneousStrain(eps_a=0.01)
    fast = RenderOptions(supersample=2)  # the same options both ways
    runs = [
        render_series(
            rig, sp, dfm, [0.0, 0.5], rng=np.random.default_rng(3), noise=CameraNoise(),
            laboratory=lab, cell_pressure=None if lab is None else [450.0, 450.0],
            options=fast,
        )
        for lab in (None, Laboratory.ideal())
    ]  # fmt: skip
    for n in rig.cameras:
        assert_array_equal(runs[0].frames[n], runs[1].frames[n])
    assert runs[0].truth.identical(runs[1].truth)
    sheet = calibration_sheet(sheet=CalibrationSheet(outer_radius=133.0))
    cal = [
        render_calibration(
            rig,
            sheet,
            rng=np.random.default_rng(4),
            noise=CameraNoise(),
            laboratory=lab,
            options=RenderOptions(supersample=2, platen_extent=0.0),
        )
        for lab in (None, Laboratory.ideal())
    ]
    for n in rig.cameras:
        assert_array_equal(cal[0].frames[n], cal[1].frames[n])


def test_docstring_examples_run():
    from stereotriax.synthetic import laboratory

    assert doctest.testmod(laboratory, raise_on_error=False).failed == 0


def test_presets_and_departures():
    typical = Laboratory.typical()
    assert Laboratory.ideal().departures() == []
    assert typical.departures() == list(DEPARTURES)
    one = typical.only("cell_pose")
    assert one.departures() == ["cell_pose"] and one.cell_offset == typical.cell_offset
    blur = typical.only("blur")
    assert blur.camera_noise == CameraNoise(psf_sigma=typical.camera_noise.psf_sigma)
    lens = typical.only("distortion")
    assert lens.camera_departure("front_left").clock_offset == 0.0
    lens_left = lens.camera_departure("front_left")
    assert lens_left.distortion == typical.cameras["front_left"].distortion
    assert Laboratory.named("typical") == typical and Laboratory.named(one) is one
    with pytest.raises(ValueError, match="departure must be one of"):
        typical.only("weather")
    with pytest.raises(ValueError, match="laboratory must be one of"):
        Laboratory.named("real")
    with pytest.raises(ValueError, match="cell_offset must be two finite numbers"):
        Laboratory(cell_offset=(1.0,))
    with pytest.raises(ValueError, match="distortion must be 5 finite numbers"):
        CameraDeparture(distortion=(0.1, 0.0))
    with pytest.raises(ValueError, match=r"water_temperature must be within 0\.\.40"):
        Laboratory(water_temperature=60.0)


def test_actual_cell_from_media_and_pose():
    lab = Laboratory.typical()
    nominal = RefractiveCell()
    t, p = 7200.0, 450.0
    cell = lab.test_cell(nominal, t, p)
    outer, inner = media.lame_radii(133.2, 115.5, p)  # 133 + 0.2, 18 - 0.3 thick
    assert_allclose([cell.outer_radius, cell.inner_radius], [outer, inner], rtol=0, atol=1e-12)
    assert cell.n_water == pytest.approx(media.water_index(22.2, wavelength_nm=550.0), abs=1e-12)
    assert cell.n_wall == pytest.approx(1.4926, abs=1e-4)
    assert_allclose(cell.axis_point, (0.5, 0.0, -0.3))
    lean = np.degrees(np.arctan2(np.array(cell.axis_direction)[[0, 2]], cell.axis_direction[1]))
    assert_allclose(lean, (0.1, -0.1), rtol=0, atol=1e-9)
    # at calibration: where the sheet put it, unpressurised
    cal = lab.calibration_cell(nominal)
    assert (cal.outer_radius, cal.axis_point) == (133.2, (0.0, 0.0, 0.0))
    assert Laboratory.ideal().test_cell(nominal, t, p) is nominal


# --- light ------------------------------------------------------------------------------


def test_vignetting_and_lighting_drift_change_grey_levels_as_specified():
    rig = paper_rig(scale=1 / 16, faces=("front",))
    lab = Laboratory(vignetting=0.3, lighting_drift=-0.05, lighting_gradient=0.04)
    sp = Specimen()
    name = "front_left"
    frames = {
        key: render_series(
            rig, sp, None, [3600.0], rng=np.random.default_rng(0), noise=CameraNoise.none(),
            cameras=[name], laboratory=lab if key else None,
            options=RenderOptions(supersample=2),
        ).frames[name][0].astype(float).mean(-1)
        for key in (False, True)
    }  # fmt: skip
    cam = rig.cameras[name]
    h, w = frames[False].shape
    V, U = np.mgrid[0:h, 0:w]
    r2 = (U - cam.cx) ** 2 + (V - cam.cy) ** 2
    corner = max((x - cam.cx) ** 2 + (y - cam.cy) ** 2 for x in (0, w - 1) for y in (0, h - 1))
    want = 0.95 * (1 + 0.04 * (U - cam.cx) / (w / 2)) * (1 - 0.3 * r2 / corner)
    bright = frames[False] > 120
    assert bright.sum() > 200
    ratio = frames[True][bright] / frames[False][bright]
    # 8-bit rounding of both frames: at most 1/120 in the ratio
    assert_allclose(ratio, want[bright], rtol=0, atol=1.0 / 120)
    # the effect is many times the tolerance (a ratio of 1 would fail)
    assert np.abs(want[bright] - 1).max() > 0.1 and np.ptp(want[bright]) > 0.05
    # the calibration photos get the lens's vignetting, not the room's drift
    sheet = calibration_sheet(sheet=CalibrationSheet(outer_radius=133.0))
    cal = {
        key: render_calibration(
            rig, sheet, rng=np.random.default_rng(0), noise=CameraNoise.none(),
            cameras=[name], laboratory=lab if key else None,
            options=RenderOptions(supersample=2, platen_extent=0.0),
        ).frames[name][0].astype(float).mean(-1)
        for key in (False, True)
    }  # fmt: skip
    bright = cal[False] > 150
    assert (r2 / corner)[bright].max() > 0.5  # the sheet's dots reach the corners
    ratio = cal[True][bright] / cal[False][bright]
    assert_allclose(ratio, (1 - 0.3 * r2 / corner)[bright], rtol=0, atol=1.0 / 150)


def _mirror_point(camera, cell, direction, y):
    """Where the lamp's reflection lies on the cell's outer circle at height ``y``.

    Solved on the circle (not per pixel): the outward normal there bisects the
    directions to the camera and to the lamp.
    """
    C = camera.center
    R = cell.outer_radius

    def angle(psi):
        n = np.array([math.sin(psi), 0.0, math.cos(psi)])
        P = R * n + [0.0, y, 0.0]
        c = (C - P) / np.linalg.norm(C - P)
        r = 2 * (c @ n) * n - c  # the camera's line of sight, mirrored
        return math.atan2(r[0] * direction[2] - r[2] * direction[0], r @ direction)

    facing = math.atan2(C[0], C[2])
    grid = facing + np.linspace(-1.2, 1.2, 241)
    f = np.array([angle(p) for p in grid])
    k = np.flatnonzero((np.sign(f[:-1]) != np.sign(f[1:])) & (np.abs(f[:-1]) < 1))
    assert k.size == 1  # one mirror point on the visible arc
    psi = brentq(angle, grid[k[0]], grid[k[0] + 1], xtol=1e-14)
    return R * np.array([math.sin(psi), 0.0, math.cos(psi)]) + [0.0, y, 0.0]


def test_highlight_band_lies_where_the_mirror_reflection_is(rig):
    lab = Laboratory.typical().only("highlight")
    h = lab.highlight
    cell = RefractiveCell()
    for name, cam in rig.cameras.items():
        w, hh = cam.size
        band = lab.light(np.zeros((hh, w, 3), np.float32), cam, 0.0, cell=cell)[..., 0]
        P = _mirror_point(cam, cell, h.direction, cam.center[1])
        u, v = cam.project(P)
        row = band[round(v)]
        k = int(np.argmax(row))
        a, b, c = row[k - 1 : k + 2]
        peak = k + 0.5 * (a - c) / (a - 2 * b + c)  # parabola through the top
        assert abs(peak - u) < 0.25, name
        assert b == pytest.approx(h.intensity, rel=0.05)
    # calibration photos (matte paper) carry no highlight
    img = np.full((hh, w, 3), 0.5, np.float32)
    assert lab.light(img, cam, 0.0, cell=cell, test=False) is img


# --- the project writers ---------------------------------------------------------------


def test_typical_project_writes_only_the_nominal_configuration(typical_project):
    out, truth, settings = typical_project
    text = (out / "test.toml").read_text()
    faces = {"front": ("front_left", "front_right")}
    assert text == demo._test_toml(settings.n_stationary, faces=faces)  # the ideal one's
    cfg = io.read_config(out / "test.toml")
    assert cfg["faces"][0]["cell"] == {"outer_radius": 133.0, "inner_radius": 115.0}
    cal = io.read_config(out / "calibrate.toml")
    assert cal["calibration"]["distortion"] == "k1k2"  # what calibrate tells the user
    assert cal["calibration"]["cell_outer_radius"] == 133.0
    # the sheet's CSV is the printed sheet's, for the nominal cell
    c = np.mean([truth.rig.cameras[n].center for n in faces["front"]], axis=0)
    nominal = CalibrationSheet(outer_radius=133.0, reference_angle=math.atan2(c[0], c[2]))
    nominal.write(out / "nominal-sheet")
    assert (out / "sheet" / "sheet.csv").read_bytes() == (
        out / "nominal-sheet" / "sheet.csv"
    ).read_bytes()
    assert truth.laboratory.name == "typical"


def test_clock_offsets_show_in_the_exif_times(typical_project):
    out, truth, _ = typical_project
    start = np.datetime64("2026-01-05T09:00:00", "ms")
    for name, offset in (("front_left", 2.0), ("front_right", -1.0)):
        got = [io.exif_time(p) for p in sorted((out / "photos" / name).glob("*.jpg"))]
        seconds = (np.array(got, "datetime64[ms]") - start) / np.timedelta64(1, "s")
        assert_allclose(seconds - truth.times, offset, rtol=0, atol=1e-3)


def test_the_log_carries_bedding_noise_and_the_water_temperature(typical_project):
    out, truth, _ = typical_project
    lab = truth.laboratory
    rows = np.genfromtxt(out / "log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    stage = truth.stage
    t_stage = np.clip(truth.times - truth.delay, 0, None)
    F = np.interp(t_stage, stage.times, stage.log["axial_load"].values)
    ideal_ram = truth.eps_a * stage.height + lab.apparatus.compliance_error(F)
    bedding = rows["ext_disp_mm"] - ideal_ram
    loaded = truth.eps_a > 5e-4
    # the seating has closed (0.02 mm) once the load is up; ram and load noise remain
    sd = lab.apparatus.ram_noise + lab.apparatus.compliance * lab.apparatus.load_noise
    assert_allclose(bedding[loaded], 0.02, rtol=0, atol=5 * sd)
    water = lab.water_temperature_at(truth.times)
    assert_allclose(rows["water_C"], water, rtol=0, atol=5 * lab.thermometer_noise + 0.005)
    assert np.any(np.abs(rows["water_C"] - water) > 0.005)  # the thermometer's noise


def test_log_noise_has_the_apparatus_levels():
    """The stage log as the project writer makes it (the laboratory's apparatus, noise
    from the log's own stream) over 300 frames: noise at the stated levels."""
    lab = Laboratory.typical()
    law = ModifiedHyperbola.kasaoka()
    st = monotonic_undrained(
        law, eps_max=0.01, intervals=((0.01, 12.0),), apparatus=lab.apparatus,
        rng=np.random.default_rng(7),
    )  # fmt: skip
    tr = st.truth
    clean = tr["eps_a"].values * st.height + tr["ram_bedding"] + tr["ram_compliance"]
    noise = st.log["ram_displacement"].values - clean.values
    assert noise.size == 501
    # sd within its 99.9 % chi-square band for 500 samples (about +-11 %)
    assert noise.std() == pytest.approx(lab.apparatus.ram_noise, rel=0.12)
    assert abs(noise.mean()) < 4 * lab.apparatus.ram_noise / math.sqrt(noise.size)
    assert isinstance(lab.apparatus, Apparatus) and lab.apparatus.bedding == 0.02


def test_the_demo_is_one_argument_from_the_typical_laboratory():
    from stereotriax.cli import build_parser

    args = build_parser().parse_args(["demo", "--laboratory", "typical", "--quick"])
    assert args.laboratory == "typical"
    assert build_parser().parse_args(["demo"]).laboratory == "ideal"  # the default, for now
    settings = demo.DemoSettings(laboratory=args.laboratory)
    assert settings.laboratory == Laboratory.typical() and settings.distortion == "k1k2"
    assert demo.DemoSettings().laboratory == Laboratory.ideal()
    assert demo.DemoSettings().distortion == "none"
    with pytest.raises(ValueError, match="distortion must be one of"):
        demo.DemoSettings(distortion="fisheye")
