"""The cell that finds itself: its axis refined from the first frame, the guard after it,
and the cell's water index and wall radii per frame.

Truth comes from the synthetic laboratory (a departed cell renders or projects the
pixels; the measurement is given the nominal one), from the independent Fermat
projector of ``test_refraction``, and from exact per-frame triangulation."""

import dataclasses

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import cellfit, media
from stereotriax.cellfit import PARAMETERS, fit_cell, triangulate_states
from stereotriax.errors import CellFitError, ConfigurationError, StereoConsistencyError
from stereotriax.refraction import RefractiveCell
from stereotriax.rig import Face, Measurement, Test, check_stereo
from stereotriax.triangulate import triangulate
from stereotriax.vocabulary import STATUS

synthetic = pytest.importorskip("stereotriax.synthetic")
rigmod = pytest.importorskip("stereotriax.synthetic.rig")
render = pytest.importorskip("stereotriax.synthetic.render")
CameraNoise = pytest.importorskip("stereotriax.synthetic.noise").CameraNoise


def departed(cell, offset_x=0.0, offset_z=0.0, tilt_x=0.0, tilt_z=0.0, height=75.0):
    """The actual cell: its axis through (offset_x, height, offset_z), tilted (degrees)."""
    d = np.array([np.tan(np.radians(tilt_x)), 1.0, np.tan(np.radians(tilt_z))])
    return dataclasses.replace(
        cell, axis_point=(offset_x, height, offset_z), axis_direction=tuple(d)
    )


def truth_at(cell, height):
    """The actual cell's four parameters at ``height`` (the fit's reference height)."""
    p, d = np.asarray(cell.axis_point), np.asarray(cell.axis_direction)
    q = p + (height - p[1]) / d[1] * d
    return np.array([q[0], q[2], *np.degrees(np.arctan(d[[0, 2]] / d[1]))])


def fitted(fit):
    return np.array([fit.values[p] for p in PARAMETERS])


def stderr(fit):
    return np.array([fit.stderr[p] for p in PARAMETERS])


def facing(X, cams, half=45.0):
    """The dots within ``half`` degrees of the azimuth of the cameras' mean centre."""
    c = np.mean([k.center for k in cams], 0)
    ang = np.angle(np.exp(1j * (np.arctan2(X[:, 0], X[:, 2]) - np.arctan2(c[0], c[2]))))
    return X[np.abs(ang) < np.radians(half)]


@pytest.fixture(scope="module")
def front():
    """The paper's full-scale front pair and every 4th specimen dot facing it."""
    rig = rigmod.paper_rig(faces=("front",))
    t = synthetic.Specimen().targets()
    cams = list(rig.cameras.values())
    X = facing(np.stack([t[c].values for c in "xyz"], -1), cams)[::4]
    return {"rig": rig, "cams": cams, "X": X}


def project(cell, cams, X):
    uv = np.stack([cell.project(c, X)[0] for c in cams])
    assert np.isfinite(uv).all()
    return uv


# --- the pose from exact and noisy pixels ------------------------------------------------


def test_pose_from_fermat_pixels_of_a_departed_cell(front):
    """Pixels by Fermat's principle (independent of the library's projector) through a
    cell re-seated 0.8 mm sideways and tilted 0.3/-0.4 deg."""
    from test_refraction import fermat_pixel

    actual = departed(front["rig"].cell, 0.8, 0.0, 0.3, -0.4)
    X = front["X"][::4]  # 14 dots: Fermat is slow
    uv = np.stack([[fermat_pixel(actual, c, x) for x in X] for c in front["cams"]])
    fit = fit_cell([(front["cams"], uv)], front["rig"].cell)
    # one pair: the offset toward it is held (an index error of 0.003 would read as
    # about 2 mm of it), with the seating tolerance as its standard error
    assert fit.held == ("offset_z",) and abs(fit.confounding["offset_z"]) > 1.0
    assert fit.values["offset_z"] == 0.0 and fit.stderr["offset_z"] == 1.0
    # the others from exact pixels, to the prior's pull (under 1e-4 of the move)
    err = fitted(fit) - truth_at(actual, fit.reference_height)
    assert np.all(np.abs(err[[0, 2, 3]]) < 2e-4), err
    assert fit.residual_px < 1e-3 < fit.residual_nominal_px


