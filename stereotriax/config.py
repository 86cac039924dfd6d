"""A test described by a TOML file, for ``stereotriax run CONFIG.toml``.

Example (paths are relative to the configuration file)::

    [output]
    path = "results.nc"          # .nc (netCDF) or .zarr
    checkpoint = "checkpoint"    # optional: resumable run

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

    [[faces]]
    name = "front"
    calibration = "cameras.json" # stereotriax.io.save_cameras file
    cell = { outer_radius = 133.0, inner_radius = 115.0 }   # omit for air

    [[faces.cameras]]
    name = "front_left"
    images = "photos/front_left"
    clock_offset = 0.0           # s added to this camera's EXIF clock

    [[faces.cameras]]
    name = "front_right"
    images = "photos/front_right"
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereotriax import io
from stereotriax.errors import ConfigurationError

__all__ = ["RunConfig", "check_keys", "load_config", "run_config"]

_SECTIONS = {"output", "grid", "tracker", "test", "faces"}

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunConfig:
    """A parsed, validated configuration: the pipeline and its inputs."""

    test: object  # stereotriax.rig.Test
    series: dict  # camera name -> io.ImageSeries
    output: Path
    checkpoint: Path | None
    stationary: slice | None


def _need(table: dict, key: str, where: str, kind=None):
    if key not in table:
        raise ConfigurationError(f"{where} needs '{key}'")
    value = table[key]
    if kind is not None and not isinstance(value, kind):
        raise ConfigurationError(
            f"{where}.{key} must be {getattr(kind, '__name__', kind)}; got {value!r}"
        )
    return value


def check_keys(table: dict, valid, where: str) -> None:
    """Refuse keys of a configuration table that are not in ``valid``.

    A misspelt key (``chekpoint``, ``clock_ofset``) must not be ignored silently: the
    message names the table, the unknown keys and every valid one.

    Parameters
    ----------
    table
        The parsed TOML table.
    valid
        The keys the table may hold.
    where
        How the message names the table, e.g. ``"[output]"`` or ``"faces[0].cameras[1]"``.
    """
    if not isinstance(table, dict):
        raise ConfigurationError(f"{where} must be a table; got {table!r}")
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ConfigurationError(
            f"{where} has unknown key(s) {unknown}; valid keys are {sorted(valid)}"
        )


def _build(cls, options: dict, where: str):
    try:
        return cls(**options)
    except TypeError as exc:
        raise ConfigurationError(f"[{where}] has an unknown or misspelt option: {exc}") from exc
    except ValueError as exc:
        raise ConfigurationError(f"[{where}]: {exc}") from exc


def load_config(path) -> RunConfig:
    """Read and check a run configuration; every error names the key at fault."""
    from stereotriax.refraction import RefractiveCell
    from stereotriax.rig import Face, Test
    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker

    path = Path(path)
    cfg = io.read_config(path)
    root = path.parent
    unknown = set(cfg) - _SECTIONS
    if unknown:
        raise ConfigurationError(
            f"unknown section(s) {sorted(unknown)}; valid sections are {sorted(_SECTIONS)}"
        )
    out = _need(cfg, "output", "the configuration", dict)
    output = root / _need(out, "path", "[output]", str)
    checkpoint = root / out["checkpoint"] if "checkpoint" in out else None
    grid = _build(TargetGrid, cfg.get("grid", {}), "grid")
    tracker = _build(HybridTracker, {"progress": True, **cfg.get("tracker", {})}, "tracker")
    test_opts = dict(cfg.get("test", {}))
    stationary = test_opts.pop("stationary", None)
    if stationary is not None:
        if not (isinstance(stationary, list) and len(stationary) == 2):
            raise ConfigurationError("[test] stationary must be [start, stop] frame indices")
        stationary = slice(int(stationary[0]), int(stationary[1]))

    faces_cfg = _need(cfg, "faces", "the configuration", list)
    if not faces_cfg:
        raise ConfigurationError("the configuration needs at least one [[faces]] entry")
    faces, series = [], {}
    for i, f in enumerate(faces_cfg):
        where = f"faces[{i}]"
        name = _need(f, "name", where, str)
        calib = root / _need(f, "calibration", where, str)
        cameras = io.load_cameras(calib)
        cell = None
        if "cell" in f:
            cell = _build(RefractiveCell, f["cell"], f"{where}.cell")
        chosen = {}
        for j, c in enumerate(_need(f, "cameras", where, list)):
            cw = f"{where}.cameras[{j}]"
            cname = _need(c, "name", cw, str)
            if cname not in cameras:
                raise ConfigurationError(
                    f"{cw}: camera {cname!r} is not in {str(calib)!r} (it has {sorted(cameras)})"
                )
            chosen[cname] = cameras[cname]
            offset = float(c.get("clock_offset", 0.0))
            folder = root / _need(c, "images", cw, str)
            try:
                series[cname] = io.ImageSeries.from_folder(
                    folder, camera=cname, clock_offset=offset
                )
            except FileNotFoundError as exc:
                raise ConfigurationError(f"{cw}.images: {exc}") from exc
        try:
            faces.append(Face(name=name, cameras=chosen, cell=cell))
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{where}: {exc}") from exc
    try:
        test = Test(faces, grid=grid, tracker=tracker, **test_opts)
    except TypeError as exc:
        raise ConfigurationError(f"[test] has an unknown option: {exc}") from exc
    except ValueError as exc:
        raise ConfigurationError(f"[test]: {exc}") from exc
    return RunConfig(
        test=test, series=series, output=output, checkpoint=checkpoint, stationary=stationary
    )


def _frame_times(series: dict) -> np.ndarray:
    """Common frame times (s from the first frame) after each camera's clock offset."""
    lengths = {c: len(s) for c, s in series.items()}
    if len(set(lengths.values())) != 1:
        raise ConfigurationError(
            f"cameras have different numbers of images: {lengths}; every camera needs "
            "one image per frame (remove extra shots or missing ones)"
        )
    times = {c: s.times for c, s in series.items()}
    first = next(iter(times.values()))
    if np.isnat(first).any():
        log.warning(
            "camera %s: some images carry no EXIF time; frames are timed by their index "
            "(1 s apart): align the test log by hand",
            next(iter(times)),
        )
        return np.arange(len(first), dtype=float)
    t0 = first[0]
    ref = (first - t0) / np.timedelta64(1, "s")
    step = float(np.median(np.diff(ref))) if ref.size > 1 else np.inf
    for c, t in times.items():
        if np.isnat(t).any():
            continue
        lag = np.abs((t - t0) / np.timedelta64(1, "s") - ref)
        if lag.max() > 0.5 * step:
            raise ConfigurationError(
                f"camera {c!r} is {lag.max():.1f} s off the first camera's clock; "
                "set its clock_offset in the configuration"
            )
    return ref


