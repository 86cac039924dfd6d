"""A test described by a TOML file, for ``stereotriax run CONFIG.toml``.

Example (paths are relative to the configuration file)::

    [output]
    path = "results.nc"          # .nc (netCDF) or .zarr
    checkpoint = "checkpoint"    # optional: resumable run
    report = "report"            # optional: figures folder (default "report"; false: none)
    report_frames = [10, 40, -1] # optional: frames of the strain maps (default 3 spread)

    [grid]                       # TargetGrid options
    layout = "square"
    row_colour = "red"
    column_colour = "green"

    [tracker]                    # HybridTracker options
    method = "icgn"
    template = "reference"

    [test]
    stationary = [0, 10]         # optional: frames [start, stop) at rest -> precision
    chunk = 50
    axis = "cell"                # optional: radial-strain frame (default: see rig.Test)
    refine = false
    split = "cameras"
    miss_tolerance = 5.0         # points missing by more x the expected miss are flagged
    reference_frames = 1         # photos at rest averaged for the stiffness's zero
    fit_cell = true              # refine the cell's axis from the first frame (cellfit)
    face_miss_ratio = 3.0        # stop a face whose rays miss by more x the expected miss
    uncertainty = true           # every point, strain and modulus with its uncertainty (off
                                 # by default)

    [uncertainty]                # optional: stated tolerances (docs: Uncertainty)
    print_scale = 0.001          # the sheet's print scale; also sheet_dot_diameter, dot_diameter
    cell = { outer_radius = 0.1, n_water = 0.002 }          # the cell's parameters
    log = { axial_load = { resolution = 0.001, accuracy = 0.005 } }   # kN; class 0.5

    [specimen]                   # optional; needed for global strains and the stiffness
    height = 150.0               # H0, mm (initial height)
    diameter = 75.0              # D0, mm (initial diameter)
    dot_diameter = 3.0           # mm, optional: the targets' printed diameter; corrects
                                 # each dot's eccentricity in the first frame (rig.Test)
    mid_height = 75.0            # optional: world y (mm) of mid-height; default the
                                 # middle of the span the targets cover

    [log]                        # optional: the loading frame's test log (CSV)
    path = "log.csv"
    time_offset = 0.0            # s added to the log's clock to put it on the photos'
    separator = ","              # optional CSV options
    decimal = "."
    max_gap = 600.0              # optional: longest log interval (s) to interpolate over
    negate = ["volume_change"]   # optional: quantities logged with the opposite sign
    expand_cell = false          # optional: wall radii from cell_pressure (wall_modulus MPa,
    wall_poisson = 0.37          # wall_poisson: acrylic's by default)
    [log.columns]                # our name -> the CSV's column name; omit what is not logged
    time = "datetime"
    axial_load = "load_kN"       # or deviator_stress = "q_kPa"
    cell_pressure = "cell_kPa"
    pore_pressure = "pore_kPa"
    ram_displacement = "ext_disp_mm"
    volume_change = "dV_mm3"
    cell_temperature = "water_C" # optional: the cell water's index per photo (IAPWS)
    [log.units]                  # optional; defaults kN, kPa, mm, mm3, degC, s
    axial_load = "N"

    [photo_times]                # optional: photos without EXIF times (default "exif")
    source = "name"              # "exif", "name", "csv", "index" or "mtime"
    pattern = "%Y%m%d_%H%M%S_%f" # "name": strftime, or a regex with named groups

    [[faces]]
    name = "front"
    calibration = "cameras.json" # stereotriax.io.save_cameras file (with rms_px facts)
    cell = { outer_radius = 133.0, inner_radius = 115.0 }   # omit for air

    [[faces.cameras]]
    name = "front_left"
    images = "photos/front_left"
    clock_offset = 0.0           # s added to this camera's clock

    [[faces.cameras]]
    name = "front_right"
    images = "photos/front_right"

Every value of every table is checked for type and range, and every table refuses
keys it does not know (:func:`check_keys`), naming the valid ones; each error names the
file, the key with its table, the value and what was expected. The tables are declared
once, in :mod:`stereotriax._schema`, and the docs' reference of every key, its type,
range and default (docs/configuration.md, :func:`reference`) is written from them.

Time
----
The photos' clock is each camera's photo times plus its ``clock_offset``: EXIF times
by default, or what ``[photo_times]`` names (the file name by a pattern, a times CSV,
the trigger's index and interval, or the files' modification times;
:class:`stereotriax.io.PhotoTimes`). The results' ``time`` is seconds since the first
photo of the first camera. When the log's time column holds date-times (ISO 8601
recommended), they are aligned to the photos' date-times directly, plus
``time_offset``; a time zone in the log is dropped (the wall-clock time is kept), since
EXIF times carry none. When it holds numbers, they are seconds (or ``[log.units] time
= "min"`` / ``"h"``) on the photos' elapsed clock, plus ``time_offset``: what a log
needs when the photos' times are seconds too (``[photo_times]`` of seconds). The log is
then interpolated linearly to each photo's time (:func:`stereotriax.triaxial.align`).

Units and signs
---------------
``[log.units]`` converts each column to the library's units: ``axial_load`` in N, kN
or MN; ``deviator_stress``, ``cell_pressure``, ``pore_pressure`` in Pa, kPa, MPa,
bar or psi; ``ram_displacement`` in um, mm, cm, m or in; ``volume_change`` in mm3,
cm3, ml, l or m3; ``time`` (numbers only) in s, min or h. The signs are those of
:mod:`stereotriax.triaxial`: ram displacement positive when the specimen shortens,
volume change positive when water leaves the specimen; name a quantity in
``negate`` when the log counts it the other way.

Regression strain
-----------------
With ``[specimen] height``, the regression axial strain uses the specimen's ends,
``mid_height -/+ H0/2``: "whole" takes every target between them and
"middle_third" those within ``H0/6`` of mid-height (the paper's ``H/3``).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereotriax import io
from stereotriax._schema import LOG_DEFAULT_UNITS, LOG_UNITS, QUANTITIES, run_file
from stereotriax._tables import build, check_keys, in_file
from stereotriax.errors import ConfigurationError, StereotriaxError

__all__ = [
    "LOG_UNITS",
    "RunConfig",
    "check_keys",
    "load_config",
    "log_dataset",
    "log_rows",
    "read_log",
    "reference",
    "report_folder",
    "run_config",
]

log = logging.getLogger(__name__)


def reference() -> str:
    """Every key of the run and calibration files, as Markdown (docs/configuration.md).

    Written from the declarations both files are checked against: each key's type,
    range or choices, default and meaning.
    """
    from stereotriax._schema import reference as _reference

    return _reference()


@dataclass(frozen=True)
class RunConfig:
    """A parsed, validated configuration: the pipeline and its inputs."""

    test: object  # stereotriax.rig.Test
    series: dict  # camera name -> io.ImageSeries
    output: Path
    checkpoint: Path | None
    stationary: slice | None
    specimen: dict = dataclasses.field(default_factory=dict)  # height, diameter, ... (mm)
    log: dict | None = None  # the checked [log] table, its path resolved
    report: Path | None = None
    report_frames: tuple | None = None
    reference_frames: int = 1  # photos at rest averaged for the stage start
    tolerance: float | None = None  # s: [photo_times] tolerance for matching cameras
    log_uncertainty: object | None = None  # stereotriax.uncertainty.LogUncertainty
    # camera name -> {"images": folder, "clock_offset": s}, and the [photo_times] source
    cameras: dict = dataclasses.field(default_factory=dict)
    photo_times: object = None  # io.PhotoTimes, or None for EXIF


def _log_table(table: dict | None, root: Path, exists: bool = True) -> dict | None:
    """The checked ``[log]`` table: its path resolved and checked, its columns consistent.

    ``exists``: the log must be there (False: a test still to come may write it later).
    """
    if table is None:
        return None
    path = root / table["path"]
    if exists and not path.is_file():
        raise ConfigurationError(f"[log].path: the test log {str(path)!r} does not exist")
    columns = table["columns"]
    if "axial_load" in columns and "deviator_stress" in columns:
        raise ConfigurationError(
            "[log.columns] maps both axial_load and deviator_stress; map one (q is computed "
            "from the axial load and the corrected area, or taken as logged)"
        )
    if table["expand_cell"] and "cell_pressure" not in columns:
        raise ConfigurationError(
            "[log].expand_cell = true needs [log.columns].cell_pressure mapped (the wall's "
            "radii follow the logged cell pressure); map it or set expand_cell = false"
        )
    return {
        "expand_cell": table["expand_cell"],
        "wall_modulus": table.get("wall_modulus"),
        "wall_poisson": table.get("wall_poisson"),
        "path": path,
        "time_offset": table["time_offset"],
        "max_gap": table.get("max_gap"),
        "columns": dict(columns),
        "units": dict(table.get("units", {})),
        "negate": list(table["negate"]),
        "separator": table["separator"],
        "decimal": table["decimal"],
    }


def read_log(spec: dict, photo_start=None):
    """Read the test log a ``[log]`` table describes, on the photos' elapsed clock.

    Parameters
    ----------
    spec
        The checked ``[log]`` table (``RunConfig.log``).
    photo_start : numpy.datetime64, optional
        Date-time of the first photo of the first camera (after its clock offset): the
        origin of the photos' clock. Needed when the log's time column holds
        date-times; NaT (or None) when the photos' times are not date-times.

    Returns
    -------
    xr.Dataset over ``time`` (s on the photos' clock)
        The logged quantities in the library's units (kN, kPa, mm, mm3), see
        :func:`stereotriax.triaxial.read_test_log`, plus ``deviator_stress`` (kPa) when
        logged.
    """
    import pandas as pd

    path = spec["path"]
    try:
        frame = pd.read_csv(path, sep=spec["separator"], decimal=spec["decimal"])
    except (OSError, ValueError) as exc:
        raise ConfigurationError(f"[log].path: cannot read {str(path)!r} as CSV: {exc}") from exc
    return log_dataset(log_rows(frame, spec, photo_start), spec)


def log_rows(frame, spec: dict, photo_start=None):
    """Rows of the test log, as read from its CSV, in the library's units and clock.

    Each row on its own: the time in seconds on the photos' elapsed clock (plus
    ``time_offset``), every mapped quantity converted and negated as ``[log]`` says. A
    log that grows can be converted part by part, and the parts put together with
    :func:`log_dataset` give what :func:`read_log` gives for the whole file.

    Parameters
    ----------
    frame : pandas.DataFrame
        Rows of the CSV (its header's columns).
    spec, photo_start
        As :func:`read_log`.

    Returns
    -------
    pandas.DataFrame
        ``time`` (s) and the mapped quantities.
    """
    import pandas as pd

    path = spec["path"]
    cols = spec["columns"]
    missing = {k: c for k, c in cols.items() if c not in frame.columns}
    if missing:
        raise ConfigurationError(
            f"[log.columns]: the test log {str(path)!r} lacks the column(s) {missing} (our "
            f"name: its column); it has {list(frame.columns)}"
        )
    units = spec["units"]
    raw_t = frame[cols["time"]]
    if pd.api.types.is_numeric_dtype(raw_t):
        t = raw_t.to_numpy(dtype=float) * LOG_UNITS["time"][units.get("time", "s")]
    else:
        if "time" in units:
            raise ConfigurationError(
                "[log.units].time applies to a numeric time column; the log's time column "
                f"{cols['time']!r} holds date-times"
            )
        try:
            dt = pd.to_datetime(raw_t)
        except (ValueError, TypeError) as exc:
            raise ConfigurationError(
                f"[log.columns].time: column {cols['time']!r} holds neither numbers (seconds) "
                f"nor date-times (e.g. 2026-03-01T10:15:00): {exc}"
            ) from exc
        if dt.dt.tz is not None:
            dt = dt.dt.tz_localize(None)
        if photo_start is None or np.isnat(photo_start):
            raise ConfigurationError(
                "[log]: the log's times are date-times but the photos' times are not (no "
                "EXIF time, or a [photo_times] source of seconds); give the log's time in "
                "seconds since the first photo instead, or date-times to the photos "
                "([photo_times] start, or a date-time pattern or times file)"
            )
        stamp = dt.to_numpy().astype("datetime64[ns]")
        t = (stamp - np.datetime64(photo_start, "ns")) / np.timedelta64(1, "s")
    data = {"time": t + spec["time_offset"]}
    for name in QUANTITIES:
        if name in cols:
            try:
                v = pd.to_numeric(frame[cols[name]]).to_numpy(dtype=float)
            except (ValueError, TypeError) as exc:
                raise ConfigurationError(
                    f"[log.columns].{name}: column {cols[name]!r} is not numeric"
                ) from exc
            v = v * LOG_UNITS[name][units.get(name, LOG_DEFAULT_UNITS[name])]
            data[name] = -v if name in spec["negate"] else v
    return pd.DataFrame(data)


def log_dataset(rows, spec: dict):
    """The test log from its converted rows (:func:`log_rows`), as :func:`read_log` returns it."""
    from stereotriax.triaxial import LOG_COLUMNS, read_test_log
    from stereotriax.vocabulary import annotate

    mapping = {k: (k if k in rows else None) for k in LOG_COLUMNS}
    try:
        ds = read_test_log(rows, columns=mapping)
    except ValueError as exc:
        raise ConfigurationError(f"[log] {str(spec['path'])!r}: {exc}") from exc
    extra = ("deviator_stress", "cell_temperature")  # not in triaxial's columns
    ds = ds.assign({n: ("time", rows[n].to_numpy()) for n in extra if n in rows})
    ds = annotate(ds)
    ds.attrs["source"] = str(spec["path"])
    return ds


def _output(out: dict, root: Path):
    """The checked ``[output]`` table: results file, checkpoint, report folder, frames."""
    output = root / out["path"]
    checkpoint = root / out["checkpoint"] if "checkpoint" in out else None
    report = None if out["report"] is None else root / out["report"]
    frames = out.get("report_frames")
    return output, checkpoint, report, None if frames is None else tuple(frames)


def report_folder(path) -> Path | None:
    """The report folder a configuration names (``[output] report``), or None."""
    path = Path(path)
    with in_file(path):
        cfg = run_file().read(io.read_config(path))
    return _output(cfg["output"], path.parent)[2]


def _stationary(stationary) -> slice | None:
    """``[test] stationary = [start, stop]`` as a slice of frames (None: not given)."""
    if stationary is None:
        return None
    start, stop = stationary
    if not start < stop:
        raise ConfigurationError(
            f"[test].stationary = {stationary!r}: expected [start, stop] frame indices with "
            "start < stop (the photos [start, stop) taken at rest)"
        )
    return slice(start, stop)


def _photo_times(table: dict | None, root: Path):
    """``[photo_times]`` as an :class:`io.PhotoTimes` (None: EXIF) and its tolerance."""
    if table is None:
        return None, None
    opts = dict(table)
    tolerance = opts.pop("tolerance", None)
    if "csv" in opts:
        opts["csv"] = root / opts["csv"]
    if opts == {"source": "exif", "first_index": 0}:
        return None, tolerance  # EXIF, read as without the table
    if opts.get("first_index") == 0:
        opts.pop("first_index")  # the default: given only where it applies
    return build(io.PhotoTimes, opts, "[photo_times]"), tolerance


def _uncertainty(cfg: dict, on: bool, covariances: dict):
    """``[test] uncertainty`` and ``[uncertainty]`` (``uncertainty.from_tables``)."""
    from stereotriax.uncertainty import from_tables

    return from_tables(cfg.get("uncertainty", {}), on, covariances)


def _face(
    f: dict, where: str, root: Path, series: dict | None, times, folders: dict, covariances: dict
):
    """One checked ``[[faces]]`` table as a Face.

    Each camera's folder and clock offset go into ``folders``, its photo series into
    ``series`` (None: the photos are not listed); the cameras' parameter covariances in
    its cameras file go into ``covariances``.
    """
    from stereotriax.refraction import RefractiveCell
    from stereotriax.rig import Face

    calib = root / f["calibration"]
    cameras = io.load_cameras(calib)
    info = io.load_calibration_info(calib)
    cell = build(RefractiveCell, f["cell"], f"{where}.cell") if "cell" in f else None
    chosen, rms = {}, {}
    covariances[calib] = {
        k: v["covariance"] for k, v in info.items() if isinstance(v, dict) and "covariance" in v
    }
    for j, c in enumerate(f["cameras"]):
        cw = f"{where}.cameras[{j}]"
        cname = c["name"]
        if cname not in cameras:
            raise ConfigurationError(
                f"{cw}: camera {cname!r} is not in {str(calib)!r} (it has {sorted(cameras)})"
            )
        chosen[cname] = cameras[cname]
        if isinstance(info.get(cname), dict) and "rms_px" in info[cname]:
            rms[cname] = info[cname]["rms_px"]
        else:
            log.warning(
                "%s: %s carries no rms_px for camera %r; its stereo miss distances are "
                "judged against a %.2g px calibration error (rig.DEFAULT_RMS_PX)",
                cw, calib.name, cname, _default_rms(),
            )  # fmt: skip
        folder = root / c["images"]
        folders[cname] = {"images": folder, "clock_offset": c["clock_offset"]}
        if series is None:
            continue
        try:
            series[cname] = io.ImageSeries.from_folder(
                folder, camera=cname, clock_offset=c["clock_offset"], times=times
            )
        except FileNotFoundError as exc:
            raise ConfigurationError(f"{cw}.images: {exc}") from exc
        except StereotriaxError as exc:
            raise ConfigurationError(f"{cw}.images, timed by [photo_times]: {exc}") from exc
    return build(Face, {"name": f["name"], "cameras": chosen, "cell": cell, "rms_px": rms}, where)


def load_config(path, *, photos: bool = True) -> RunConfig:
    """Read and check a run configuration; every error names the file and the key.

    Every value of every table is checked for type and range before anything is built
    (the keys: docs/configuration.md, :func:`reference`).

    Parameters
    ----------
    path
        The TOML file.
    photos
        List and time every camera's photos (``RunConfig.series``). False: leave them
        (``series`` is empty; ``cameras`` names each folder), and accept a test log not
        written yet, for a test whose photos have yet to arrive (``stereotriax watch``).

    Raises
    ------
    ConfigurationError
        An unknown, missing or misspelt key, a value of the wrong type or out of range,
        a missing file; the message names the file, the key, the value and what was
        expected.
    """
    path = Path(path)
    with in_file(path):
        return _load_config(path, photos)


def _load_config(path: Path, photos: bool = True) -> RunConfig:
    from stereotriax.rig import Test
    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker

    cfg = run_file().read(io.read_config(path))
    root = path.parent
    output, checkpoint, report, frames = _output(cfg["output"], root)
    grid = build(TargetGrid, cfg.get("grid", {}), "[grid]")
    tracker = build(HybridTracker, {"progress": True, **cfg.get("tracker", {})}, "[tracker]")
    test_opts = dict(cfg.get("test", {"reference_frames": 1}))
    stationary = _stationary(test_opts.pop("stationary", None))
    reference_frames = test_opts.pop("reference_frames")
    specimen = cfg.get("specimen", {})
    log_spec = _log_table(cfg.get("log"), root, exists=photos)
    if log_spec is not None and not {"height", "diameter"} <= set(specimen):
        log.warning(
            "[log] without [specimen] height and diameter: no global strains and no "
            "area correction of q"
        )
    times, tolerance = _photo_times(cfg.get("photo_times"), root)
    if not cfg["faces"]:
        raise ConfigurationError("the configuration needs at least one [[faces]] entry")
    faces, series, folders, covariances = [], {}, {}, {}
    for i, f in enumerate(cfg["faces"]):
        listed = series if photos else None
        faces.append(_face(f, f"faces[{i}]", root, listed, times, folders, covariances))
    inputs, log_unc = _uncertainty(cfg, test_opts.pop("uncertainty", False), covariances)
    kw = {"grid": grid, "tracker": tracker, "dot_diameter": specimen.get("dot_diameter")}
    kw["uncertainty"] = False if inputs is None else inputs
    test = build(functools.partial(Test, faces), {**kw, **test_opts}, "[test]")
    return RunConfig(
        test=test,
        series=series,
        output=output,
        checkpoint=checkpoint,
        stationary=stationary,
        specimen=dict(specimen),
        log=log_spec,
        report=report,
        report_frames=frames,
        reference_frames=reference_frames,
        tolerance=tolerance,
        log_uncertainty=log_unc,
        cameras=folders,
        photo_times=times,
    )


def _default_rms() -> float:
    from stereotriax.rig import DEFAULT_RMS_PX

    return DEFAULT_RMS_PX


def _frame_times(series: dict, tolerance: float | None = None) -> np.ndarray:
    """Common frame times (s from the first frame) after each camera's clock offset.

    Every camera has one photo per frame, each with a time; a camera whose photos lie
    farther from the first camera's than ``tolerance`` (default half the smallest frame
    interval) is refused, naming its clock offset.
    """
    lengths = {c: len(s) for c, s in series.items()}
    if len(set(lengths.values())) != 1:
        raise ConfigurationError(
            f"cameras have different numbers of images: {lengths}; every camera needs "
            "one image per frame (remove extra shots or missing ones)"
        )
    times = {c: s.times for c, s in series.items()}
    first = next(iter(times.values()))
    t0 = first[0]
    ref = (first - t0) / np.timedelta64(1, "s")
    step = float(np.min(np.diff(ref))) if ref.size > 1 else np.inf
    limit = 0.5 * step if tolerance is None else tolerance
    for c, t in times.items():
        if t.dtype != first.dtype:
            raise ConfigurationError(
                f"camera {c!r}'s times are not of the first camera's kind (date-times or "
                "seconds); time every camera the same way ([photo_times])"
            )
        lag = np.abs((t - t0) / np.timedelta64(1, "s") - ref)
        if lag.max() > limit:
            raise ConfigurationError(
                f"camera {c!r} is {lag.max():.1f} s off the first camera's clock; "
                "set its clock_offset in the configuration"
            )
    return ref


def _matched(series: dict, tolerance: float | None):
    """The cameras' photos on common frames: the series, frame times (s), first date-time.

    Photos missing from one camera, or without a time, are matched by time
    (:func:`io.align_series`), so that camera gets a flagged gap instead of every later
    frame shifted by one. A frame's time is its photo of the first camera, or the
    earliest of its photos where the first camera has none: the same whether or not a
    camera missed a photo, so that the times of a growing series (its checkpoint) stay
    those it was measured with when a later photo is missed. The first date-time is
    NaT when the photos' times are elapsed seconds (``[photo_times]`` of seconds).
    """
    lengths = {c: len(s) for c, s in series.items()}
    untimed = any(np.isnat(s.times).any() for s in series.values())
    if len(set(lengths.values())) != 1 or untimed:
        try:
            series, stamps = io.align_series(series, tolerance=tolerance)
        except StereotriaxError as exc:
            raise ConfigurationError(f"the cameras' photos cannot be matched: {exc}") from exc
        log.warning("cameras have %s images: matched by time into %d frames", lengths, len(stamps))
        lead = next(iter(series.values()))
        own = lead.times  # the first camera's photos, NaT where it has none
        stamps = np.where(np.isnat(own), stamps, own)
        first = stamps[0]
        times = (stamps - stamps[0]) / np.timedelta64(1, "s")
    else:
        first = next(iter(series.values())).times[0]
        times = _frame_times(series, tolerance)
    if not isinstance(first, np.datetime64):
        first = np.datetime64("NaT", "ns")  # seconds of an unstated origin: no date-time
    return series, times, first


def run_config(
    path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = True,
    restart: bool = False,
) -> Path:
    """Run the test a configuration describes and write its results file.

    Parameters
    ----------
    path
        The TOML configuration.
    workers
        Local processes tracking cameras in parallel (1: serial).
    scheduler
        Address of a dask.distributed scheduler to track on instead.
    progress
        Progress bars.
    restart
        Clear the checkpoint folder and measure afresh (``Test.measure(restart=)``).

    Returns
    -------
    pathlib.Path
        The results file (``[output] path``): points, element strains, regression
        axial strain, and, after :meth:`~stereotriax.rig.Measurement.analyse` with the
        ``[specimen]`` and ``[log]`` tables, face averages, global strains, stiffness
        and the degradation curve (:class:`~stereotriax.rig.Measurement`). The report
        figures go to ``[output] report`` (:func:`stereotriax.report.write_report`).

    Raises
    ------
    ConfigurationError
        A configuration error, naming the key.
    StereoConsistencyError
        A face whose cameras' rays do not meet in the first frame (cameras swapped, a
        wrong calibration file, a wrong cell).
    """
    import copy

    rc = load_config(path)
    test = rc.test
    if not progress:
        test.tracker = copy.copy(test.tracker)
        test.tracker.progress = False
    series, times, photo_start = _matched(rc.series, rc.tolerance)
    images = dict(series)
    if int(workers) != workers or workers < 1:
        raise ConfigurationError(f"workers must be an integer >= 1; got {workers!r}")
    test_log = None if rc.log is None else read_log(rc.log, photo_start=photo_start)
    kwargs = {"times": times, "stationary": rc.stationary, "checkpoint": rc.checkpoint}
    kwargs["restart"] = bool(restart)
    if test_log is not None and ("cell_temperature" in test_log or rc.log["expand_cell"]):
        from stereotriax.cellfit import states_from_log  # the cell's index and radii per photo

        opts = {k: rc.log[k] for k in ("expand_cell", "wall_modulus", "wall_poisson", "max_gap")}
        kwargs["cell_states"] = states_from_log(test.faces, test_log, times, **opts)
    if scheduler is not None:
        from dask.distributed import Client

        with Client(scheduler) as client:
            m = test.measure(images, executor=client, **kwargs)
    elif workers == 1:
        m = test.measure(images, **kwargs)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            m = test.measure(images, executor=pool, **kwargs)
    spec = rc.specimen
    m = m.analyse(
        test_log=test_log,
        max_gap=None if rc.log is None else rc.log["max_gap"],
        height=spec.get("height"),
        diameter=spec.get("diameter"),
        mid_height=spec.get("mid_height"),
        reference_frames=rc.reference_frames,
        log_uncertainty=rc.log_uncertainty,
    )
    if "dot_diameter" in spec:
        m.points.attrs["dot_diameter_mm"] = spec["dot_diameter"]
    if not np.isnat(photo_start):  # time 0 of the results on the photos' own clock
        m.points.attrs["photo_start"] = str(photo_start)
    out = m.write(rc.output)  # a Zarr store for .zarr, else netCDF
    if rc.report is not None:
        from stereotriax.report import write_report

        write_report(m, rc.report, frames=rc.report_frames, radius=_radius(spec))
    return out


def _radius(spec: dict) -> float | None:
    return 0.5 * spec["diameter"] if "diameter" in spec else None


# =====================================================================================
# stereotriax calibrate CONFIG.toml: the [calibration] section
# =====================================================================================
#
# Example (paths relative to the configuration file; every key: docs/configuration.md)::
#
#     [calibration]
#     output = "cameras.json"          # the cameras file `stereotriax run` reads
#     report = "calibration-report"    # folder of the calibration report
#     cell_outer_radius = 133.0        # mm: every camera centre must lie outside it
#     rms_threshold = 0.5              # px: refuse a camera whose reprojection RMS is above
#     distortion = "none"              # "none", "k1", "k1k2", "k1k2p1p2", "brown"
#     min_points = 30                  # fewest numbered targets per camera
#     perspective_correction = true    # correct each dot's centroid for perspective
#
#     [calibration.sheet]              # the printed sheet: its CSV ...
#     csv = "sheet/sheet.csv"
#     # ... or its parameters (stereotriax sheet's): outer_radius = 133.0, pitch = 10.0, ...
#
#     [calibration.grid]               # optional TargetGrid options
#     row_colour = "red"
#     column_colour = "green"
#
#     [[calibration.cameras]]
#     name = "front_left"
#     photos = ["sheet-photos/front_left"]   # image files, folders or glob patterns
#     # distortion = "k1"                    # optional, overrides [calibration] distortion
#
#     [calibration.cameras.intrinsics]       # optional: OpenCV, from chessboard views
#     images = "chessboard/front_left"
#     pattern = "chessboard"                 # or "circles", "asymmetric_circles"
#     columns = 9                            # inner corners (or circles) per row
#     rows = 6
#     spacing = 25.0                         # mm
#     flags = ["fix_aspect_ratio"]

__all__ += ["CalibrationConfig", "calibrate_config", "load_calibration_config"]


def __getattr__(name: str):
    """``_CAL_KEYS``, ``_CAL_CAMERA_KEYS``: the keys of ``[calibration]`` and a camera.

    Read from the declarations (:mod:`stereotriax._schema`) when asked for, so that
    importing this module stays light.
    """
    from stereotriax import _schema

    tables = {
        "_CAL_KEYS": _schema.calibration_table,
        "_CAL_CAMERA_KEYS": _schema.calibration_camera_table,
    }
    if name in tables:
        return tables[name]().names
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class CalibrationConfig:
    """A parsed, checked ``[calibration]`` section (see :func:`calibrate_config`)."""

    known_xyz: dict  # (row, col) -> (x, y, z) mm
    dot_diameter: float | None  # mm, for the perspective correction (None: off)
    sheet_name: str
    grid: object  # TargetGrid
    cameras: dict  # name -> {"photos": [Path], "distortion": str, "intrinsics": dict | None}
    output: Path
    report: Path
    cell_outer_radius: float
    rms_threshold: float
    min_points: int
    sheet_scale: float = 1.0  # the print's measured scale
    sheet_fit: str = "none"  # sheetfit.FITS


def _image_list(value, where: str, root: Path) -> list[Path]:
    """Image files from a path, folder or glob pattern (or a list of them), sorted."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(isinstance(v, str) for v in items):
        raise ConfigurationError(f"{where} must be a path or a list of paths; got {value!r}")
    out = []
    for item in items:
        p = root / item
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in io.IMAGE_SUFFIXES)
        elif any(ch in item for ch in "*?["):
            import glob

            found = sorted(Path(q) for q in glob.glob(str(p)) if Path(q).is_file())
        elif p.is_file():
            found = [p]
        else:
            raise ConfigurationError(f"{where}: {str(p)!r} does not exist")
        if not found:
            raise ConfigurationError(f"{where}: no image in {str(p)!r}")
        out.extend(found)
    return out


