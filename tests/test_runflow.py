"""From photographs to stiffness through ``stereotriax run``: the log, the specimen, the
stiffness, the report, the CSV export, and the stereo-consistency checks.

The cameras are calibrated from rendered photos of the calibration sheet wrapped on the
cell, as ``stereotriax calibrate`` does (the demo's project writers), and the cell is
the nominal one a user types: the synthetic truth (true cameras, true strains) only
scores. The tolerances of the accuracy checks come from the distribution over seeds
that ``benchmarks/tolerances.py runflow`` prints (seeds and numbers beside each).
"""

import csv
import dataclasses
import shutil

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from stereotriax import io
from stereotriax.demo import NOMINAL_CELL, write_calibration
from stereotriax.errors import StereoConsistencyError
from stereotriax.refraction import RefractiveCell
from stereotriax.rig import Face, Measurement, Test, check_stereo, expected_miss_distance
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.vocabulary import STATUS

synthetic = pytest.importorskip("stereotriax.synthetic")
render = pytest.importorskip("stereotriax.synthetic.render")
rigmod = pytest.importorskip("stereotriax.synthetic.rig")
CameraNoise = pytest.importorskip("stereotriax.synthetic.noise").CameraNoise

SCALE = 0.25
H0, D0 = 150.0, 75.0
EPS = np.array([0.0, 0.0, 0.0, 1e-3, 2e-3, 4e-3, 6e-3, 8e-3])
TIMES = 60.0 * np.arange(EPS.size)
LAW = synthetic.ModifiedHyperbola.kasaoka()


SEED = 7  # of the photos' noise; the sheet photos take SEED + 1


def make_lab(out, seed=SEED):
    """Front face through the cell at 1/4 scale: 3 frames at rest, then compression,
    and the cameras calibrated from rendered photos of the sheet (``stereotriax
    calibrate``'s code path on the demo's calibration project)."""
    from stereotriax.config import calibrate_config

    specimen = synthetic.Specimen()
    rig = rigmod.paper_rig(scale=SCALE, faces=("front",))
    ea = synthetic.TimeSeries(TIMES, EPS)
    deformation = synthetic.HomogeneousStrain(
        eps_a=ea, eps_r=synthetic.TimeSeries(TIMES, -EPS / 2)
    )
    series = render.render_series(
        rig,
        specimen,
        deformation,
        TIMES,
        rng=np.random.default_rng(seed),
        noise=CameraNoise(),  # read and shot noise: the stationary frames scatter
        out_dir=out / "photos",
    )
    (toml,) = write_calibration(
        out / "calibration", rig, rng=np.random.default_rng(seed + 1), noise=CameraNoise()
    )
    cameras = calibrate_config(toml)["cameras"]
    return {
        "rig": rig,  # the truth: only to score, and to make a wrong rig from
        "specimen": specimen,
        "series": series,
        "out": out,
        "cameras_file": cameras,
        "cameras": io.load_cameras(cameras),
        "rms": {c: v["rms_px"] for c, v in io.load_calibration_info(cameras).items()},
    }


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return make_lab(tmp_path_factory.mktemp("runflow"))


def _grid(lab):
    return TargetGrid(layout=lab["specimen"].grid, row_colour="red", column_colour="green")


def _face(lab, cameras=None, **kw):
    """The front face with the calibrated cameras (or ``cameras``) and the nominal cell."""
    cams = cameras or dict(lab["cameras"])
    return Face(name="front", cameras=cams, cell=RefractiveCell(**NOMINAL_CELL), **kw)


def _first_images(lab, swap=False):
    paths = {c: list(lab["series"].paths[c][:2]) for c in lab["rig"].cameras}
    if swap:
        a, b = list(paths)
        paths = {a: paths[b], b: paths[a]}
    return paths


def _write_log(lab, path, *, lag=30.0):
    """The loading frame's log: dense, load in N, pore pressure in MPa, ISO date-times
    on a clock ``lag`` s behind the photos' (the config's time_offset puts it back)."""
    t = np.arange(-60.0, TIMES[-1] + 61.0, 10.0)
    eps = np.interp(t, TIMES, EPS)
    q = 1000.0 * LAW.secant(eps) * eps  # kPa
    area = np.pi * D0**2 / 4 / (1 - eps)  # undrained
    start = io.ImageSeries.from_folder(lab["out"] / "photos" / "front_left").times[0]
    stamps = start + ((t - lag) * 1e9).astype("timedelta64[ns]")
    pd.DataFrame(
        {
            "when": pd.to_datetime(stamps).strftime("%Y-%m-%dT%H:%M:%S.%f"),
            "load_N": q * area / 1e3,
            "cell_kPa": 450.0,
            "pore_MPa": 0.2 + 1e-5 * t,
            "disp_mm": eps * H0,
            "dV_ml": 0.0,
        }
    ).to_csv(path, index=False)


