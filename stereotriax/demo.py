"""The built-in demonstration and tutorial: a synthetic test, measured as a user would.

:func:`run_demo` first writes a project folder that looks like a real test's
(:func:`make_project`):

``sheet/``
    The calibration sheet (``sheet.pdf``, ``sheet.svg``, ``sheet.csv``), as
    ``stereotriax sheet`` writes it.
``calibration/<camera>/``
    One photo of that sheet wrapped on the cell, per camera (rendered in air: the
    sheet is outside the cell).
``photos/<camera>/``
    The test photographs, JPEG with EXIF times: the specimen at rest, then undrained
    monotonic loading, seen through the water-filled cell by the front stereo pair.
``log.csv``
    The loading frame's test log (``datetime, load_kN, cell_kPa, pore_kPa,
    ext_disp_mm, dV_mm3``).
``calibrate.toml``, ``test.toml``
    The configurations of ``stereotriax calibrate`` and ``stereotriax run``, with the
    nominal cell a user would type.

It then measures the project through the very code paths of those commands
(:func:`stereotriax.config.calibrate_config`, :func:`stereotriax.config.run_config`,
which goes to the stiffness with the test log) and reads the strain and stiffness
from the results file. No true camera, true cell or other truth enters the
measurement; the synthetic truth only scores the summary (calibration error of each
camera centre, axial strain error, stiffness error, precision against the better of the
two references of :func:`stereotriax.assess.precision`, saying which), written to
``summary.json`` with the list of every file the demo wrote. ``demo.png`` shows the
last frame's axial strain on the unrolled front face, its colour scale centred on the
face mean with the element noise measured on the rest frames, and the stiffness.

The project writers are reusable for any synthetic stage and rig:
:func:`write_calibration` (the sheet, its photos per face and ``calibrate*.toml``),
:func:`write_test` (photos, log and ``test.toml``) and :func:`measure_project` (what
``stereotriax calibrate`` and ``stereotriax run`` do on the folder). They photograph
an actual laboratory (:class:`~stereotriax.synthetic.laboratory.Laboratory`,
``DemoSettings(laboratory="typical")``, ``stereotriax demo --laboratory typical``)
and write the nominal one. The default is the typical laboratory, which departs from
its configuration as real ones do (``Laboratory.typical()``); ``laboratory="ideal"``
is the one exactly as its configuration says.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax import io

__all__ = [
    "DemoSettings",
    "demo_figure",
    "make_project",
    "measure_project",
    "run_demo",
    "specimen_and_log_sections",
    "write_calibration",
    "write_test",
    "written_files",
]

log = logging.getLogger(__name__)

#: The test log's column names (our name -> the CSV's), as a loading frame might write.
LOG_COLUMNS = {
    "time": "datetime",
    "axial_load": "load_kN",
    "cell_pressure": "cell_kPa",
    "pore_pressure": "pore_kPa",
    "ram_displacement": "ext_disp_mm",
    "volume_change": "dV_mm3",
}

#: What a user types for the cell (the paper's acrylic cell, nominal values).
NOMINAL_CELL = {"outer_radius": 133.0, "inner_radius": 115.0}
#: What a user measures of the specimen with calipers (mm).
NOMINAL_SPECIMEN = {"height": 150.0, "diameter": 75.0}

#: Whether test.toml holds [specimen] and [log] (:func:`specimen_and_log_sections`), so
#: that ``stereotriax run`` goes to the stiffness by itself.
WRITE_SPECIMEN_AND_LOG = True


@dataclass(frozen=True, kw_only=True)
class DemoSettings:
    """Size of the demo. The default runs in about two minutes on two cores.

    Parameters
    ----------
    scale : float
        Image resolution relative to the paper's cameras (0.25: 912 x 1216 px).
    n_stationary : int
        Photos of the specimen at rest before loading (precision).
    stationary_interval : float
        Seconds between them.
    monotonic_max : float
        Largest axial strain of the loading (fraction).
    monotonic_intervals : tuple of (strain, seconds)
        Photo interval up to each strain.
    seed : int
        Seed of every random draw (noise of the photos; the log's noise from a
        stream of its own).
    laboratory : {"ideal", "typical"} or Laboratory
        The actual laboratory photographed
        (:class:`~stereotriax.synthetic.laboratory.Laboratory`); the configuration
        files hold the nominal one either way. Default "typical": departing from
        its configuration as real ones do; "ideal": exactly as it says.
    distortion : {"none", "k1", "k1k2", "k1k2p1p2", "brown"} or None
        The lens distortion model the user types in ``calibrate.toml``; None:
        "k1k2p1p2" when the laboratory's lenses distort (what ``stereotriax calibrate``
        tells a user to type), else "none".
    """

    scale: float = 0.25
    n_stationary: int = 6
    stationary_interval: float = 10.0
    monotonic_max: float = 0.02
    monotonic_intervals: tuple = ((0.002, 120.0), (0.02, 900.0))
    seed: int = 2026
    laboratory: object = "typical"
    distortion: str | None = None

    def __post_init__(self):
        from stereotriax._validation import check_choice
        from stereotriax.camera import DISTORTION_MODELS
        from stereotriax.synthetic.laboratory import Laboratory

        lab = Laboratory.named(self.laboratory)
        object.__setattr__(self, "laboratory", lab)
        if self.distortion is None:
            object.__setattr__(self, "distortion", "k1k2p1p2" if lab.distorts else "none")
        check_choice("distortion", self.distortion, DISTORTION_MODELS)

    @classmethod
    def quick(cls, **changes) -> DemoSettings:
        """A smaller demo for tests: fewer frames, same resolution (``changes`` on top)."""
        opts = {
            "n_stationary": 3,
            "monotonic_max": 0.004,
            "monotonic_intervals": ((0.002, 400.0), (0.004, 1200.0)),
        }
        return cls(**{**opts, **changes})


# --- the delayed loading: rest frames first ---------------------------------------------


def _delayed(deformation, delay: float):
    """``deformation`` started ``delay`` seconds late (at rest before)."""
    from stereotriax.synthetic.deform import Deformation

    @dataclass(frozen=True, kw_only=True)
    class Delayed(Deformation):
        inner: Deformation
        delay: float

        def _apply(self, xyz, t):
            return self.inner._apply(xyz, max(float(t) - self.delay, 0.0))

        def _invert(self, xyz, t):
            return self.inner._invert(xyz, max(float(t) - self.delay, 0.0))

        def strain(self, Y, t=0.0):
            return self.inner.strain(Y, max(float(t) - self.delay, 0.0))

    return Delayed(inner=deformation, delay=float(delay))


# --- the project folder -------------------------------------------------------------


def _calibrate_toml(
    sheet, cameras=("front_left", "front_right"), sfx: str = "", distortion: str = "none"
) -> str:
    blocks = "".join(
        f'\n[[calibration.cameras]]\nname = "{n}"\nphotos = ["calibration{sfx}/{n}"]'
        + ("   # files, folders or glob patterns\n" if i == 0 else "\n")
        for i, n in enumerate(cameras)
    )
    return f"""# stereotriax calibrate calibrate.toml