def test_standard_errors_cover_the_error_on_noisy_pixels(front):
    """Projected pixels plus 0.05 px of Gaussian noise, 6 seeds, the cell re-seated
    0.5 mm and tilted 0.2 deg both ways. The normalised errors of the observable
    parameters (all but the offset toward the cameras at this noise) have an RMS near 1
    (0.7-1.3 over 40 seeds in benchmarks/departures.py); here no |z| exceeds 3.5."""
    actual = departed(front["rig"].cell, 0.5, 0.3, 0.2, 0.2)
    uv0 = project(actual, front["cams"], front["X"])
    z = []
    for seed in range(6):
        noise = np.random.default_rng(seed).normal(0.0, 0.05, uv0.shape)
        fit = fit_cell([(front["cams"], uv0 + noise)], front["rig"].cell)
        err = fitted(fit) - truth_at(actual, fit.reference_height)
        z.append(err / stderr(fit))
        assert abs(fit.residual_px - 0.05) < 0.02  # the noise, measured from the residuals
        # one pair cannot see the offset toward it at this noise; the others it can
        assert fit.observable == {
            "offset_x": True, "offset_z": False, "tilt_x": True, "tilt_z": True
        }  # fmt: skip
        assert abs(err[0]) < 0.05 and np.all(np.abs(err[2:]) < 0.02)
    z = np.array(z)
    assert np.abs(z).max() < 3.5
    assert 0.4 < np.sqrt(np.mean(z[:, [0, 2, 3]] ** 2)) < 1.6


def test_two_faces_at_right_angles_see_every_parameter(front):
    rig = rigmod.paper_rig(faces=("front", "right"))
    actual = departed(rig.cell, 0.5, 0.3, 0.2, 0.2)
    t = synthetic.Specimen().targets()
    X = np.stack([t[c].values for c in "xyz"], -1)[::8]
    views = []
    for f in rig.faces:
        cams = list(f.cameras.values())
        views.append((cams, project(actual, cams, facing(X, cams))))
    one = fit_cell(views[:1], rig.cell)
    both = fit_cell(views, rig.cell)
    assert "offset_z" in one.held and both.held == ()
    assert_allclose(fitted(both), truth_at(actual, both.reference_height), rtol=0, atol=2e-4)
    # the right face looks along x: together they pin the offset toward the front pair
    assert both.data_stderr["offset_z"] < 0.2 * one.data_stderr["offset_z"]


# --- refusals -----------------------------------------------------------------------------


def test_an_implausible_move_and_too_few_targets_are_refused(front):
    far = departed(front["rig"].cell, 3.0, 0.0, 0.0, 0.0)
    uv = project(far, front["cams"], front["X"])
    with pytest.raises(CellFitError, match=r"beyond the plausible 1 mm .* swapped"):
        fit_cell([(front["cams"], uv)], front["rig"].cell, max_offset=1.0)
    assert isinstance(CellFitError("x"), StereoConsistencyError)
    with pytest.raises(CellFitError, match="did not converge in 1 iterations"):
        fit_cell([(front["cams"], uv)], front["rig"].cell, max_iter=1)
    with pytest.raises(CellFitError, match="only 5 targets"):
        fit_cell([(front["cams"], uv[:, :5])], front["rig"].cell)
    with pytest.raises(ValueError, match="seating_tilt must be a positive number"):
        fit_cell([(front["cams"], uv)], front["rig"].cell, seating_tilt=0.0)
    with pytest.raises(ValueError, match="uv must have shape"):
        fit_cell([(front["cams"], uv[0])], front["rig"].cell)
    with pytest.raises(TypeError, match="RefractiveCell"):
        fit_cell([(front["cams"], uv)], None)


# --- the pipeline: rendered photos, the guard after the fit --------------------------------