def _sheet(sheet: dict, root: Path):
    """The checked ``[calibration.sheet]``: known coordinates, name, dot, the sheet (or None).

    From its CSV (``csv = ...``, then no other key), or from the sheet's parameters.
    """
    from stereotriax.sheet import CalibrationSheet, read_sheet_csv, sheet_csv_parameters

    sheet = {k: v for k, v in sheet.items() if k not in ("scale", "fit")}
    if "csv" not in sheet:
        s = build(CalibrationSheet, sheet, "[calibration.sheet]")
        return s.known_xyz(), s.name, s.dot_diameter, s
    others = sorted(set(sheet) - {"csv"})
    if others:
        raise ConfigurationError(
            f"[calibration.sheet] gives csv and the sheet's parameters {others}: give the "
            "CSV alone (it holds the coordinates) or the parameters without csv"
        )
    csv_path = root / sheet["csv"]
    known = read_sheet_csv(csv_path)
    with open(csv_path, encoding="utf-8") as fh:
        first = fh.readline()
    name = first[1:].strip() if first.startswith("#") else csv_path.name
    return known, name, sheet_csv_parameters(csv_path).get("dot_diameter_mm"), None


def _cal_intrinsics(it: dict, iw: str, root: Path) -> dict:
    """A camera's checked ``intrinsics`` table: its chessboard (or circles) views."""
    return {
        "images": _image_list(it["images"], f"{iw}.images", root),
        "pattern": (it["pattern"], (it["columns"], it["rows"]), it["spacing"]),
        "flags": tuple(it["flags"]),
    }