# Calibrates each camera from its photo(s) of the calibration sheet wrapped on the cell
# and writes cameras{sfx}.json (read by test.toml) and the report folder
# calibration-report{sfx}/.

[calibration]
output = "cameras{sfx}.json"          # the cameras file `stereotriax run` reads
report = "calibration-report{sfx}"    # RMS, worst residuals, residual figures, camera centres
cell_outer_radius = {sheet.outer_radius:g}          # mm: every camera must stand outside the cell
rms_threshold = 0.3              # px: refuse a camera whose reprojection RMS is larger
distortion = "{distortion}"{" " * (18 - len(distortion))}# "none", "k1k2", "k1k2p1p2", ...
perspective_correction = true    # dots' image centroids corrected for perspective

[calibration.sheet]
csv = "sheet{sfx}/sheet.csv"          # written by `stereotriax sheet` with the printed sheet
fit = "radius"                   # the cell's radius is a catalogue value: fit the wrap radius
# scale = 1.0                    # the print's scale: its scale bar measured over printed
{blocks}"""


def specimen_and_log_sections(*, water_column: bool = False, expand_cell: bool = False) -> str:
    """The ``[specimen]`` and ``[log]`` tables of the demo's ``test.toml``.

    Written into ``test.toml`` when :data:`WRITE_SPECIMEN_AND_LOG` is on: with them
    ``stereotriax run`` goes to the global strains and the stiffness by itself.
    ``water_column``: the log has the cell water's temperature (``water_C``), mapped to
    ``cell_temperature`` (the water's index per photo); ``expand_cell``: the wall's
    radii per photo from the logged cell pressure (acrylic's modulus, Lame).
    """
    columns = {**LOG_COLUMNS, **({"cell_temperature": "water_C"} if water_column else {})}
    cols = "\n".join(f'{k} = "{v}"' for k, v in columns.items())
    expand = (
        "expand_cell = true              # the wall's radii at each photo's cell pressure\n"
        if expand_cell else ""
    )  # fmt: skip
    return f"""
[specimen]
height = {NOMINAL_SPECIMEN["height"]:g}          # H0, mm (initial height)
diameter = {NOMINAL_SPECIMEN["diameter"]:g}         # D0, mm (initial diameter)
dot_diameter = 2.5             # mm, the membrane's printed dots

[log]                          # the loading frame's test log
path = "log.csv"
time_offset = 0.0              # s added to the log's clock to put it on the photos'
{expand}[log.columns]                  # our name -> the CSV's column
{cols}
"""


def _face_tables(faces, R, r) -> str:
    text = ""
    for face, cams in faces.items():
        sfx = "" if len(faces) == 1 else f"-{face}"
        text += f"""
[[faces]]
name = "{face}"
calibration = "cameras{sfx}.json"
# the nominal cell (acrylic 1.49, water 1.33 by default)
cell = {{ outer_radius = {R:g}, inner_radius = {r:g} }}
"""
        for c in cams:
            text += f"""
[[faces.cameras]]
name = "{c}"
images = "photos/{c}"
"""
    return text


def _test_toml(
    n_stationary: int, *, faces=None, layout: str = "square", specimen_and_log: bool | None = None,
    water_column: bool = False, expand_cell: bool = False,
) -> str:  # fmt: skip
    R, r = NOMINAL_CELL["outer_radius"], NOMINAL_CELL["inner_radius"]
    faces = faces or {"front": ("front_left", "front_right")}
    stationary = (
        f"stationary = [0, {n_stationary}]        # photos at rest before loading: precision"
    )
    if not n_stationary:
        stationary = "# no photos at rest before loading: no precision"
    text = f"""# stereotriax run test.toml
# Measures the test photographs with the cameras calibrated by calibrate.toml.

[output]
path = "results.nc"

[grid]                        # the dots on the membrane
layout = "{layout}"
row_colour = "red"
column_colour = "green"

[tracker]
method = "icgn"               # inverse compositional Gauss-Newton correlation
order = 5                     # quintic B-splines: half the sub-pixel bias of cubic

[test]
{stationary}
chunk = 25
uncertainty = true            # every point, strain and modulus with its standard uncertainty
"""
    text += _face_tables(faces, R, r)
    if WRITE_SPECIMEN_AND_LOG if specimen_and_log is None else specimen_and_log:
        text += specimen_and_log_sections(water_column=water_column, expand_cell=expand_cell)
    return text


# The loading frame logs every LOG_INTERVAL s for the whole test, from LOG_MARGIN s
# before the first photo to as long after the last, as well as at each photo: photos
# whose camera clock is a few seconds off (the typical laboratory's) still lie inside
# the log and in no gap of it.
LOG_INTERVAL = 60.0
LOG_MARGIN = 60.0


def log_times(times: np.ndarray) -> np.ndarray:
    """The log's times (s) for photos at ``times``.

    Every ``LOG_INTERVAL`` s from ``LOG_MARGIN`` s before the first photo to as long
    after the last, and each photo's time.
    """
    times = np.asarray(times, float)
    grid = np.arange(times[0] - LOG_MARGIN, times[-1] + LOG_MARGIN + 1e-9, LOG_INTERVAL)
    return np.union1d(grid, times)


def _write_log(path: Path, stage, times: np.ndarray, delay: float, start, water_c=None) -> None:
    """The test log at ``times`` (:func:`log_times`).

    At rest before ``delay``, then the stage's, held after its end.

    ``water_c`` (n,): the cell water's temperature (degC) as logged at ``times``, a
    column ``water_C`` of its own.
    """
    lg = stage.log
    t_stage = np.clip(times - delay, 0.0, None)
    stamps = np.datetime64(start, "ms") + np.round(times * 1000).astype("timedelta64[ms]")
    cols = {
        "axial_load": "{:.6f}",
        "cell_pressure": "{:.3f}",
        "pore_pressure": "{:.3f}",
        "ram_displacement": "{:.6f}",
        "volume_change": "{:.3f}",
    }
    values = {k: np.interp(t_stage, stage.times, lg[k].values) for k in cols}
    names = [LOG_COLUMNS[k] for k in ("time", *cols)]
    if water_c is not None:
        cols["water_temperature"] = "{:.2f}"
        values["water_temperature"] = np.asarray(water_c, float)
        names.append("water_C")
    lines = [",".join(names)]
    for i, s in enumerate(stamps):
        row = [str(s).replace("T", " ")] + [fmt.format(values[k][i]) for k, fmt in cols.items()]
        lines.append(",".join(row))
    path.write_text("\n".join(lines) + "\n")


@dataclass(frozen=True, eq=False)
class _Truth:
    """What the synthetic laboratory knows; used only to score the summary."""

    rig: object
    stage: object
    law: object
    times: np.ndarray
    delay: float
    eps_a: np.ndarray  # true global axial strain at every photo
    laboratory: object = None  # the actual laboratory (None: the rig as it is)
    specimen: object = None


def _face_files(rig) -> dict[str, str]:
    """Suffix of each face's calibration files: none for one face, ``-<face>`` for more."""
    names = [f.name for f in rig.faces]
    return {n: ("" if len(names) == 1 else f"-{n}") for n in names}


def write_calibration(
    out_dir,
    rig,
    *,
    rng: np.random.Generator,
    noise=None,
    laboratory=None,
    distortion: str = "none",
) -> list[Path]:
    """Write the calibration sheet, its photos and ``calibrate.toml`` for each face of a rig.

    The sheet is :class:`~stereotriax.sheet.CalibrationSheet` for the nominal cell,
    wrapped on the cell facing the face (reference column at the mean direction of
    the face's cameras) and photographed by the face's cameras (rendered in air). One
    face: ``sheet/``, ``calibration/<camera>/``, ``calibrate.toml`` (writing
    ``cameras.json``); several: the same names suffixed ``-<face>``, as a user who
    wraps the sheet on each face in turn would keep them.

    Parameters
    ----------
    out_dir
        The project folder.
    rig
        The nominal cameras and cell (:func:`stereotriax.synthetic.rig.paper_rig`).
    rng, noise
        Random generator and camera noise of the photos (None: the laboratory's).
    laboratory : Laboratory, optional
        The actual laboratory photographed (lenses, the sheet on the actual outer
        radius); the sheet's CSV and ``calibrate.toml`` hold the nominal one.
    distortion : str
        The distortion model ``calibrate.toml`` asks for (what the user types).

    Returns
    -------
    list of pathlib.Path
        The ``calibrate*.toml`` files written, one per face.
    """
    from stereotriax.sheet import CalibrationSheet
    from stereotriax.synthetic.render import _sub_rig, render_calibration
    from stereotriax.synthetic.rig import calibration_sheet

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for face, sfx in _face_files(rig).items():
        cams = rig.face(face).camera_names
        c = np.mean([rig.cameras[n].center for n in cams], axis=0)
        sheet = CalibrationSheet(
            outer_radius=NOMINAL_CELL["outer_radius"], reference_angle=math.atan2(c[0], c[2])
        )
        sheet.write(out / f"sheet{sfx}")
        render_calibration(
            _sub_rig(rig, cams),
            calibration_sheet(sheet=sheet),
            rng=rng,
            noise=noise,
            out_dir=out / f"calibration{sfx}",
            laboratory=laboratory,
        )
        written.append(out / f"calibrate{sfx}.toml")
        written[-1].write_text(_calibrate_toml(sheet, cams, sfx, distortion))
    return written


def write_test(
    out_dir,
    rig,
    specimen,
    stage,
    times,
    *,
    rng: np.random.Generator,
    noise=None,
    delay: float = 0.0,
    n_stationary: int = 0,
    layout: str = "square",
    laboratory=None,
    log_rng: np.random.Generator | None = None,
) -> Path:
    """Write a test's ``photos/<camera>/``, ``log.csv`` and ``test.toml``.

    Parameters
    ----------
    out_dir
        The project folder.
    rig, specimen
        The synthetic cameras and cell, and specimen; every face of ``rig`` becomes a
        ``[[faces]]`` table of ``test.toml`` (with the nominal cell).
    stage
        A synthetic stage (:mod:`stereotriax.synthetic.stages`): its deformation is
        photographed, its log is written at the photo times.
    times : array_like
        Photo times (s). The stage starts ``delay`` seconds after ``times == 0``; the
        specimen is at rest before.
    rng, noise
        Random generator and camera noise of the photos.
    n_stationary
        The first photos, at rest, that ``test.toml`` names ``stationary`` (0: none).
    layout
        The membrane's dot grid, ``"square"`` or ``"staggered"``.
    laboratory : Laboratory, optional
        The actual laboratory photographed (:func:`render_series` with the stage's
        true cell pressure at each photo); ``test.toml`` holds the nominal one. With
        a water temperature, ``log.csv`` has a column ``water_C`` (the logged
        temperature, with the laboratory's thermometer noise from ``log_rng``).
    log_rng : numpy.random.Generator, optional
        The log's own random stream (the thermometer's noise).

    Returns
    -------
    pathlib.Path
        The ``test.toml`` written.
    """
    from stereotriax.synthetic.render import DEFAULT_START, render_series

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    times = np.asarray(times, float)
    deformation = _delayed(stage.deformation, delay) if delay else stage.deformation
    pressure = None
    if laboratory is not None:
        source = stage.truth if "cell_pressure" in stage.truth else stage.log
        t_stage = np.clip(times - delay, 0.0, None)
        pressure = np.interp(t_stage, stage.times, source["cell_pressure"].values)
    render_series(
        rig,
        specimen,
        deformation,
        times,
        rng=rng,
        noise=noise,
        out_dir=out / "photos",
        start=DEFAULT_START,
        laboratory=laboratory,
        cell_pressure=pressure,
    )
    t_log = log_times(times)
    water = None if laboratory is None else laboratory.water_temperature_at(t_log)
    if water is not None and laboratory.thermometer_noise:
        if log_rng is None:
            raise ValueError("a laboratory with thermometer_noise needs log_rng")
        water = water + log_rng.normal(0.0, laboratory.thermometer_noise, water.shape)
    _write_log(out / "log.csv", stage, t_log, delay, DEFAULT_START, water)
    faces = {f.name: f.camera_names for f in rig.faces}
    # what the lab's user types: the thermometer's column, and the wall's expansion when
    # the cell is not rigid (every real one: the ideal laboratory's is)
    flex = laboratory is not None and laboratory.wall_modulus is not None
    text = _test_toml(
        n_stationary, faces=faces, layout=layout, water_column=water is not None,
        expand_cell=flex,
    )  # fmt: skip
    (out / "test.toml").write_text(text)
    return out / "test.toml"


def make_project(out_dir, *, settings: DemoSettings | None = None):
    """Write the demo's project folder (see the module docstring).

    Returns
    -------
    _Truth
        The synthetic truth (cameras, stage, law), for scoring only.
    """
    from stereotriax import synthetic
    from stereotriax.synthetic.rig import paper_rig

    s = settings or DemoSettings()
    lab = s.laboratory
    rng = np.random.default_rng(s.seed)
    log_rng = np.random.default_rng([s.seed, 21])  # the log's own stream
    rig = paper_rig(scale=s.scale, faces=("front",))
    noise = lab.camera_noise
    write_calibration(out_dir, rig, rng=rng, noise=noise, laboratory=lab, distortion=s.distortion)
    specimen = synthetic.Specimen()
    law = synthetic.ModifiedHyperbola.kasaoka()
    stage = synthetic.monotonic_undrained(
        law,
        eps_max=s.monotonic_max,
        intervals=s.monotonic_intervals,
        height=specimen.height,
        radius=specimen.radius,
        apparatus=lab.apparatus,
        rng=log_rng if lab.log_noise else None,
    )
    delay = s.n_stationary * s.stationary_interval
    times = np.concatenate(
        [np.arange(s.n_stationary) * s.stationary_interval, delay + stage.times]
    )
    write_test(
        out_dir,
        rig,
        specimen,
        stage,
        times,
        rng=rng,
        noise=noise,
        delay=delay,
        n_stationary=s.n_stationary,
        laboratory=lab,
        log_rng=log_rng,
    )
    eps_true = np.interp(np.clip(times - delay, 0, None), stage.times, stage.truth["eps_a"].values)
    return _Truth(
        rig=lab.actual_rig(rig),
        stage=stage,
        law=law,
        times=times,
        delay=delay,
        eps_a=eps_true,
        laboratory=lab,
        specimen=specimen,
    )


def measure_project(out_dir) -> tuple[dict, Path]:
    """Calibrate and measure a project folder as ``stereotriax calibrate`` and ``run`` do.

    Returns
    -------
    calibration : dict
        Per ``calibrate*.toml`` (by stem), what
        :func:`stereotriax.config.calibrate_config` returned (``cameras``: the cameras
        file, ...).
    results : pathlib.Path
        The results file :func:`stereotriax.config.run_config` wrote.
    """
    from stereotriax.config import calibrate_config, run_config

    out = Path(out_dir)
    cal = {}
    for path in sorted(out.glob("calibrate*.toml")):
        cal[path.stem] = calibrate_config(path)
    return cal, run_config(out / "test.toml", progress=False)


def written_files(out_dir) -> list[str]:
    """Every file under the project folder, relative to it, sorted (POSIX paths)."""
    out = Path(out_dir)
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())


# --- measuring it as a user would ---------------------------------------------------


def results_curve(results) -> tuple[xr.Dataset, object]:
    """The image strain and stiffness that ``stereotriax run`` wrote, from its results file.

    Returns
    -------
    curve : xarray.Dataset
        Over ``time``: ``eps_a`` (1, regression axial strain over ``H0``, face
        averaged), ``q`` (kPa, from the test log), ``E_sec`` (MPa, local, whole
        height); from :attr:`Measurement.stiffness`.
    measurement : Measurement
        The results file, opened.
    """
    from stereotriax.rig import Measurement

    m = Measurement.open(results)
    if m.stiffness is None or "q" not in m.stiffness:
        raise ValueError(
            f"{str(results)!r} has no stiffness: the run needs [specimen] and [log] with an "
            "axial load (see docs/measuring.md)"
        )
    st = m.stiffness
    curve = xr.Dataset(
        {
            "eps_a": m.average["eps_a_regression"].sel(domain="whole").drop_vars("domain"),
            "q": st["q"],
            "E_sec": st["E_sec"].sel(source="local_whole").drop_vars("source"),
        }
    )
    return curve, m


def _cell_difference(rig_cell) -> list[str]:
    """Where the rendered cell differs from the nominal one in test.toml."""
    from stereotriax.refraction import RefractiveCell

    nominal = RefractiveCell(**NOMINAL_CELL)
    out = []
    for f in dataclasses.fields(RefractiveCell):
        a, b = getattr(rig_cell, f.name), getattr(nominal, f.name)
        if not np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=0, atol=1e-12):
            out.append(f"{f.name}: rendered {a}, nominal {b}")
    return out


