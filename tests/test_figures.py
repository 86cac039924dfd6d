"""Every figure the library draws stands in a paper: no text runs into other text, no
axis repeats a tick label, strain maps end at the grid's outline.

Each figure function (``plot``, the run report, the calibration report's residual
figure, the demo's ``demo.png``) is drawn here on synthetic results, the truth of the
synthetic laboratory plus measurement error (no images: fast), and checked with
:func:`stereotriax.plot.figure_problems`; tests/test_notebooks.py runs the same check on
every figure the notebooks show.
"""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import xarray as xr
from matplotlib.figure import Figure

from stereotriax import assess, plot, synthetic
from stereotriax._analysis import regression_strains
from stereotriax.rig import Measurement
from stereotriax.strain import StrainMesh
from stereotriax.synthetic.experiments import measured_points

N_REST = 4
EPS = np.concatenate([np.zeros(N_REST), np.geomspace(2e-5, 0.02, 12)])
TIMES = 600.0 * np.arange(EPS.size)
E_MPA = 120.0


@pytest.fixture(scope="module")
def measurement():
    """The front face of the paper's specimen (staggered grid, filter-paper strips) in
    undrained compression, measured with the paper's precision."""
    specimen = synthetic.Specimen.paper()
    ea = synthetic.TimeSeries(TIMES, EPS)
    deformation = synthetic.HomogeneousStrain(
        eps_a=ea, eps_r=synthetic.TimeSeries(TIMES, -EPS / 2)
    )
    truth = synthetic.ground_truth(specimen, deformation, TIMES, ["front"])
    points = measured_points(truth, rng=np.random.default_rng(4))
    strains = StrainMesh.from_grid(points, layout=specimen.grid).strains(points)
    log = xr.Dataset(
        {"deviator_stress": ("time", 1000.0 * E_MPA * EPS * (1 - EPS / 0.05))},
        coords={"time": TIMES},
    )
    m = Measurement(
        points=points,
        strains=strains,
        axial=regression_strains(points),
        precision=assess.precision(points.isel(time=slice(0, N_REST)), windows=(1,)),
    )
    return m.analyse(test_log=log, height=150.0, diameter=75.0)


def _clean(fig):
    problems = plot.figure_problems(fig)
    assert not problems, "\n".join(problems)


# --- the checker itself ---------------------------------------------------------------


def test_figure_problems_finds_overlaps_repeats_and_cut_off_text():
    fig = Figure(figsize=(4, 3), layout="constrained")
    a, b = fig.subplots(1, 2)
    a.set_title("a title long enough to run into the next one")
    b.set_title("and the next one, just as long as that")
    problems = plot.figure_problems(fig)
    assert any("overlapping text" in p and "title" in p for p in problems), problems
    fig = Figure(figsize=(4, 3), layout="constrained")
    ax = fig.subplots()
    ax.plot([0, 1], [-8.461, -8.459])
    ax.set_yticks([-8.461, -8.46, -8.459], labels=["-8.46"] * 3)
    assert plot.figure_problems(fig) == [
        "repeated tick labels on the y axis of axes 0: '-8.46' x 3"
    ]
    fig = Figure(figsize=(3, 2))  # no layout: the x tick labels fall off the bottom
    fig.subplots().set_xlabel("strain (%)")
    assert any("outside the figure" in p for p in plot.figure_problems(fig))
    assert not plot.figure_problems(fig, outside=False)
    fig = Figure(figsize=(4, 3), layout="constrained")
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set(title="clean", xlabel="x", ylabel="y")
    assert plot.figure_problems(fig) == []


# --- plot -----------------------------------------------------------------------------


def test_strain_maps_of_every_component(measurement):
    fig = Figure(figsize=(13, 4.5), layout="constrained")
    for ax, var in zip(fig.subplots(1, 3), ("eps_a", "eps_r", "eps_theta"), strict=True):
        plot.strain_map(measurement.strains, var, face="front", ax=ax, radius=37.5)
    _clean(fig)