def _write_config(lab, tmp_path, *, specimen=True, log=True, extra="", uncertainty=False):
    shutil.copy(lab["cameras_file"], tmp_path / "cameras.json")  # the calibrated cameras
    cams = "\n".join(
        f'[[faces.cameras]]\nname = "{c}"\nimages = "{lab["out"] / "photos" / c}"\n'
        for c in lab["cameras"]
    )
    cell = RefractiveCell(**NOMINAL_CELL)  # what the user types
    parts = [
        '[output]\npath = "out/results.nc"\nreport = "out/report"\n',
        f'[grid]\nlayout = "{lab["specimen"].grid}"\n'
        'row_colour = "red"\ncolumn_colour = "green"\n',
        '[tracker]\nmethod = "icgn"\n',
        f"[test]\nstationary = [0, 3]\nchunk = 4\nuncertainty = {str(uncertainty).lower()}\n",
    ]
    if specimen:
        parts.append(f"[specimen]\nheight = {H0}\ndiameter = {D0}\ndot_diameter = 2.5\n")
    if log:
        _write_log(lab, tmp_path / "log.csv")
        parts.append(
            '[log]\npath = "log.csv"\ntime_offset = 30.0\n'
            '[log.columns]\ntime = "when"\naxial_load = "load_N"\ncell_pressure = "cell_kPa"\n'
            'pore_pressure = "pore_MPa"\nram_displacement = "disp_mm"\nvolume_change = "dV_ml"\n'
            '[log.units]\naxial_load = "N"\npore_pressure = "MPa"\nvolume_change = "ml"\n'
        )
    parts.append(
        f'[[faces]]\nname = "front"\ncalibration = "cameras.json"\n'
        f"cell = {{ outer_radius = {cell.outer_radius}, inner_radius = {cell.inner_radius} }}\n"
        f"{extra}\n{cams}"
    )
    cfg = tmp_path / "run.toml"
    cfg.write_text("\n".join(parts))
    return cfg


@pytest.fixture(scope="module")
def run(lab, tmp_path_factory):
    """``stereotriax run run.toml -v`` (options after the sub-command) on the lab."""
    from stereotriax.cli import main

    tmp = tmp_path_factory.mktemp("run")
    cfg = _write_config(lab, tmp, uncertainty=True)  # the report's uncertainty map too
    assert main(["run", str(cfg), "--quiet", "-v"]) == 0
    return {"dir": tmp, "m": Measurement.open(tmp / "out" / "results.nc")}


# --- stereo consistency -------------------------------------------------------------


def test_swapped_cameras_stop_the_run(lab):
    test = Test([_face(lab)], grid=_grid(lab), tracker=HybridTracker(progress=False))
    with pytest.raises(StereoConsistencyError, match="swapped") as err:
        test.measure(_first_images(lab, swap=True))
    assert "front" in str(err.value) and "calibration file" in str(err.value)
    assert isinstance(err.value, ValueError)  # a plain `except ValueError` still works


def test_first_frame_miss_ratio_good_and_swapped(lab):
    grid = _grid(lab)
    face = _face(lab)
    first = {
        c: grid.detect(io.read_image(p[0], grey=False)) for c, p in _first_images(lab).items()
    }
    good = check_stereo(face, first)
    # a correct calibration: rays meet to a small fraction of what the calibration allows
    assert good["median_ratio"] < 0.5 and good["n_targets"] > 150
    a, b = list(first)
    with pytest.raises(StereoConsistencyError, match=r"times the .* mm the calibration allows"):
        check_stereo(face, {a: first[b], b: first[a]})


def test_wrong_calibration_file_stops_the_run(lab):
    # another rig's cameras under the same names (a closer, wider pair), with the RMS
    # facts a calibration writes. (A file whose whole rig is rotated or shifted, e.g.
    # the rear face's cameras, gives consistent rays and the same strains: not an error.)
    other = rigmod.paper_rig(scale=SCALE, faces=("front",), distance=200.0, stereo_angle=60.0)
    rms = lab["rms"]  # the facts of the calibration
    test = Test([_face(lab, cameras=dict(other.cameras), rms_px=rms)], grid=_grid(lab))
    with pytest.raises(StereoConsistencyError, match="calibration file"):
        test.measure(_first_images(lab))
    # the right file with the same RMS facts passes
    test = Test([_face(lab, rms_px=rms)], grid=_grid(lab))
    grid = _grid(lab)
    first = {
        c: grid.detect(io.read_image(p[0], grey=False)) for c, p in _first_images(lab).items()
    }
    assert check_stereo(test.faces[0], first)["median_ratio"] < 0.1


