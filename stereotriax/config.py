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
    kwargs["restart"] = bool(restart)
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