def detections(uv, X, labels):
    """First-frame detections of pixels ``uv (n_cam, n, 2)`` labelled ``(row, col)``."""
    return [
        xr.Dataset(
            {
                "u": ("target", uv[k, :, 0]),
                "v": ("target", uv[k, :, 1]),
                "status": ("target", np.zeros(len(X), dtype=np.int8)),
            },
            coords={"row": ("target", labels[0]), "col": ("target", labels[1])},
        )
        for k in range(uv.shape[0])
    ]


def test_an_offset_toward_one_pair_is_stated_not_guessed(front):
    """0.4 mm toward the cameras with a water index 0.003 above the typed one: the fit
    holds the offset (refined, it would read the index error as 2 mm), the dots are
    off by what the held offset implies, and the run states that uncertainty."""
    actual = dataclasses.replace(departed(front["rig"].cell, 0.3, -0.4, 0.1, 0.1), n_water=1.333)
    uv = project(actual, front["cams"], front["X"])
    fit = fit_cell([(front["cams"], uv)], front["rig"].cell)
    assert fit.held == ("offset_z",)
    typed = triangulate(front["cams"], uv, front["rig"].cell).points
    refined = triangulate(front["cams"], uv, fit.cell).points
    rms = [float(np.sqrt(np.mean(np.sum((p - front["X"]) ** 2, -1)))) for p in (typed, refined)]
    # the index's own error (0.073 mm at full scale) and the held offset's remain ...
    assert rms[1] < rms[0]
    # ... within what the stated position error (0.16 mm for the 1 mm seating tolerance)
    # implies for the true offset, 0.4 of it
    assert 0.1 < fit.position_stderr < 0.3
    assert rms[1] < 0.4 * fit.position_stderr + 0.08


def test_the_guard_judges_the_rays_after_the_fit_at_full_scale(front):
    """1 mm sideways and 0.5 deg of tilt each way, projected at full scale with 0.02 px of
    noise: through the typed cell the rays miss several times what a 0.1 px calibration
    allows (the run used to stop); through the refined cell they meet."""
    rng = np.random.default_rng(1)
    actual = departed(front["rig"].cell, 1.0, 0.0, 0.5, 0.5)
    X = front["X"]
    uv = project(actual, front["cams"], X) + rng.normal(0, 0.02, (2, len(X), 2))
    names = list(front["rig"].cameras)
    labels = (np.arange(len(X)), np.zeros(len(X), dtype=np.int64))
    first = dict(zip(names, detections(uv, X, labels), strict=True))
    face = Face(name="front", cameras=front["rig"].cameras, cell=front["rig"].cell,
                rms_px=dict.fromkeys(names, 0.05))  # fmt: skip
    with pytest.raises(StereoConsistencyError, match="face_miss_ratio"):
        check_stereo(face, first)
    faces, fits = cellfit.refine_faces([face], {"front": uv})
    facts = check_stereo(faces[0], first)
    assert facts["median_ratio"] < 0.5
    err = fitted(fits["front"]) - truth_at(actual, fits["front"].reference_height)
    assert abs(err[0]) < 0.05 and np.all(np.abs(err[2:]) < 0.02)
    # the threshold is an option, and a guard without the fit stops as before
    assert check_stereo(face, first, limit=1e3)["median_ratio"] > 3


@pytest.fixture(scope="module")
def rendered():
    """The front face at 1/4 scale, two photos per camera, through a cell re-seated
    0.7 mm sideways and tilted -0.3/0.25 deg (the offset toward the cameras, which one
    pair cannot see, is tested on projected pixels)."""
    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    actual = departed(rig.cell, 0.7, 0.0, -0.3, 0.25)
    specimen = synthetic.Specimen()
    series = render.render_series(rig.with_cell(actual), specimen, None, [0.0, 1.0],
                                  rng=np.random.default_rng(11), noise=CameraNoise())  # fmt: skip
    return {"rig": rig, "actual": actual, "specimen": specimen, "series": series}