def _first_test_cell(truth):
    """The actual cell of the first test photo (for the summary)."""
    p0 = float(truth.stage.truth["cell_pressure"].values[0])
    return truth.laboratory.test_cell(truth.rig.cell, 0.0, p0)


def _cell_fit(cell) -> dict:
    """The refined pose of each face's cell (the results' ``cell`` group), for the summary."""
    from stereotriax.cellfit import PARAMETERS

    out = {}
    for face in cell["face"].values:
        c = cell.sel(face=face)
        out[str(face)] = {
            "fitted": int(c["cell_fit_status"]) == 0,
            **{p: {"value": float(c[f"cell_{p}"]), "stderr": float(c[f"cell_{p}_stderr"]),
                   "held": bool(c[f"cell_{p}_held"])} for p in PARAMETERS},
            "position_stderr_mm": float(c["cell_position_stderr"]),
            "miss_ratio_nominal": float(c["miss_ratio_nominal"]),
            "miss_ratio": float(c["miss_ratio"]),
        }  # fmt: skip
    return out


def specimen_errors(m, truth) -> dict:
    """The measured 3D points and circumferential strain against the synthetic truth.

    Every measured target is paired with its dot on the membrane by its grid label
    (row, column), so a mis-numbered target counts as the error it is.

    Parameters
    ----------
    m : Measurement
        The run's results (:func:`results_curve`).
    truth : _Truth
        What :func:`make_project` rendered.

    Returns
    -------
    dict
        ``points_rms_mm``: RMS of the 3D distance from each measured target to its
        true dot over all frames; ``points_rms_first_mm``: the same in the first
        photo; ``eps_theta_max_abs_error``: the largest error of the face-averaged
        circumferential strain over the frames (1); ``targets_scored``.
    """
    from stereotriax.synthetic import ground_truth

    faces = tuple(str(f) for f in m.points.face.values)
    deformation = _delayed(truth.stage.deformation, truth.delay)
    gt = ground_truth(truth.specimen, deformation, truth.times, faces)
    sq = []
    for k, face in enumerate(faces):
        vis = gt["visible"].values[k]
        labels = zip(gt.face_row.values[k], gt.face_col.values[k], strict=True)
        key = {(int(r), int(c)): i for i, (r, c) in enumerate(labels) if vis[i]}
        p = m.points.sel(face=face)
        idx = np.array([key.get((int(r), int(c)), -1)
                        for r, c in zip(p.row.values, p.col.values, strict=True)])  # fmt: skip
        keep = idx >= 0
        meas = np.stack([p[a].values[:, keep] for a in "xyz"], -1)
        true = np.stack([gt[a].values[:, k, idx[keep]] for a in "xyz"], -1)
        sq.append(np.sum((meas - true) ** 2, axis=-1))
    sq = np.concatenate(sq, axis=1)
    t_stage = np.clip(truth.times - truth.delay, 0, None)
    er_true = np.interp(t_stage, truth.stage.times, truth.stage.truth["eps_r"].values)
    er = m.average["eps_theta"]
    er = (er.mean("face") if "face" in er.dims else er).values
    return {
        "points_rms_mm": float(np.sqrt(np.nanmean(sq))),
        "points_rms_first_mm": float(np.sqrt(np.nanmean(sq[0]))),
        "eps_theta_max_abs_error": float(np.nanmax(np.abs(er - er_true))),
        "targets_scored": int(np.isfinite(sq[0]).sum()),
    }


