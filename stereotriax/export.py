"""Tidy CSV files of a results file, for spreadsheet users: ``stereotriax export``.

One row per observation, one column per variable, the unit in every header
(``x [mm]``, ``eps_a [1]``; strain is a fraction, compression positive):

* ``points.csv``: ``time, face, target, row, col`` then ``x, y, z, miss_distance,
  expected_miss`` (mm) and ``status`` (``STATUS["triangulation"]`` meaning as text);
* ``element_strains.csv``: ``time, face, element, row, col, Y0, theta0`` then the
  element strains and their ``status``;
* ``global_strains.csv``: per time, the face-averaged local strains
  (``local_*``), the regression axial strain over ``H`` and over the middle third
  (``eps_a_regression_whole``, ``eps_a_regression_middle_third``), and the test
  log's quantities and global strains (``global_*``) when the run had a log;
* ``stiffness.csv``: per time, ``E_sec`` and the strain increment of each strain
  source (``local_whole``, ``local_middle_third``, ``external``), ``q`` increment,
  ``nu_sec``;
* ``degradation.csv``: the degradation curve's bins per source.

A run with the uncertainty (``[test] uncertainty``) adds each quantity's standard
uncertainty beside it, ``<name>_random_error`` and ``<name>_systematic_error`` in the
quantity's unit (docs/uncertainty.md). Files whose data the results lack are not
written.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

__all__ = ["export_csv"]

log = logging.getLogger(__name__)


def _header(name: str, var: xr.DataArray) -> str:
    units = var.attrs.get("units")
    return f"{name} [{units}]" if units else name


def _flags_as_text(var: xr.DataArray) -> np.ndarray:
    meanings = var.attrs.get("flag_meanings", "").split()
    values = np.asarray(var.values)
    if not meanings:
        return values
    lookup = np.asarray([*meanings, "unknown"], dtype=object)
    idx = np.where((values >= 0) & (values < len(meanings)), values, len(meanings))
    return lookup[idx.astype(int)]


def _tidy(ds: xr.Dataset, dims: tuple[str, ...], *, prefix: str = "") -> pd.DataFrame:
    """Flatten the variables of ``ds`` over exactly ``dims`` into columns."""
    ds = ds.transpose(*dims, ...)
    index = pd.MultiIndex.from_product([ds[d].values for d in dims], names=list(dims))
    cols = {}
    for name, var in ds.variables.items():
        if name in dims or set(var.dims) - set(dims) or not var.dims:
            continue
        full = var.transpose(*[d for d in dims if d in var.dims])
        arr = np.broadcast_to(
            full.values.reshape([ds.sizes[d] if d in var.dims else 1 for d in dims]),
            [ds.sizes[d] for d in dims],
        )
        values = arr.reshape(-1)
        if "flag_meanings" in var.attrs:
            values = _flags_as_text(xr.DataArray(values, attrs=var.attrs))
            cols[f"{prefix}{name}"] = values
        else:
            cols[_header(f"{prefix}{name}", var)] = values
    frame = pd.DataFrame(cols, index=index).reset_index()
    if "time" in frame:
        frame = frame.rename(columns={"time": _time_header(ds)})
    return frame


def _time_header(ds: xr.Dataset) -> str:
    """``time [s]`` for seconds, ``time`` for date-times (ISO 8601 in the file)."""
    return "time" if np.issubdtype(ds["time"].dtype, np.datetime64) else "time [s]"


def _time_table(m) -> pd.DataFrame | None:
    parts = []
    if m.average is not None:
        avg = m.average
        reg = avg["eps_a_regression"]
        one = avg.drop_vars("eps_a_regression")
        one = one.drop_dims([d for d in one.dims if d != "time"], errors="ignore")
        frame = _tidy(one, ("time",), prefix="local_")
        for dom in reg["domain"].values:
            frame[_header(f"eps_a_regression_{dom}", reg)] = reg.sel(domain=dom).values
            for part in ("random", "systematic"):  # its standard uncertainty, when run
                err = avg.get(f"eps_a_regression_{part}_error")
                if err is not None:
                    name = f"eps_a_regression_{dom}_{part}_error"
                    frame[_header(name, err)] = err.sel(domain=dom).values
        parts.append(frame)
    if m.global_strains is not None:
        gs = m.global_strains
        frame = _tidy(gs, ("time",), prefix="global_")
        parts.append(frame.drop(columns=frame.columns[0]) if parts else frame)
    if not parts:
        return None
    return pd.concat(parts, axis=1)


def _stiffness_table(m) -> pd.DataFrame | None:
    st = m.stiffness
    if st is None:
        return None
    frame = pd.DataFrame({_time_header(st): st["time"].values})
    errors = ("E_sec_random_error", "E_sec_systematic_error")
    if "E_sec" in st:
        for src in st["source"].values:
            for name in ("E_sec", "eps_a", *(e for e in errors if e in st)):
                frame[_header(f"{name}_{src}", st[name])] = st[name].sel(source=src).values
            frame[f"status_{src}"] = _flags_as_text(st["status"].sel(source=src))
        frame[_header("q_increment", st["q"])] = st["q"].values
    for name in ("nu_sec", "nu_sec_random_error", "nu_sec_systematic_error"):
        if name in st:
            frame[_header(name, st[name])] = st[name].values
    return frame


def export_csv(results, out_dir=None) -> list[Path]:
    """Write tidy CSV files of a results file (or a Measurement).

    Parameters
    ----------
    results : path or stereotriax.rig.Measurement
        A results file written by ``stereotriax run`` (netCDF), or a Measurement.
    out_dir
        Folder for the CSV files (created); default ``<results stem>_csv`` beside the
        file (required when ``results`` is a Measurement).

    Returns
    -------
    list of pathlib.Path
        The files written (see the module's docstring for their columns).
    """
    from stereotriax.rig import Measurement

    if isinstance(results, Measurement):
        m = results
        if out_dir is None:
            raise ValueError("out_dir is required when results is a Measurement")
    else:
        path = Path(results)
        m = Measurement.open(path)
        if out_dir is None:
            out_dir = path.with_name(f"{path.stem}_csv")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = {
        "points.csv": _tidy(m.points, ("time", "face", "target")),
        "element_strains.csv": _tidy(m.strains, ("time", "face", "element")),
        "global_strains.csv": _time_table(m),
        "stiffness.csv": _stiffness_table(m),
        "degradation.csv": None
        if m.degradation is None
        else _tidy(m.degradation, ("source", "bin")),
    }
    written = []
    for name, frame in tables.items():
        if frame is None:
            log.info("export: no %s (the results hold no such data)", name)
            continue
        path = out / name
        frame.to_csv(path, index=False)
        written.append(path)
    return written