def load_calibration_config(path) -> CalibrationConfig:
    """Read and check a calibration configuration; every error names the file and key.

    The ``[calibration]`` table (``stereotriax calibrate CONFIG.toml``; paths relative
    to the file; every value is checked for type and range, every table refuses
    unknown keys, naming the valid ones; the keys with their ranges and defaults:
    docs/configuration.md):

    ``output``
        The cameras file to write (default ``"cameras.json"``).
    ``report``
        The report folder (default ``"calibration-report"``).
    ``cell_outer_radius``
        Required, mm: a camera whose centre is not farther from the cell axis is refused.
    ``rms_threshold``
        Pixel (default 0.5): a camera whose reprojection RMS is above it is refused.
    ``distortion``
        ``"none"`` (default), ``"k1"``, ``"k1k2"``, ``"k1k2p1p2"`` or ``"brown"``: fitted
        with the pose (``"k1k2p1p2"`` when the report's residuals grow with the image
        radius: :doc:`/algorithms`, "Distortion in the loop").
    ``min_points``
        Fewest numbered dots per camera (default 30).
    ``perspective_correction``
        Correct each dot's image centroid for perspective (default true; needs the dot
        diameter, from the sheet's parameters or its CSV header).
    ``[calibration.sheet]``
        ``csv = "sheet.csv"`` (from ``stereotriax sheet``), or the
        :class:`~stereotriax.sheet.CalibrationSheet` parameters; with either,
        ``scale`` (the print's scale measured on its scale bar, default 1) and ``fit``
        (``"none"``, ``"radius"``: the wrap radius fitted with the cameras,
        ``"scale"``: the print scale; :func:`stereotriax.sheetfit.fit_sheet`).
    ``[calibration.grid]``
        Optional :class:`~stereotriax.targets.TargetGrid` options.
    ``[[calibration.cameras]]``
        ``name``, ``photos`` (files, folders or glob patterns), optional
        ``distortion``, and optional ``[calibration.cameras.intrinsics]``: ``images``,
        ``pattern`` (``"chessboard"``, ``"circles"``, ``"asymmetric_circles"``),
        ``columns``, ``rows`` (inner corners), ``spacing`` (mm), ``flags``
        (:func:`stereotriax.calibrate.calibrate_planar_views`).

    See docs/measuring.md for the workflow and examples/calibrate.toml for a file.
    """
    path = Path(path)
    with in_file(path):
        return _load_calibration_config(path)