def test_the_pose_of_a_rendered_cell_and_its_report(rendered):
    """Through ``Test.measure`` with the true cameras and the typed cell. Errors on 5
    rendered departures (benchmarks/departures.py, true cameras): within 0.0025 mm and
    0.001 deg; the dots within 0.003 mm RMS, as through the right cell."""
    import cv2

    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker

    rig, series = rendered["rig"], rendered["series"]
    grid = TargetGrid(layout=rendered["specimen"].grid, row_colour="red", column_colour="green")
    face = Face(name="front", cameras=rig.cameras, cell=rig.cell)
    test = Test([face], grid=grid, tracker=HybridTracker(progress=False), dot_diameter=2.5)
    grey = {
        c: [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in series.frames[c]] for c in rig.cameras
    }
    first = {c: series.frames[c][0] for c in rig.cameras}
    m = test.measure(grey, first=first)
    cell = m.cell.isel(face=0)
    est = np.array([float(cell[f"cell_{p}"]) for p in PARAMETERS])
    err = est - truth_at(rendered["actual"], float(cell["cell_reference_height"]))
    assert abs(err[0]) < 0.01 and np.all(np.abs(err[2:]) < 0.005)
    assert float(cell["cell_offset_z"]) == 0.0 and float(cell["cell_offset_z_stderr"]) == 1.0
    assert int(cell["cell_fit_status"]) == STATUS["cell_fit"].fitted
    assert float(cell["miss_ratio"]) < 0.2 * float(cell["miss_ratio_nominal"])
    for name, var in m.cell.data_vars.items():
        assert {"units", "long_name"} <= set(var.attrs), name
    # the specimen's dots: as accurate as in a laboratory whose cell is where it was typed
    truth = series.truth.isel(time=0, face=0)
    rc = zip(truth["face_row"].values, truth["face_col"].values, strict=True)
    key = {(int(r), int(c)): i for i, (r, c) in enumerate(rc)}
    p = m.points.isel(time=0, face=0)
    idx = [key[(int(r), int(c))] for r, c in zip(p.row.values, p.col.values, strict=True)]
    xyz = np.stack([p[a].values for a in "xyz"], -1)
    true = np.stack([truth[a].values[idx] for a in "xyz"], -1)
    rms = float(np.sqrt(np.nanmean(np.sum((xyz - true) ** 2, -1))))
    assert rms < 0.01  # 0.19 mm through the typed cell
    # without the fit: the typed cell, and the report says so
    m0 = Test([face], grid=grid, tracker=HybridTracker(progress=False), dot_diameter=2.5,
              fit_cell=False).measure(grey, first=first)  # fmt: skip
    assert int(m0.cell["cell_fit_status"][0]) == STATUS["cell_fit"].not_fitted
    xyz0 = np.stack([m0.points.isel(time=0, face=0)[a].values for a in "xyz"], -1)
    assert float(np.sqrt(np.nanmean(np.sum((xyz0 - true) ** 2, -1)))) > 3 * rms


def test_the_cell_group_round_trips(rendered, tmp_path, front):
    uv = project(rendered["actual"], rendered["rig"].cameras.values(), front["X"])
    fit = fit_cell([(list(rendered["rig"].cameras.values()), uv)], rendered["rig"].cell)
    ds = cellfit.fits_dataset({"front": fit, "rear": None})
    pts = xr.Dataset({"x": (("time", "face", "target"), np.zeros((1, 2, 1)))})
    m = Measurement(points=pts, strains=xr.Dataset(), axial=xr.Dataset(), cell=ds)
    back = Measurement.open(m.to_netcdf(tmp_path / "r.nc")).cell
    xr.testing.assert_allclose(back, ds)
    assert back["cell_fit_status"].attrs["flag_meanings"] == "fitted not_fitted"
    assert np.isnan(float(back["cell_offset_x"].sel(face="rear")))
    assert fit.summary()["units"]["tilt_x"] == "degree"