def stationary_strain_noise(strains: xr.Dataset, n_stationary: int, variable="eps_a") -> float:
    """One element's strain noise, measured on the rest frames against the first photo.

    The strains are counted from the first photo, so on the rest frames (nothing
    moves) each one is pure error: that of the frame and that of the first photo. This
    is the scatter a strain map of any later frame carries (both photos' noise), not
    the scatter of the rest frames about their own mean (one photo's, ``sqrt(2)``
    times smaller).

    Returns
    -------
    float
        RMS of ``variable`` (a fraction) over the elements and rest frames ``1`` to
        ``n_stationary - 1``; NaN with fewer than two rest frames.
    """
    if n_stationary < 2:
        return math.nan
    still = strains[variable].isel(time=slice(1, n_stationary))
    return float(np.sqrt((still**2).mean(skipna=True)))


def _precision(m) -> dict:
    """The stationary scatter against the better of the two references (and both)."""
    prec = m.precision.sel(window=1)
    better = str(m.precision.attrs.get("better_reference", "relative"))
    both = {r: {a: float(prec[f"mean_sd_{a}"].sel(reference=r).mean()) for a in "xyz"}
            for r in ("relative", "drift")}  # fmt: skip
    words = {
        "relative": f"the single plain reference dot ({m.precision.attrs['reference_target']})",
        "drift": f"the face's rigid motion ({m.precision.attrs['drift_reference']})",
    }
    return {"reference": better, "reference_is": words[better], "mm": both[better],
            "relative_mm": both["relative"], "drift_mm": both["drift"]}  # fmt: skip