def run_config(
    path, *, workers: int = 1, scheduler: str | None = None, progress: bool = True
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
    """
    import copy

    rc = load_config(path)
    test = rc.test
    if not progress:
        test.tracker = copy.copy(test.tracker)
        test.tracker.progress = False
    times = _frame_times(rc.series)
    images = {c: s.paths for c, s in rc.series.items()}
    if int(workers) != workers or workers < 1:
        raise ConfigurationError(f"workers must be an integer >= 1; got {workers!r}")
    kwargs = {"times": times, "stationary": rc.stationary, "checkpoint": rc.checkpoint}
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
    return m.to_netcdf(rc.output)


# =====================================================================================
# stereotriax calibrate CONFIG.toml: the [calibration] section
# =====================================================================================
#
# Example (paths relative to the configuration file)::
#
#     [calibration]
#     output = "cameras.json"          # the cameras file `stereotriax run` reads
#     report = "calibration-report"    # folder of the calibration report
#     cell_outer_radius = 133.0        # mm: every camera centre must lie outside it
#     rms_threshold = 0.5              # px: refuse a camera whose reprojection RMS is above
#     distortion = "none"              # "none", "k1", "k1k2" or "brown" (default for cameras)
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

_CAL_KEYS = {
    "perspective_correction",
    "output",
    "report",
    "cell_outer_radius",
    "rms_threshold",
    "distortion",
    "min_points",
    "sheet",
    "grid",
    "cameras",
}
_CAL_CAMERA_KEYS = {"name", "photos", "distortion", "intrinsics"}
_CAL_INTRINSICS_KEYS = {"images", "pattern", "columns", "rows", "spacing", "flags"}
_IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp"}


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


def _image_list(value, where: str, root: Path) -> list[Path]:
    """Image files from a path, folder or glob pattern (or a list of them), sorted."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(isinstance(v, str) for v in items):
        raise ConfigurationError(f"{where} must be a path or a list of paths; got {value!r}")
    out = []
    for item in items:
        p = root / item
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in _IMAGE_SUFFIXES)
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