def _load_calibration_config(path: Path) -> CalibrationConfig:
    from stereotriax._schema import calibration_file
    from stereotriax.targets import TargetGrid

    cal = calibration_file().read(io.read_config(path))["calibration"]
    root = path.parent
    known, name, dot, sheet = _sheet(cal["sheet"], root)
    grid_opts = dict(cal.get("grid", {}))
    if sheet is not None:  # the sheet's own reference colours unless stated
        grid_opts.setdefault("row_colour", sheet.row_colour)
        grid_opts.setdefault("column_colour", sheet.column_colour)
    grid = build(TargetGrid, grid_opts, "[calibration.grid]")
    if not cal["cameras"]:
        raise ConfigurationError("[calibration] needs at least one [[calibration.cameras]]")
    cameras = {}
    for j, c in enumerate(cal["cameras"]):
        where = f"calibration.cameras[{j}]"
        if c["name"] in cameras:
            raise ConfigurationError(f"{where}: camera {c['name']!r} is listed twice")
        intr = None
        if "intrinsics" in c:
            intr = _cal_intrinsics(c["intrinsics"], f"{where}.intrinsics", root)
        cameras[c["name"]] = {
            "photos": _image_list(c["photos"], f"{where}.photos", root),
            "distortion": c.get("distortion", cal["distortion"]),
            "intrinsics": intr,
        }
    correct = cal["perspective_correction"]
    if correct and dot is None:
        raise ConfigurationError(
            "[calibration] perspective_correction needs the dot diameter: the sheet CSV's "
            "header has no dot_diameter_mm; give the sheet's parameters instead of csv, or "
            "set perspective_correction = false"
        )
    return CalibrationConfig(
        known_xyz=known, dot_diameter=dot if correct else None, sheet_name=name, grid=grid,
        cameras=cameras, output=root / cal["output"], report=root / cal["report"],
        cell_outer_radius=cal["cell_outer_radius"], rms_threshold=cal["rms_threshold"],
        min_points=cal["min_points"], sheet_scale=cal["sheet"]["scale"],
        sheet_fit=cal["sheet"]["fit"],
    )  # fmt: skip