def demo_figure(strains, curve, *, noise: float, minutes: float, secant, max_strain: float):
    """The demo's ``demo.png``: the front face's strain map and the stiffness curve.

    Parameters
    ----------
    strains
        Element strains of the run (:attr:`Measurement.strains`), last frame mapped.
    curve
        :func:`results_curve`'s ``eps_a`` (1) and ``E_sec`` (MPa) over ``time``.
    noise
        One element's axial strain noise (:func:`stationary_strain_noise`, a fraction).
    minutes
        Time of the last frame since loading began (min), for the title.
    secant
        The truth's secant modulus (MPa) as a function of strain (1), drawn as a line.
    max_strain
        Largest strain of the loading (1): the truth's line ends there.

    Returns
    -------
    matplotlib.figure.Figure
        Detached from pyplot (the user's backend is left alone): save it or drop it.
    """
    from stereotriax import plot
    from stereotriax.plot import _Detached

    fig, axes = _Detached.subplots(1, 2, figsize=(11, 4.5), layout="constrained")
    eps, E = curve["eps_a"].values, curve["E_sec"].values
    plot.strain_map(
        strains, "eps_a", face="front", ax=axes[0], radius=37.5, centre="mean", noise=noise,
        title=f"front face, undrained loading, t = {minutes:.0f} min\n"
        f"axial strain (face mean {100 * eps[-1]:.2f} %)",
    )  # fmt: skip
    ok = np.isfinite(E) & (eps > 1e-5)
    e = np.logspace(-5, math.log10(max_strain), 60)
    plot.degradation_curve(eps[ok], E[ok], ax=axes[1], label="images", truth=(e, secant(e)))
    return fig