def test_expected_miss_distance_is_rms_footprint(lab):
    # the formula on the rig's own cameras (fx == fy there): no measurement
    face = _face(lab, cameras=dict(lab["rig"].cameras), rms_px={"front_left": 0.3})
    # front_right: the default 0.5 px
    cams = list(face.cameras.values())
    X = np.array([[[0.0, 75.0, 37.5]]])
    uv = np.ones((2, 1, 1, 2))
    d = [np.sqrt(((X[0, 0] - c.center) ** 2).sum()) for c in cams]
    s = [0.3 * d[0] / cams[0].fx, 0.5 * d[1] / cams[1].fx]  # fx == fy in the synthetic rig
    assert_allclose(
        expected_miss_distance(face, X, uv), np.sqrt(np.mean(np.square(s))), rtol=1e-12
    )
    uv[1] = np.nan  # seen by one camera only: that camera's footprint
    assert_allclose(expected_miss_distance(face, X, uv), s[0], rtol=1e-12)


def test_points_far_off_the_rays_are_flagged(lab, run):
    m = run["m"]
    test = Test([_face(lab, rms_px=lab["rms"])], grid=_grid(lab))
    tracks = {c: t.copy(deep=True) for c, t in m.tracks.items()}
    bad = tracks["front_left"]
    good = (m.points["status"].isel(face=0) == 0).all("time").values  # ok in every frame
    rc = set(zip(m.points["row"].values[good], m.points["col"].values[good], strict=True))
    k = next(
        i
        for i in range(bad.sizes["target"] // 2, bad.sizes["target"])
        if (int(bad["row"][i]), int(bad["col"][i])) in rc
    )
    bad["v"][{"target": k}] = bad["v"][{"target": k}] + 4.0  # 4 px off its epipolar line
    pts = test._points(tracks, m.points["time"].values)
    row, col = int(bad["row"][k]), int(bad["col"][k])
    at = np.flatnonzero((pts["row"].values == row) & (pts["col"].values == col))[0]
    flag = STATUS["triangulation"].large_miss_distance
    assert (pts["status"].isel(face=0, target=at).values == flag).all()
    assert np.isnan(pts["x"].isel(face=0, target=at)).all()
    others = np.delete(pts["status"].isel(face=0).values, at, axis=1)
    assert not (others == flag).any()
    assert (m.points["miss_distance"] < m.points["expected_miss"]).sum() > 0.99 * np.isfinite(
        m.points["x"]
    ).sum()


# --- Test validation -----------------------------------------------------------------


def test_axis_and_stationary_checked_before_tracking(lab):
    face = _face(lab)
    with pytest.raises(ValueError, match=r"axis must be one of \['cell', 'fitted', 'rigid'\]"):
        Test([face], grid=_grid(lab), axis="fited")
    test = Test([face], grid=_grid(lab))
    images = _first_images(lab)
    for bad, msg in (
        (slice(0, 1), "at least 2 frames"),
        ([0, 5], r"must lie in \[0, 2\)"),
        ([0.0, 1.0], "integer frame indices"),
    ):
        with pytest.raises((ValueError, TypeError), match=msg):
            test.measure(images, stationary=bad)


def test_default_axis_is_cell_unless_faces_surround_the_specimen(lab):
    grid = _grid(lab)
    assert Test([_face(lab)], grid=grid).axis == "cell"
    four = rigmod.paper_rig(scale=SCALE, faces=("front", "rear", "left", "right"))
    faces = {
        f: Face(name=f, cameras={c: four.cameras[c] for c in four.cameras if c.startswith(f)})
        for f in ("front", "rear", "left")
    }
    assert Test([faces["front"], faces["rear"]], grid=grid).axis == "fitted"
    assert Test([faces["front"], faces["left"]], grid=grid).axis == "cell"  # 90 deg apart
    assert Test([faces["front"]], grid=grid, axis="fitted").axis == "fitted"


# --- the run to the stiffness ---------------------------------------------------------


def test_run_recovers_local_and_external_strain(run):
    m = run["m"]
    reg = m.average["eps_a_regression"]
    for dom in ("whole", "middle_third"):
        # over the seeds 7 (this one), 0-4: at most 1.1e-5 (whole), 1.9e-5 (middle third)
        assert_allclose(reg.sel(domain=dom).values, EPS, rtol=0, atol=3e-5)
    # the middle third is of H0 (50 mm about mid-height), not of the targets' span
    lo, hi = m.axial.attrs["height"]
    assert_allclose(hi - lo, H0)
    y0 = m.points["Y0"].values
    mid = 0.5 * (np.nanmin(y0) + np.nanmax(y0))
    n_mid = ((y0 >= mid - H0 / 6) & (y0 <= mid + H0 / 6)).sum()
    assert int(m.axial["n_targets"].sel(domain="middle_third").isel(time=0, face=0)) == n_mid
    gs = m.global_strains
    assert_allclose(gs["eps_a"].values, EPS, rtol=0, atol=1e-12)  # ram / H0, log aligned
    assert_allclose(gs["eps_r"].values, 1 - np.sqrt(1 / (1 - EPS)), rtol=0, atol=1e-12)
    assert_allclose(gs["pore_pressure"].values, 200 + 1e-2 * TIMES, rtol=1e-9)  # MPa -> kPa


def test_run_recovers_the_stiffness(run):
    m = run["m"]
    st = m.stiffness
    big = EPS >= 2e-3
    truth = LAW.secant(EPS[big])
    ext = st["E_sec"].sel(source="external").values[big]
    # q from the log in N on the corrected area; the interpolated log (10 s samples)
    assert_allclose(ext, truth, rtol=2e-3)
    loc = st["E_sec"].sel(source="local_whole").values[big]
    assert_allclose(loc, truth, rtol=0.007)  # seeds 7, 0-4: 0.0018-0.0035
    assert np.isnan(st["nu_sec"].values[EPS < 1e-4]).all()  # a ratio of two noises
    # seeds 7, 0-4: nu_sec within 0.013-0.022 of 0.5 (at 0.1 % strain, a ratio of two
    # small strains), nu within 0.0044-0.0050
    assert_allclose(st["nu_sec"].values[EPS >= 1e-3], 0.5, atol=0.035)
    assert_allclose(float(st["nu"]), 0.5, atol=0.008)
    assert float(m.global_strains["p_eff"][0]) == pytest.approx(250.0)
    deg = m.degradation
    assert set(deg["source"].values) == {"local_whole", "local_middle_third", "external"}
    e = deg["eps_a"].sel(source="external").values
    ok = np.isfinite(e) & (e > 1.5e-3)
    assert_allclose(
        deg["E_sec"].sel(source="external").values[ok], LAW.secant(e[ok]), rtol=0.03
    )  # bin means of E against bin means of strain: a curvature error of ~1 %


def test_run_writes_the_report(run):
    names = {p.name for p in (run["dir"] / "out" / "report").iterdir()}
    assert names == {
        "strain_map_front.png",
        "strain_uncertainty_front.png",  # the run has the uncertainty ([test] uncertainty)
        "axial_strain.png",
        "q_strain.png",
        "stiffness.png",
        "precision.png",
        "cell.txt",
    }


def test_results_round_trip_with_the_analysis(run, tmp_path):
    m = run["m"]
    for name in ("average", "global_strains", "stiffness", "degradation"):
        assert getattr(m, name) is not None, name
    assert m.stiffness["E_sec"].attrs["units"] == "MPa"
    assert m.points["expected_miss"].attrs["units"] == "mm"
    again = Measurement.open(m.to_netcdf(tmp_path / "again.nc"))
    for f in dataclasses.fields(Measurement):
        a, b = getattr(m, f.name), getattr(again, f.name)
        if f.name == "propagation":  # in memory only (docs/uncertainty.md)
            assert b is None
        elif f.name == "tracks":
            assert set(a) == set(b)
        elif a is not None:
            assert a.identical(b), f.name


def test_export_writes_tidy_csv_with_units(run, tmp_path):
    from stereotriax.cli import main

    out = tmp_path / "csv"
    assert main(["export", str(run["dir"] / "out" / "results.nc"), "--out", str(out)]) == 0
    m = run["m"]
    files = {p.name for p in out.iterdir()}
    assert files == {
        "points.csv",
        "element_strains.csv",
        "global_strains.csv",
        "stiffness.csv",
        "degradation.csv",
    }
    pts = pd.read_csv(out / "points.csv")
    assert {"time [s]", "x [mm]", "miss_distance [mm]", "status"} <= set(pts.columns)
    assert len(pts) == m.points.sizes["time"] * m.points.sizes["target"]
    assert set(pts["status"]) <= set(STATUS["triangulation"].meanings)
    sel = pts[(pts["time [s]"] == TIMES[-1])]
    assert_allclose(
        np.sort(sel["y [mm]"].dropna()),
        np.sort(
            m.points["y"].isel(time=-1).values[np.isfinite(m.points["y"].isel(time=-1).values)]
        ),
    )
    stiff = pd.read_csv(out / "stiffness.csv")
    assert_allclose(
        stiff["E_sec_external [MPa]"].values,
        m.stiffness["E_sec"].sel(source="external").values,
        equal_nan=True,
    )
    with open(out / "global_strains.csv") as fh:
        header = next(csv.reader(fh))
    assert "eps_a_regression_middle_third [1]" in header
    assert "global_q [kPa]" in header and "local_eps_r [1]" in header


def test_one_face_fitted_axis_is_noisier_than_the_cell_axis(lab, run):
    """The trade-off behind the one-face default: radial strain about the fitted axis
    follows the noise of one arc."""
    from stereotriax.strain import StrainMesh, face_average

    pts = run["m"].points
    mesh = StrainMesh.from_grid(pts, layout=lab["specimen"].grid)
    err = {}
    for axis in ("cell", "fitted"):
        er = face_average(mesh.strains(pts, axis=axis))["eps_r"].values
        err[axis] = float(np.sqrt(np.mean((er - (-EPS / 2)) ** 2)))
    # seeds 7, 0-4: fitted / cell 5.2-7.5; cell axis 1.23e-5 to 1.58e-5 rms
    assert err["fitted"] > 3 * err["cell"], err
    assert err["cell"] < 2.5e-5, err  # 0.0025 % of radial strain


def test_analysis_report_and_export_without_a_log(lab, run, tmp_path):
    """Images only: face averages and Poisson's ratio, no stiffness, no global strains."""
    from stereotriax.export import export_csv
    from stereotriax.report import write_report

    m = run["m"]
    bare = Measurement(
        points=m.points, strains=m.strains, axial=m.axial, precision=m.precision
    ).analyse(height=H0)
    assert bare.global_strains is None and bare.degradation is None
    assert "E_sec" not in bare.stiffness and "nu_sec" in bare.stiffness
    assert_allclose(
        bare.average["eps_a_regression"].sel(domain="whole").values, EPS, rtol=0, atol=3e-5
    )
    figures = {p.name for p in write_report(bare, tmp_path / "report", frames=[-1])}
    assert figures == {
        "strain_map_front.png", "strain_uncertainty_front.png", "axial_strain.png",
        "precision.png",
    }  # fmt: skip
    files = {p.name for p in export_csv(bare, tmp_path / "csv")}
    assert files == {"points.csv", "element_strains.csv", "global_strains.csv", "stiffness.csv"}
    with pytest.raises(ValueError, match="outside the series"):
        write_report(bare, tmp_path / "r2", frames=[99])


def test_a_photo_missing_from_one_camera_is_a_flagged_gap(lab, tmp_path):
    # one camera missed a trigger: matched by EXIF time, that frame is flagged `missing`
    # for that camera only, and every later frame stays on its own time
    import shutil

    from stereotriax.cli import main

    photos = tmp_path / "photos"
    shutil.copytree(lab["out"] / "photos", photos)
    lost = sorted((photos / "front_right").iterdir(), key=io.natural_key)[4]
    lost.unlink()
    cfg = _write_config(lab, tmp_path, log=False)
    cfg.write_text(cfg.read_text().replace(str(lab["out"] / "photos"), str(photos)))
    assert main(["run", str(cfg), "--quiet"]) == 0
    m = Measurement.open(tmp_path / "out" / "results.nc")
    flags = STATUS["frame"]
    right = m.tracks["front_right"]["frame_status"].values
    assert right[4] == flags.missing and (np.delete(right, 4) == flags.ok).all()
    assert (m.tracks["front_left"]["frame_status"].values == flags.ok).all()
    assert_allclose(m.points["time"].values, TIMES, atol=1e-3)
    finite = np.isfinite(m.points["y"].isel(face=0).values).sum(axis=1)
    assert finite[4] == 0 and (np.delete(finite, 4) > 150).all()


def test_report_leaves_the_users_matplotlib_alone(run, tmp_path):
    # a notebook's backend (inline) must survive writing a report, and no figure may be
    # left in pyplot's state for the notebook to show
    import matplotlib
    import matplotlib.pyplot as plt

    from stereotriax.report import write_report

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        n_figs = len(plt.get_fignums())
        assert write_report(run["m"], tmp_path / "report", frames=[-1])
        assert matplotlib.get_backend() == "svg"
        assert len(plt.get_fignums()) == n_figs
    finally:
        matplotlib.use(before)