def _positive_number(table: dict, key: str, where: str, default: float) -> float:
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise ConfigurationError(f"{where}.{key} must be a positive number; got {v!r}")
    return float(v)


def load_calibration_config(path) -> CalibrationConfig:
    """Read and check a calibration configuration; every error names the key at fault."""
    import dataclasses

    from stereotriax.sheet import CalibrationSheet, read_sheet_csv, sheet_csv_parameters
    from stereotriax.targets import TargetGrid

    path = Path(path)
    cfg = io.read_config(path)
    root = path.parent
    check_keys(cfg, {"calibration"}, "the calibration configuration")
    cal = _need(cfg, "calibration", "the calibration configuration", dict)
    check_keys(cal, _CAL_KEYS, "[calibration]")
    output = root / cal.get("output", "cameras.json")
    report = root / cal.get("report", "calibration-report")
    if "cell_outer_radius" not in cal:
        raise ConfigurationError(
            "[calibration] needs 'cell_outer_radius' (mm, the cell's outer radius: every "
            "camera must lie outside the cell)"
        )
    radius = _positive_number(cal, "cell_outer_radius", "[calibration]", 1.0)
    rms = _positive_number(cal, "rms_threshold", "[calibration]", 0.5)
    min_points = cal.get("min_points", 30)
    if isinstance(min_points, bool) or not isinstance(min_points, int) or min_points < 6:
        raise ConfigurationError(
            f"[calibration].min_points must be an integer >= 6; got {min_points!r}"
        )
    distortion = cal.get("distortion", "none")
    choices = ("none", "k1", "k1k2", "brown")
    if distortion not in choices:
        raise ConfigurationError(
            f"[calibration].distortion must be one of {choices}; got {distortion!r}"
        )

    sheet = _need(cal, "sheet", "[calibration]", dict)
    fields = {f.name for f in dataclasses.fields(CalibrationSheet)}
    if "csv" in sheet:
        check_keys(sheet, {"csv"}, "[calibration.sheet] (with csv, no other key)")
        csv_path = root / _need(sheet, "csv", "[calibration.sheet]", str)
        known = read_sheet_csv(csv_path)
        with open(csv_path, encoding="utf-8") as fh:
            first = fh.readline()
        name = first[1:].strip() if first.startswith("#") else csv_path.name
        dot = sheet_csv_parameters(csv_path).get("dot_diameter_mm")
    else:
        check_keys(sheet, fields, "[calibration.sheet] (csv = 'sheet.csv', or these)")
        s = _build(CalibrationSheet, sheet, "calibration.sheet")
        known, name, dot = s.known_xyz(), s.name, s.dot_diameter
    grid_opts = dict(cal.get("grid", {}))
    if "csv" not in sheet:  # the sheet's own reference colours unless stated
        grid_opts.setdefault("row_colour", s.row_colour)
        grid_opts.setdefault("column_colour", s.column_colour)
    grid = _build(TargetGrid, grid_opts, "calibration.grid")

    cams_cfg = _need(cal, "cameras", "[calibration]", list)
    if not cams_cfg:
        raise ConfigurationError("[calibration] needs at least one [[calibration.cameras]]")
    cameras = {}
    for j, c in enumerate(cams_cfg):
        where = f"calibration.cameras[{j}]"
        check_keys(c, _CAL_CAMERA_KEYS, where)
        cname = _need(c, "name", where, str)
        if cname in cameras:
            raise ConfigurationError(f"{where}: camera {cname!r} is listed twice")
        photos = _image_list(_need(c, "photos", where), f"{where}.photos", root)
        dist = c.get("distortion", distortion)
        if dist not in choices:
            raise ConfigurationError(f"{where}.distortion must be one of {choices}; got {dist!r}")
        intr = None
        if "intrinsics" in c:
            iw = f"{where}.intrinsics"
            it = c["intrinsics"]
            check_keys(it, _CAL_INTRINSICS_KEYS, iw)
            pattern = it.get("pattern", "chessboard")
            if pattern not in ("chessboard", "circles", "asymmetric_circles"):
                raise ConfigurationError(
                    f"{iw}.pattern must be 'chessboard', 'circles' or 'asymmetric_circles'; "
                    f"got {pattern!r}"
                )
            intr = {
                "images": _image_list(_need(it, "images", iw), f"{iw}.images", root),
                "pattern": (
                    pattern,
                    (int(_need(it, "columns", iw, int)), int(_need(it, "rows", iw, int))),
                    _positive_number(it, "spacing", iw, 25.0),
                ),
                "flags": tuple(it.get("flags", ("fix_aspect_ratio",))),
            }
        cameras[cname] = {"photos": photos, "distortion": dist, "intrinsics": intr}
    correct = cal.get("perspective_correction", True)
    if not isinstance(correct, bool):
        raise ConfigurationError(
            f"[calibration].perspective_correction must be true or false; got {correct!r}"
        )
    if correct and dot is None:
        raise ConfigurationError(
            "[calibration] perspective_correction needs the dot diameter: the sheet CSV's "
            "header has no dot_diameter_mm; give the sheet's parameters instead of csv, or "
            "set perspective_correction = false"
        )
    return CalibrationConfig(
        known_xyz=known, dot_diameter=dot if correct else None, sheet_name=name, grid=grid,
        cameras=cameras, output=output, report=report, cell_outer_radius=radius,
        rms_threshold=rms, min_points=int(min_points),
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
        ``{"cameras": Path, "report": Path, "results": {name: SheetCalibration}}``.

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

    cc = load_calibration_config(path)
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
            c["photos"], cc.known_xyz, name=name, grid=cc.grid, intrinsics=intrinsics,
            distortion=c["distortion"], min_points=cc.min_points, dot_diameter=cc.dot_diameter,
        )  # fmt: skip
        r = results[name]
        log.info(
            "camera %s: RMS %.3f px over %d targets, %.1f mm from the cell axis",
            name, r.rms_px, r.n_points, r.distance_from_axis,
        )  # fmt: skip
    problems = cal.calibration_problems(
        results, rms_threshold=cc.rms_threshold, cell_outer_radius=cc.cell_outer_radius
    )
    settings = {
        "sheet": cc.sheet_name,
        "rms_threshold_px": cc.rms_threshold,
        "cell_outer_radius_mm": cc.cell_outer_radius,
    }
    cal.write_calibration_report(cc.report, results, problems=problems, settings=settings)
    if problems:
        raise CalibrationError(
            "calibration refused (report in " + str(cc.report) + "):\n  " + "\n  ".join(problems)
        )
    facts = {n: {**r.facts(), "sheet": cc.sheet_name} for n, r in results.items()}
    io.save_cameras(cc.output, {n: r.camera for n, r in results.items()}, calibration=facts)
    return {"cameras": cc.output, "report": cc.report, "results": results}