def run_demo(out_dir="stereotriax-demo", *, settings: DemoSettings | None = None) -> dict:
    """Write the demo project, calibrate and measure it as a user would, score it.

    Parameters
    ----------
    out_dir
        The project folder (created).
    settings
        Size of the demo (:class:`DemoSettings`); default the full demo.

    Returns
    -------
    dict
        The summary, also written to ``summary.json`` in the project: calibration
        error of each camera centre (mm), axial strain error, stiffness error (per
        cent, at 0.2 % strain and above and over all frames above 0.01 %), precision
        of stationary targets (mm, against the better of the two references of
        :func:`stereotriax.assess.precision`, saying which), the element strain noise,
        counts, timings and every file the demo wrote.
    """
    import json

    from stereotriax.config import calibrate_config, run_config

    s = settings or DemoSettings()
    out = Path(out_dir)
    clock = _time.perf_counter()
    truth = make_project(out, settings=s)
    t_project = _time.perf_counter() - clock

    # --- the measurement: what `stereotriax calibrate` and `stereotriax run` do ---
    t0 = _time.perf_counter()
    cal = calibrate_config(out / "calibrate.toml")
    t_cal = _time.perf_counter() - t0
    t0 = _time.perf_counter()
    results = run_config(out / "test.toml", progress=False)
    curve, m = results_curve(results)
    t_run = _time.perf_counter() - t0

    # --- the score: the synthetic truth against what was measured ---
    cams = io.load_cameras(cal["cameras"])
    info = io.load_calibration_info(cal["cameras"])
    calib = {
        n: {
            "centre_error_mm": float(np.linalg.norm(cams[n].center - truth.rig.cameras[n].center)),
            "rms_px": float(info[n]["rms_px"]),
            "n_points": int(info[n]["n_points"]),
        }
        for n in cams
    }
    eps_img, E_img, eps_true = curve["eps_a"].values, curve["E_sec"].values, truth.eps_a
    loaded = eps_true > 1e-4  # above 0.01 %: resolution is not the question there
    big = eps_true >= 2e-3
    # the run's secant stiffness (q from the log, local strain) against the law's at
    # the true strain
    with np.errstate(invalid="ignore", divide="ignore"):
        err = 100.0 * (E_img / truth.law.secant(eps_true) - 1.0)
    stiff = {
        "frames": int(eps_true.size),
        "max_strain_percent": float(100 * eps_true.max()),
        "max_abs_error_percent_from_0.2%": float(np.max(np.abs(err[big]))) if big.any() else None,
        "median_abs_error_percent_above_0.01%": float(np.median(np.abs(err[loaded]))),
        "max_abs_error_percent_above_0.01%": float(np.max(np.abs(err[loaded]))),
    }
    noise = stationary_strain_noise(m.strains, s.n_stationary)

    fig = demo_figure(
        m.strains, curve, noise=noise, minutes=(truth.times[-1] - truth.delay) / 60.0,
        secant=truth.law.secant, max_strain=s.monotonic_max,
    )  # fmt: skip
    fig.savefig(out / "demo.png", dpi=110)

    summary = {
        "out_dir": str(out),
        "cameras": list(cams),
        "scale": s.scale,
        "targets_tracked": int(np.isfinite(m.points["x"].isel(time=0)).sum()),
        "calibration": calib,
        "laboratory": {
            "name": truth.laboratory.name,
            "departures": truth.laboratory.departures(),
        },
        "cell": {
            "nominal": dict(NOMINAL_CELL),
            "rendered_differs": _cell_difference(_first_test_cell(truth)),
            "refined": _cell_fit(m.cell),
        },
        "axial_strain_max_abs_error": float(np.max(np.abs(eps_img - eps_true))),
        "specimen": specimen_errors(m, truth),
        "precision": _precision(m),
        "element_eps_a_noise": noise,
        "stiffness": stiff,
        "seconds": {
            "project": round(t_project, 1),
            "calibrate": round(t_cal, 1),
            "run": round(t_run, 1),
            "total": round(_time.perf_counter() - clock, 1),
        },
    }
    summary["files"] = sorted({*written_files(out), "summary.json"})
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