def test_strain_map_scale_close_to_one_value_has_distinct_labels(measurement):
    # the "15 15 15 15": limits that round to one value at three digits
    fig = Figure(figsize=(4.5, 4), layout="constrained")
    ax = fig.subplots()
    plot.strain_map(measurement.strains, face="front", ax=ax, radius=37.5, vmin=14.97, vmax=15.03)
    _clean(fig)
    bar = fig.axes[-1]
    labels = [t.get_text() for t in bar.get_yticklabels()]
    assert labels == ["14.98", "15.00", "15.02"]
    fig = Figure(figsize=(4.5, 4), layout="constrained")
    noise = 2e-5
    plot.strain_map(
        measurement.strains, face="front", time=0, ax=fig.subplots(), centre="mean", noise=noise
    )
    _clean(fig)


def _filled(ax, x, y):
    """Whether the points ``(x, y)`` lie in the filled contours of ``ax``."""
    contours = ax.collections[0]
    paths = contours.get_paths()
    pts = np.stack([x, y], axis=-1)
    return np.any([p.contains_points(pts) for p in paths if len(p.vertices)], axis=0)


def _uniform_strains(grid):
    """The front face's elements under 1 % axial strain, measured, without strips."""
    specimen = synthetic.Specimen(grid=grid, strip_angles=())
    deformation = synthetic.HomogeneousStrain(eps_a=synthetic.TimeSeries([0.0, 1.0], [0, 0.01]))
    truth = synthetic.ground_truth(specimen, deformation, [0.0, 1.0], ["front"])
    points = measured_points(truth, rng=np.random.default_rng(1))
    mesh = StrainMesh.from_grid(points, layout=grid, n_columns=specimen.n_columns)
    return mesh.strains(points)


def test_strain_map_ends_at_the_grids_straight_outline_and_fits_the_axes():
    # a staggered grid without strips: the element centres' hull is a saw tooth (odd rows
    # sit half a column further right); the quads' union has straight sides
    strains = _uniform_strains("staggered")
    fig = Figure(figsize=(4.5, 5), layout="constrained")
    ax = plot.strain_map(strains, face="front", ax=fig.subplots(), radius=37.5)
    _clean(fig)
    x, y = ax.lines[0].get_data()  # the element centres
    lo, hi = ax.get_xlim()
    pitch = np.min(np.diff(np.unique(np.round(x, 6))))  # half a column (staggered)
    heights = np.linspace(y.min(), y.max(), 60)
    for edge, inward in ((lo, 1), (hi, -1)):
        # half an element beyond the outermost centres, the outline: a straight side,
        # filled at every height just inside it, and the axes end there
        inner = edge + inward * 0.05 * pitch
        assert _filled(ax, np.full(heights.size, inner), heights).all(), edge
    span = np.ptp(x)
    assert np.ptp([lo, hi]) == pytest.approx(span + 2 * pitch, rel=0.02)
    # in a square grid a missing element is a hole of its quad's size in the map
    strains = _uniform_strains("square")
    ax = plot.strain_map(strains, face="front", ax=Figure().subplots(), radius=37.5)
    x, y = ax.lines[0].get_data()
    k = np.argmin(np.hypot(x - np.median(x), y - np.median(y)))
    assert _filled(ax, x[k : k + 1], y[k : k + 1]).all()
    at = np.flatnonzero(np.isfinite(strains["eps_a"].isel(time=-1, face=0).values))[k]
    holed = strains.where(xr.DataArray(np.arange(strains.sizes["element"]) != at, dims="element"))
    ax = plot.strain_map(holed, face="front", ax=Figure().subplots(), radius=37.5)
    near = np.stack([x[k] + 0.3 * pitch * np.array([-1, 1, 0, 0]), y[k] + np.array([0, 0, -1, 1])])
    assert not _filled(ax, *near).any()