def calibrate_config(path) -> dict:
    """Calibrate the cameras a calibration configuration describes; write file and report.

    For each camera: OpenCV intrinsics from its chessboard views when given, then its
    sheet photos detected and numbered (:class:`~stereotriax.targets.TargetGrid`),
    matched to the sheet's coordinates and fitted (DLT, then refinement, or solvePnP
    with the intrinsics). The report folder is written in every case; the cameras file
    only when every camera passes the checks.

    Parameters
    ----------
    path
        The TOML configuration (its ``[calibration]`` section; see this module).

    Returns
    -------
    dict
        ``{"cameras": Path, "report": Path, "results": {name: SheetCalibration},
        "sheet": dict}`` (the sheet's geometry as used:
        :meth:`stereotriax.sheetfit.SheetFit.to_dict`).

    Raises
    ------
    CalibrationError
        A camera that cannot be calibrated (sheet not numbered, too few or coplanar
        targets, targets behind the camera: a mirrored numbering), or that fails a check
        (centre inside the cell, reprojection RMS above ``rms_threshold``); the message
        says what to fix.
    ConfigurationError
        A missing, unknown or misspelt key, a missing file.
    """
    from stereotriax import calibrate as cal
    from stereotriax.errors import CalibrationError
    from stereotriax.io import read_image
    from stereotriax.residuals import residual_pattern
    from stereotriax.sheetfit import fit_sheet, scaled_known

    cc = load_calibration_config(path)
    known = scaled_known(cc.known_xyz, cc.sheet_scale)
    dot = None if cc.dot_diameter is None else cc.dot_diameter * cc.sheet_scale
    results = {}
    for name, c in cc.cameras.items():
        intrinsics = None
        if c["intrinsics"] is not None:
            it = c["intrinsics"]
            views = [read_image(p) for p in it["images"]]
            ic = cal.calibrate_intrinsics_opencv(views, it["pattern"], flags=it["flags"])
            log.info("camera %s: %r", name, ic)
            intrinsics = ic.camera
        results[name] = cal.calibrate_camera_from_photos(
            c["photos"], known, name=name, grid=cc.grid, intrinsics=intrinsics,
            distortion=c["distortion"], min_points=cc.min_points, dot_diameter=dot,
        )  # fmt: skip
    results, sheet = fit_sheet(
        results, cc.known_xyz, fit=cc.sheet_fit, scale=cc.sheet_scale, dot_diameter=dot
    )
    sheet = sheet.to_dict()
    log.info("%s", sheet["description"])
    for name, r in results.items():
        log.info(
            "camera %s: RMS %.3f px over %d targets, %.1f mm from the cell axis",
            name, r.rms_px, r.n_points, r.distance_from_axis,
        )  # fmt: skip
    patterns = {n: residual_pattern(r) for n, r in results.items()}
    problems = cal.calibration_problems(
        results, rms_threshold=cc.rms_threshold, cell_outer_radius=cc.cell_outer_radius,
        patterns=patterns,
    )  # fmt: skip
    settings = {
        "sheet": cc.sheet_name,
        "rms_threshold_px": cc.rms_threshold,
        "cell_outer_radius_mm": cc.cell_outer_radius,
    }
    cal.write_calibration_report(
        cc.report, results, problems=problems, settings=settings, patterns=patterns, sheet=sheet
    )
    if problems:
        raise CalibrationError(
            "calibration refused (report in " + str(cc.report) + "):\n  " + "\n  ".join(problems)
        )
    facts = {n: {**r.facts(), "sheet": cc.sheet_name, "sheet_geometry": sheet}
             for n, r in results.items()}  # fmt: skip
    io.save_cameras(cc.output, {n: r.camera for n, r in results.items()}, calibration=facts)
    return {"cameras": cc.output, "report": cc.report, "results": results, "sheet": sheet}


check_keys.__module__ = __name__  # documented and imported here