def test_options_of_the_test_and_of_the_config(tmp_path):
    from stereotriax._schema import LOG
    from stereotriax.config import _log_table
    from stereotriax.targets import TargetGrid

    rig = rigmod.paper_rig(scale=0.125, faces=("front",))
    face = Face(name="front", cameras=rig.cameras, cell=rig.cell)
    grid = TargetGrid()
    for bad in (1.0, float("nan")):
        with pytest.raises(ValueError, match="face_miss_ratio must be a number above 1"):
            Test([face], grid=grid, face_miss_ratio=bad)
    with pytest.raises(TypeError, match="fit_cell must be True or False"):
        Test([face], grid=grid, fit_cell="yes")
    t = Test([face], grid=grid, face_miss_ratio=6.0, fit_cell=False)
    assert (t.face_miss_ratio, t.fit_cell) == (6.0, False)
    (tmp_path / "log.csv").write_text("t,p,T\n0,100,20\n")
    cols = {"time": "t", "cell_pressure": "p", "cell_temperature": "T"}

    def table(raw):  # the [log] table as run_config sees it: checked against its schema
        return _log_table(LOG.read(raw), tmp_path)

    spec = table({"path": "log.csv", "columns": cols, "expand_cell": True, "wall_modulus": 2800.0})
    assert spec["expand_cell"] and spec["wall_modulus"] == 2800.0 and spec["wall_poisson"] is None
    with pytest.raises(ConfigurationError, match=r"expand_cell = true needs \[log"):
        table({"path": "log.csv", "columns": {"time": "t"}, "expand_cell": True})


# --- the cell's state per frame -----------------------------------------------------------


def test_per_frame_cells_triangulate_like_one_cell_per_frame(front):
    """Warm water (20 -> 24 degC) and 0 -> 400 kPa: the vectorised triangulation agrees
    with a triangulation of each frame through its own cell within 1e-5 mm."""
    cell = front["rig"].cell
    T = np.array([20.0, 21.0, 22.5, 24.0])
    p = np.array([0.0, 100.0, 250.0, 400.0])
    states = cellfit.cell_states(cell, np.arange(4.0), temperature=T, pressure=p)
    assert_allclose(states["n_water"], media.water_index(T), rtol=0, atol=0)
    assert_allclose(states["outer_radius"], media.lame_radii(133.0, 115.0, p).outer)
    cells = [cellfit.state_at(cell, states, k) for k in range(4)]
    X = front["X"]
    uv = np.stack([project(c, front["cams"], X) for c in cells], 1)  # (2, 4, n, 2)
    tri = triangulate_states(front["cams"], uv, cell, states)
    exact = np.stack([triangulate(front["cams"], uv[:, k], cells[k]).points for k in range(4)])
    assert_allclose(tri.points, exact, rtol=0, atol=1e-5)
    assert_allclose(tri.points, np.broadcast_to(X, exact.shape), rtol=0, atol=1e-5)
    # through the typed cell the rigid dots move by up to 0.02 mm
    typed = triangulate(front["cams"], uv, cell).points
    assert np.abs(typed - X).max() > 0.01
    # NaN in the log keeps the typed value
    partial = states.copy(deep=True)
    partial["n_water"][1] = np.nan
    assert cellfit.state_at(cell, partial, 1).n_water == cell.n_water
    with pytest.raises(ValueError, match="states has 4 frames"):
        triangulate_states(front["cams"], uv[:, :3], cell, states)


def test_a_log_of_temperature_and_pressure_gives_the_states():
    log = xr.Dataset(
        {"cell_temperature": ("time", [20.0, 22.0]), "cell_pressure": ("time", [0.0, 400.0])},
        coords={"time": [0.0, 100.0]},
    )
    cell = RefractiveCell()
    st = cellfit.states_from_log([cell, None], log, [0.0, 50.0, 100.0], expand_cell=True,
                                 wall_modulus=3000.0, wall_poisson=0.37)  # fmt: skip
    assert_allclose(st["n_water"], media.water_index([20.0, 21.0, 22.0]))
    assert_allclose(st["inner_radius"], media.lame_radii(133.0, 115.0, [0, 200, 400]).inner)
    only_t = cellfit.states_from_log([cell], log, [0.0, 100.0])
    assert set(only_t) == {"n_water"}
    with pytest.raises(ConfigurationError, match="typed alike"):
        cellfit.states_from_log([cell, RefractiveCell(n_water=1.333)], log, [0.0])