def test_profile_stress_strain_and_degradation_figures(measurement):
    fig = Figure(figsize=(12, 4), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    dy = measurement.points["y"] - measurement.points["y"].isel(time=0)
    plot.displacement_profile(dy.sel(face="front"), times=[4, 8, 15], ax=a)
    st = measurement.stiffness
    plot.stress_strain(st["eps_a"].sel(source="local_whole"), st["q"], ax=b, label="local")
    e = st["eps_a"].sel(source="local_whole").values
    plot.degradation_curve(
        e, st["E_sec"].sel(source="local_whole").values, ax=c, label="images",
        truth=(EPS[N_REST:], E_MPA * (1 - EPS[N_REST:] / 0.05)),
    )  # fmt: skip
    _clean(fig)


# --- the reports and the demo -----------------------------------------------------------


def test_run_report_figures(measurement):
    from stereotriax.report import report_figures

    figures = report_figures(measurement, radius=37.5)
    assert set(figures) == {
        "strain_map_front",
        "axial_strain",
        "q_strain",
        "stiffness",
        "precision",
    }
    for name, fig in figures.items():
        problems = plot.figure_problems(fig)
        assert not problems, (name, problems)


def test_uncertainty_map_beside_the_strain_map(measurement):
    """A run with its uncertainty: the map of each component's random error, clean."""
    import dataclasses

    from stereotriax.report import report_figures

    s = measurement.strains
    sd = {f"{v}_random_error": (s[v].dims, 1e-5 + 0.1 * np.abs(s[v].values - s[v].mean().values))
          for v in ("eps_a", "eps_r", "eps_theta")}  # fmt: skip
    m = dataclasses.replace(measurement, strains=s.assign(sd))
    for v in ("eps_a", "eps_r", "eps_theta"):  # the attributes the vocabulary gives them
        long_name = f"random standard uncertainty of {s[v].attrs['long_name']}"
        m.strains[f"{v}_random_error"].attrs.update(units="1", long_name=long_name)
    fig = report_figures(m, radius=37.5)["strain_uncertainty_front"]
    problems = plot.figure_problems(fig)
    assert not problems, problems


def test_calibration_residual_figure(rng):
    from stereotriax.calibrate import SheetCalibration, residual_figure
    from stereotriax.camera import PinholeCamera

    # a sheet wrapped on the cell (radius 133 mm), seen by a camera 262.5 mm off
    size = (912, 1216)
    cam = PinholeCamera.look_at(eye=[0, 75, -400], target=[0, 75, 0], f_px=930, size=size)
    th, y = np.meshgrid(np.radians(np.linspace(-40, 40, 17)), np.linspace(10, 140, 14))
    xyz = np.stack([133 * np.sin(th), y, -133 * np.cos(th)], axis=-1).reshape(-1, 3)
    uv = cam.project(xyz) + 0.2 * rng.standard_normal((xyz.shape[0], 2))
    fit, report = PinholeCamera.from_dlt(uv, xyz, size=size).refine(uv, xyz)
    res = fit.project(xyz) - uv
    n = xyz.shape[0]
    points = xr.Dataset(
        {
            "u": ("point", uv[:, 0]),
            "v": ("point", uv[:, 1]),
            "du": ("point", res[:, 0]),
            "dv": ("point", res[:, 1]),
            "error": ("point", np.hypot(res[:, 0], res[:, 1])),
            "x": ("point", xyz[:, 0]),
            "y": ("point", xyz[:, 1]),
            "z": ("point", xyz[:, 2]),
            "used": ("point", np.ones(n, dtype=bool)),
        },
        coords={
            "photo": ("point", np.zeros(n, int)),
            "row": ("point", np.arange(n) // 17),
            "col": ("point", np.arange(n) % 17),
        },
        attrs={"width": size[0], "height": size[1]},
    )
    r = SheetCalibration(
        name="front_left", camera=fit, report=report, points=points, photos=("s.jpg",)
    )
    _clean(residual_figure(r))


def test_demo_figure(measurement):
    from stereotriax.demo import demo_figure

    st = measurement.stiffness
    curve = xr.Dataset(
        {
            "eps_a": st["eps_a"].sel(source="local_whole"),
            "E_sec": st["E_sec"].sel(source="local_whole"),
        }
    )
    fig = demo_figure(
        measurement.strains, curve, noise=3e-5, minutes=150.0,
        secant=lambda e: E_MPA * (1 - e / 0.05), max_strain=0.02,
    )  # fmt: skip
    _clean(fig)
