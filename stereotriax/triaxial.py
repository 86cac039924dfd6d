"""Triaxial test analysis: the test log, global strains, stresses, stiffness, Poisson's ratio.

Sign convention
---------------
Strains are fractions, **compression positive** (soil mechanics): axial shortening,
volume decrease (water expelled) and radial contraction are positive; a specimen
that bulges under undrained compression has a *negative* radial strain. The test log
uses: ``ram_displacement`` (mm) downward positive (shortening the specimen),
``volume_change`` (mm3) positive when water leaves the specimen, ``axial_load`` (kN)
the deviator force measured on the specimen, pressures in kPa.

Formulas (paper Eq. 7 corrected; the Algorithms page of the documentation)
--------------------------------------------------------------------------
* ``eps_a = (H0 - H)/H0``, ``eps_v = (V0 - V)/V0``,
  ``eps_r = 1 - sqrt((1 - eps_v)/(1 - eps_a))`` (the paper prints Eq. 7 without the
  ``1 -``), corrected area ``A = A0 (1 - eps_v)/(1 - eps_a)``;
* ``q = F / A``, ``sigma3' = sigma_cell - u``, ``sigma1' = sigma3' + q``,
  ``p' = (sigma1' + 2 sigma3')/3``;
* ``E_sec = (q - q0)/(eps_a - eps_a0)`` from the start of the stage; undrained
  ``G = E/3``, ``gamma = 1.5 eps_a``;
* modified hyperbola ``E/E0 = 1/(1 + (eps/eps_ref)^a)``.
"""

from __future__ import annotations

import itertools
import logging
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax._validation import check_choice
from stereotriax.vocabulary import STATUS, annotate

__all__ = [
    "LOG_COLUMNS",
    "HyperbolaFit",
    "align",
    "degradation_curve",
    "fit_modified_hyperbola",
    "global_strains",
    "loading_branches",
    "modified_hyperbola",
    "modulus_at",
    "p_eff",
    "poisson_ratio",
    "q",
    "read_test_log",
    "secant_modulus",
    "tangent_modulus",
    "undrained_shear",
]

logger = logging.getLogger(__name__)

#: The test-log variables read by :func:`read_test_log`, with their expected units.
LOG_COLUMNS: dict[str, str] = {
    "axial_load": "kN",
    "ram_displacement": "mm",
    "cell_pressure": "kPa",
    "pore_pressure": "kPa",
    "volume_change": "mm3",
}
_SA = STATUS["alignment"]
_SM = STATUS["modulus"]
_MEASURES = ("nominal", "log")


# --------------------------------------------------------------------------------------
# the test log
# --------------------------------------------------------------------------------------


def _time_seconds(t: np.ndarray, origin=None) -> np.ndarray:
    """Float seconds from ``origin`` (default the first value) for float or datetime64."""
    t = np.asarray(t)
    if np.issubdtype(t.dtype, np.datetime64):
        o = t[0] if origin is None else origin
        return (t - o) / np.timedelta64(1, "s")
    if not np.issubdtype(t.dtype, np.number):
        raise TypeError(f"times must be numeric seconds or datetime64; got dtype {t.dtype}")
    return t.astype(np.float64)


def _time_attrs(t: np.ndarray) -> dict[str, str]:
    """CF attributes of a time coordinate (datetime64 carries its own unit)."""
    if np.issubdtype(np.asarray(t).dtype, np.datetime64):
        return {"long_name": "time"}
    return {"long_name": "time", "units": "s"}


def _check_increasing(name: str, t: np.ndarray) -> None:
    s = _time_seconds(t) if np.asarray(t).size else np.asarray(t, float)
    if not np.isfinite(s).all():
        raise ValueError(f"{name} contains NaN/NaT times; drop those rows first")
    bad = np.flatnonzero(np.diff(s) <= 0)
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"{name} must be strictly increasing; it goes from {t[k]!r} to {t[k + 1]!r} "
            f"at position {k + 1} ({bad.size} such steps). Sort it or drop duplicates"
        )


def read_test_log(
    source: str | PathLike | pd.DataFrame,
    *,
    columns: Mapping[str, str | None] | None = None,
    **read_csv_kwargs,
) -> xr.Dataset:
    """Read a triaxial test log from a CSV file or a pandas DataFrame.

    Parameters
    ----------
    source : path or pandas.DataFrame
        CSV (read with :func:`pandas.read_csv`, extra keyword arguments passed on) or a
        DataFrame, one row per logged sample.
    columns : mapping, optional
        Our name -> the column's name in ``source``, for ``"time"`` and the names of
        :data:`LOG_COLUMNS`; unmapped names are looked up as they are. Map a name to
        ``None`` when the log does not record it. Values must already be in the units
        of :data:`LOG_COLUMNS` (kN, mm, kPa, mm3) and the time in seconds (numbers) or
        date-times.

    Returns
    -------
    xr.Dataset over ``time``
        ``axial_load`` (kN), ``ram_displacement`` (mm), ``cell_pressure``,
        ``pore_pressure`` (kPa), ``volume_change`` (mm3) as recorded, and ``elapsed``
        (s since the first sample). ``time`` is float seconds or datetime64.

    Raises
    ------
    ValueError
        A mapped column is missing (the message lists the columns found), a value is
        not numeric, or time is not strictly increasing.
    """
    if isinstance(source, pd.DataFrame):
        frame = source
    elif isinstance(source, (str, PathLike)):
        frame = pd.read_csv(source, **read_csv_kwargs)
    else:
        raise TypeError(
            f"source must be a CSV path or a pandas DataFrame; got {type(source).__name__}"
        )
    mapping: dict[str, str | None] = {"time": "time", **{k: k for k in LOG_COLUMNS}}
    if columns is not None:
        unknown = set(columns) - set(mapping)
        if unknown:
            raise ValueError(
                f"columns has unknown keys {sorted(unknown)}; valid keys are {sorted(mapping)}"
            )
        mapping.update(columns)
    if mapping["time"] is None:
        raise ValueError("columns['time'] cannot be None: the log needs a time column")
    wanted = {k: v for k, v in mapping.items() if v is not None}
    missing = {k: v for k, v in wanted.items() if v not in frame.columns}
    if missing:
        raise ValueError(
            f"the test log lacks the columns {missing} (our name: its column); found "
            f"{list(frame.columns)}. Pass columns={{our_name: 'its column'}} or map a "
            "quantity that was not recorded to None"
        )
    if len(frame) < 2:
        raise ValueError(
            f"the test log has {len(frame)} row(s); it needs at least two samples to "
            "interpolate between (check the file or the CSV options)"
        )
    t = frame[wanted["time"]].to_numpy()
    if t.dtype == object:
        try:
            t = pd.to_datetime(frame[wanted["time"]]).to_numpy()
        except (ValueError, TypeError) as exc:
            raise ValueError("the time column is neither numeric seconds nor dates") from exc
    if np.issubdtype(t.dtype, np.datetime64):
        t = t.astype("datetime64[ns]")
    elif np.issubdtype(t.dtype, np.number):
        t = t.astype(np.float64)
    else:
        raise ValueError(f"the time column has dtype {t.dtype}; need seconds or dates")
    _check_increasing("the log's time", t)
    data = {}
    for name, col in wanted.items():
        if name == "time":
            continue
        try:
            data[name] = ("time", pd.to_numeric(frame[col]).to_numpy(dtype=np.float64))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"column {col!r} ({name}) is not numeric") from exc
        if np.isinf(data[name][1]).any():
            raise ValueError(
                f"column {col!r} ({name}) contains inf (rows "
                f"{np.flatnonzero(np.isinf(data[name][1]))[:10].tolist()}); replace "
                "overflowed or invalid readings with NaN (an empty cell) first"
            )
    data["elapsed"] = ("time", _time_seconds(t))
    ds = xr.Dataset(data, coords={"time": ("time", t, _time_attrs(t))})
    ds.attrs["source"] = str(source) if not isinstance(source, pd.DataFrame) else "DataFrame"
    return annotate(ds)


def align(log: xr.Dataset, times, *, max_gap: float | None = None) -> xr.Dataset:
    """Interpolate the test log linearly to photo times.

    Parameters
    ----------
    log : xr.Dataset
        A test log over ``time`` (:func:`read_test_log`).
    times : array-like, xr.DataArray or xr.Dataset
        Photo times (same kind as the log's: float seconds or datetime64), strictly
        increasing; a Dataset's ``time`` coordinate is used.
    max_gap : float, optional
        Longest log interval (s) to interpolate across; default ten times the median
        log interval. Photo times inside a longer gap get NaN and status ``gap``.

    Returns
    -------
    xr.Dataset over ``time`` (the photo times)
        The log's float variables interpolated, ``status`` (``STATUS["alignment"]``:
        ok, outside_log = NaN beyond the log's span, gap = NaN inside a long gap).

    Raises
    ------
    ValueError
        Photo times not strictly increasing, or of a different kind than the log's.
    """
    if not isinstance(log, xr.Dataset) or "time" not in log.dims:
        raise TypeError("log must be an xarray.Dataset over 'time' (see read_test_log)")
    if isinstance(times, xr.Dataset):
        times = times["time"]
    tp = np.asarray(times.values if isinstance(times, xr.DataArray) else times)
    if tp.ndim != 1:
        raise ValueError(f"times must be one-dimensional; got shape {tp.shape}")
    tl = np.asarray(log["time"].values)
    dt_log = np.issubdtype(tl.dtype, np.datetime64)
    if dt_log != np.issubdtype(tp.dtype, np.datetime64):
        raise TypeError(
            "times and the log's time must both be datetime64 or both float seconds; "
            f"got {tp.dtype} and {tl.dtype}"
        )
    _check_increasing("times", tp)
    _check_increasing("the log's time", tl)
    origin = tl[0] if dt_log else 0.0
    sl = _time_seconds(tl, origin if dt_log else None) if dt_log else tl.astype(float)
    sp = _time_seconds(tp, origin) if dt_log else tp.astype(float)
    steps = np.diff(sl)
    if max_gap is None:
        max_gap = 10.0 * float(np.median(steps)) if steps.size else np.inf
    elif not float(max_gap) > 0:
        raise ValueError(f"max_gap must be a positive time in seconds (or inf); got {max_gap!r}")
    status = np.full(sp.shape, _SA.ok, dtype=np.int8)
    outside = (sp < sl[0]) | (sp > sl[-1])
    status[outside] = _SA.outside_log
    k = np.clip(np.searchsorted(sl, sp, side="right") - 1, 0, max(sl.size - 2, 0))
    if steps.size:
        exact = (sl[k] == sp) | (sl[k + 1] == sp)  # a logged row: no gap (the last too)
        gap = (steps[k] > max_gap) & ~outside & ~exact
        status[gap] = _SA.gap
    bad = status != _SA.ok
    if bad.any():
        logger.warning(
            "%d of %d photo times lie outside the log or in a gap > %g s",
            int(bad.sum()),
            sp.size,
            max_gap,
        )
    out = {}
    for name, var in log.data_vars.items():
        if var.dims != ("time",) or not np.issubdtype(var.dtype, np.floating):
            continue
        v = np.interp(sp, sl, var.values)
        out[name] = ("time", np.where(bad, np.nan, v), var.attrs)
    out["status"] = ("time", status)
    tattrs = dict(times.attrs) if isinstance(times, xr.DataArray) else _time_attrs(tp)
    ds = xr.Dataset(
        out, coords={"time": ("time", tp, tattrs)}, attrs={**log.attrs, "max_gap": max_gap}
    )
    return annotate(ds, status=_SA)


# --------------------------------------------------------------------------------------
# global strains and stresses
# --------------------------------------------------------------------------------------


def _require(ds: xr.Dataset, names, what: str) -> None:
    missing = [n for n in names if n not in ds]
    if missing:
        raise ValueError(f"{what} needs the variables {missing}; the Dataset has {list(ds)}")


def _positive(name: str, value) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive length in mm; got {value!r}")
    return v


def global_strains(log: xr.Dataset, *, H0: float, D0: float, reference=0) -> xr.Dataset:
    """Global strains, corrected area and stresses from the test log.

    Parameters
    ----------
    log : xr.Dataset
        Test log over ``time`` with ``ram_displacement`` (mm), ``volume_change``
        (mm3) and, for stresses, ``axial_load`` (kN) or ``deviator_stress`` (kPa, used
        as ``q`` when there is no ``axial_load``), ``cell_pressure`` and
        ``pore_pressure`` (kPa).
    H0, D0 : float
        Specimen height and diameter (mm) at the reference (the stage start).
    reference : int
        Time index of the stage start: displacements and volume change count from it.

    Returns
    -------
    xr.Dataset over ``time``
        ``eps_a``, ``eps_v``, ``eps_r`` (1, compression positive), ``area_corrected``
        (mm2), and where the log has them ``q``, ``sigma3_eff``, ``sigma1_eff``,
        ``p_eff`` (kPa).

    Notes
    -----
    ``eps_a = (H0 - H)/H0``, ``eps_v = (V0 - V)/V0``,
    ``eps_r = 1 - sqrt((1 - eps_v)/(1 - eps_a))`` (paper Eq. 7, whose printed form
    lacks ``1 -``), ``A = A0 (1 - eps_v)/(1 - eps_a)``, ``q = F/A``,
    ``p' = (sigma1' + 2 sigma3')/3``.

    Examples
    --------
    >>> log = xr.Dataset({"ram_displacement": ("time", [0.0, 15.0]),
    ...                   "volume_change": ("time", [0.0, 0.0])}, coords={"time": [0, 1]})
    >>> gs = global_strains(log, H0=150, D0=75)
    >>> round(float(gs.eps_r[1]), 6)  # undrained: 1 - 1/sqrt(0.9)
    -0.054093
    """
    _require(log, ("ram_displacement", "volume_change"), "global_strains")
    h0 = _positive("H0", H0)
    d0 = _positive("D0", D0)
    a0 = np.pi * d0**2 / 4.0
    v0 = a0 * h0
    ram = log["ram_displacement"].values.astype(float)
    dv = log["volume_change"].values.astype(float)
    eps_a = (ram - ram[reference]) / h0
    eps_v = (dv - dv[reference]) / v0
    with np.errstate(invalid="ignore"):
        eps_r = 1.0 - np.sqrt((1.0 - eps_v) / (1.0 - eps_a))
    area = a0 * (1.0 - eps_v) / (1.0 - eps_a)
    out = {
        "eps_a": ("time", eps_a),
        "eps_v": ("time", eps_v),
        "eps_r": ("time", eps_r),
        "area_corrected": ("time", area),
    }
    if "axial_load" in log:
        out["q"] = ("time", q(log["axial_load"].values, area))
    elif "deviator_stress" in log:  # a log that records q itself (kPa)
        out["q"] = ("time", log["deviator_stress"].values.astype(float))
    if "cell_pressure" in log and "pore_pressure" in log:
        s3 = log["cell_pressure"].values - log["pore_pressure"].values
        out["sigma3_eff"] = ("time", s3)
        if "q" in out:
            qq = out["q"][1]
            out["sigma1_eff"] = ("time", s3 + qq)
            out["p_eff"] = ("time", p_eff(s3 + qq, s3))
    ds = xr.Dataset(out, coords={"time": log["time"]}, attrs={"H0": h0, "D0": d0})
    ds = annotate(ds)
    for v in ("eps_a", "eps_v", "eps_r"):
        ds[v].attrs["description"] = "global (ram and volume), compression positive"
    return ds


def q(axial_load, area):
    """Deviator stress (kPa) from the deviator force (kN) and the area (mm2).

    Examples
    --------
    >>> float(q(1.0, 1000.0))
    1000.0
    """
    area = np.asarray(area, dtype=float)
    with np.errstate(invalid="ignore"):
        if np.any(area <= 0) or np.isinf(area).any():
            raise ValueError(
                "area must be a positive finite cross-section in mm2 (NaN where unknown); "
                f"got min {np.nanmin(area)!r}"
            )
    return np.asarray(axial_load, dtype=float) * 1e6 / area


def p_eff(sigma1_eff, sigma3_eff):
    """Mean effective stress ``p' = (sigma1' + 2 sigma3')/3`` (same unit as inputs)."""
    return (np.asarray(sigma1_eff, float) + 2.0 * np.asarray(sigma3_eff, float)) / 3.0


# --------------------------------------------------------------------------------------
# stiffness
# --------------------------------------------------------------------------------------


def _q_eps(q_or_ds, eps_a):
    """Return (q, eps_a, time coord or None) from a Dataset or two arrays."""
    if isinstance(q_or_ds, xr.Dataset):
        if eps_a is not None:
            raise TypeError("pass either a Dataset with q and eps_a, or q and eps_a arrays")
        _require(q_or_ds, ("q", "eps_a"), "the modulus")
        if q_or_ds["q"].ndim != 1 or q_or_ds["eps_a"].ndim != 1:
            raise ValueError("q and eps_a must be one-dimensional (over time)")
        return q_or_ds["q"].values, q_or_ds["eps_a"].values, q_or_ds["q"].dims[0], q_or_ds
    if eps_a is None:
        raise TypeError("eps_a is required when q is an array")
    qa = np.asarray(q_or_ds, dtype=float)
    ea = np.asarray(eps_a, dtype=float)
    if qa.ndim != 1 or qa.shape != ea.shape:
        raise ValueError(
            f"q and eps_a must be 1-D of the same length; got {qa.shape} and {ea.shape}"
        )
    dim = q_or_ds.dims[0] if isinstance(q_or_ds, xr.DataArray) else "time"
    src = q_or_ds if isinstance(q_or_ds, xr.DataArray) else None
    return qa, ea, dim, src


def _coords_of(src, dim):
    if src is not None and dim in src.coords:
        return {dim: src[dim]}
    return {}


def secant_modulus(
    q_or_ds, eps_a=None, *, start: int = 0, start_frames: int = 1, min_strain: float = 1e-7
):
    """Secant Young's modulus from the start of the stage.

    Parameters
    ----------
    q_or_ds : xr.Dataset or array-like
        A Dataset with ``q`` (kPa) and ``eps_a`` (1) over ``time``, or ``q`` itself.
    eps_a : array-like, optional
        Axial strain, compression positive, when ``q_or_ds`` is an array.
    start : int
        Index of the stage start (the reference of both q and strain).
    start_frames : int
        Frames at rest averaged for that reference: ``q0`` and ``eps_a0`` are the means
        (NaN skipped) over frames ``start`` to ``start + start_frames - 1``, as a
        laboratory zeroes a local transducer over several readings. The reference's
        own measurement error, which enters every later increment, shrinks as
        ``1/sqrt(start_frames)``. Default 1: the frame ``start`` alone.
    min_strain : float
        Strain increments smaller than this give NaN (status strain_too_small).

    Returns
    -------
    xr.Dataset over ``time``
        ``E_sec`` (MPa) ``= (q - q0)/(eps_a - eps_a0)/1000``, ``eps_a`` (the strain
        increment from the start), ``q`` (kPa, increment), ``status``
        (``STATUS["modulus"]``); attributes ``start`` and ``start_frames``.

    Raises
    ------
    ValueError
        A ``start_frames`` that is not an integer >= 1, or frames beyond the series.
    """
    qa, ea, dim, src = _q_eps(q_or_ds, eps_a)
    window = _reference_window(start, start_frames, qa.size, names=("start", "start_frames"))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window: NaN, flagged
        dq = qa - np.nanmean(qa[window])
        de = ea - np.nanmean(ea[window])
    status = np.full(qa.shape, _SM.ok, dtype=np.int8)
    small = ~(np.abs(de) >= min_strain)
    status[small] = _SM.strain_too_small
    missing = ~(np.isfinite(dq) & np.isfinite(de))
    status[missing] = _SM.missing
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(status == _SM.ok, dq / de / 1000.0, np.nan)
    ds = xr.Dataset(
        {"E_sec": (dim, e), "eps_a": (dim, de), "q": (dim, dq), "status": (dim, status)},
        coords=_coords_of(src, dim),
        attrs={"start": int(start), "start_frames": int(start_frames)},
    )
    return annotate(ds, status=_SM)


def _reference_window(start, frames, n: int, *, names=("reference", "reference_frames")) -> slice:
    """The frames ``start .. start + frames - 1`` of a series of ``n``, checked.

    Parameters
    ----------
    start, frames
        First frame of the reference and how many frames it averages.
    n : int
        Frames in the series.
    names : (str, str)
        The caller's names of ``start`` and ``frames``, for the messages.

    Returns
    -------
    slice

    Raises
    ------
    ValueError
        ``frames`` not an integer >= 1, ``start`` not an index of the series, or the
        window running past its last frame.
    """
    s_name, f_name = names
    if isinstance(frames, bool) or not isinstance(frames, int | np.integer) or frames < 1:
        raise ValueError(
            f"{f_name} must be an integer >= 1 (frames at rest averaged for the "
            f"reference); got {frames!r}"
        )
    if isinstance(start, bool) or not isinstance(start, int | np.integer) or not 0 <= start < n:
        raise ValueError(f"{s_name} must be a frame index in [0, {n}); got {start!r}")
    if start + frames > n:
        raise ValueError(
            f"{f_name}={frames} frames from {s_name}={start} run past the last of the {n} "
            f"frames; give at most {n - start}"
        )
    return slice(int(start), int(start + frames))


def tangent_modulus(q_or_ds, eps_a=None, *, n: int = 5):
    """Tangent Young's modulus by a centred ``n``-point linear regression of q on eps_a.

    Parameters
    ----------
    q_or_ds, eps_a
        As in :func:`secant_modulus`.
    n : int
        Odd window length (>= 3).

    Returns
    -------
    xr.Dataset over ``time``
        ``E_tan`` (MPa), NaN within ``n // 2`` of the ends or where the window's strain
        does not vary; ``status``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3 or n % 2 == 0:
        raise ValueError(f"n must be an odd integer >= 3; got {n!r}")
    qa, ea, dim, src = _q_eps(q_or_ds, eps_a)
    e = np.full(qa.shape, np.nan)
    status = np.full(qa.shape, _SM.missing, dtype=np.int8)
    if qa.size >= n:
        wq = np.lib.stride_tricks.sliding_window_view(qa, n)
        we = np.lib.stride_tricks.sliding_window_view(ea, n)
        de = we - we.mean(-1, keepdims=True)
        sxx = (de**2).sum(-1)
        sxy = (de * (wq - wq.mean(-1, keepdims=True))).sum(-1)
        scale = np.maximum(np.abs(we).max(-1), 1e-300)
        ok = np.isfinite(sxy) & (sxx > (1e-12 * scale) ** 2)
        h = n // 2
        with np.errstate(invalid="ignore", divide="ignore"):
            e[h:-h] = np.where(ok, sxy / sxx / 1000.0, np.nan)
        status[h:-h] = np.where(
            ok, _SM.ok, np.where(np.isfinite(sxy), _SM.strain_too_small, _SM.missing)
        )
    ds = xr.Dataset(
        {"E_tan": (dim, e), "status": (dim, status)},
        coords=_coords_of(src, dim),
        attrs={"n": int(n)},
    )
    return annotate(ds, status=_SM)


def modulus_at(secant: xr.Dataset, strain: float, *, var: str = "E_sec") -> float:
    """Modulus at a strain level on the first loading branch (e.g. Table 3 at 0.01 %).

    (The paper's Table 3 heads its second pair of columns "Case N": it is Case L.)

    Linear interpolation between the samples around the first time the strain
    increment reaches ``strain``. Returns NaN when it never does.
    """
    e = secant["eps_a"].values
    v = secant[var].values
    hit = np.flatnonzero(e >= strain)
    if hit.size == 0:
        return float("nan")
    k = int(hit[0])
    if k == 0 or e[k] == strain:
        return float(v[k])
    w = (strain - e[k - 1]) / (e[k] - e[k - 1])
    return float(v[k - 1] + w * (v[k] - v[k - 1]))


def undrained_shear(secant: xr.Dataset) -> xr.Dataset:
    """Undrained shear modulus and strain: ``G = E/3``, ``gamma = 1.5 eps_a``.

    Parameters
    ----------
    secant : xr.Dataset
        With ``E_sec`` (MPa) and ``eps_a``.

    Returns
    -------
    xr.Dataset
        ``G_sec`` (MPa) and ``gamma_u`` (1) on the same dims.
    """
    _require(secant, ("E_sec", "eps_a"), "undrained_shear")
    ds = xr.Dataset(
        {"G_sec": secant["E_sec"] / 3.0, "gamma_u": 1.5 * secant["eps_a"]},
        attrs={"note": "undrained (nu = 0.5): G = E/3, gamma = 1.5 eps_a"},
    )
    return annotate(ds)


# --------------------------------------------------------------------------------------
# Poisson's ratio
# --------------------------------------------------------------------------------------


def poisson_ratio(
    eps_a,
    eps_lateral,
    *,
    range: tuple[float, float] | None = None,
    measure: str = "nominal",
    intercept: bool = True,
) -> xr.Dataset:
    """Poisson's ratio as minus the slope of lateral against axial strain.

    Parameters
    ----------
    eps_a : array-like
        Axial strain (nominal, compression positive), any shape.
    eps_lateral : array-like or (eps_r, eps_theta)
        Lateral strain of the same shape, or a pair averaged as
        ``(eps_r + eps_theta)/2`` (the paper's Fig. 17).
    range : (low, high), optional
        Axial strain range (nominal) of the samples used; default all.
    measure : {"nominal", "log"}
        Regress the nominal strains, or their logarithmic conversions
        ``-ln(1 - eps)``. Undrained, log strains give exactly 0.5 at any strain;
        nominal strains drift (0.541 at 10 %).
    intercept : bool
        Fit an intercept (robust to an offset at the stage start) or go through 0.

    Returns
    -------
    xr.Dataset (scalars)
        ``nu``, ``nu_stderr`` (standard error of the slope), ``n_points``.
    """
    check_choice("measure", measure, _MEASURES)
    if isinstance(eps_lateral, (tuple, list)) and len(eps_lateral) == 2:
        lat = (np.asarray(eps_lateral[0], float) + np.asarray(eps_lateral[1], float)) / 2.0
    else:
        lat = np.asarray(eps_lateral, dtype=float)
    ax = np.asarray(eps_a, dtype=float)
    if ax.shape != lat.shape:
        raise ValueError(
            f"eps_a and eps_lateral must have the same shape; got {ax.shape} and {lat.shape}"
        )
    ax, lat = ax.ravel(), lat.ravel()
    use = np.isfinite(ax) & np.isfinite(lat)
    if range is not None:
        lo, hi = (float(r) for r in range)
        if not hi > lo:
            raise ValueError(f"range must be (low, high) with high > low; got {range}")
        use &= (ax >= lo) & (ax <= hi)
    x, y = ax[use], lat[use]
    if measure == "log":
        x, y = -np.log1p(-x), -np.log1p(-y)
    n = x.size
    need = 2 if intercept else 1
    if n < need:
        raise ValueError(f"poisson_ratio needs at least {need} samples in range; got {n}")
    if intercept:
        xc, yc = x - x.mean(), y - y.mean()
        sxx = float(xc @ xc)
        slope = float(xc @ yc) / sxx if sxx > 0 else np.nan
        res = yc - slope * xc
        dof = n - 2
    else:
        sxx = float(x @ x)
        slope = float(x @ y) / sxx if sxx > 0 else np.nan
        res = y - slope * x
        dof = n - 1
    se = float(np.sqrt((res @ res) / dof / sxx)) if dof > 0 and sxx > 0 else np.nan
    ds = xr.Dataset(
        {"nu": -slope, "nu_stderr": se, "n_points": n},
        attrs={"measure": measure, "range": "all" if range is None else tuple(range)},
    )
    return annotate(ds)


# --------------------------------------------------------------------------------------
# stiffness degradation
# --------------------------------------------------------------------------------------


def loading_branches(q_or_ds, eps_a=None, *, min_amplitude: float = 0.0) -> list[xr.Dataset]:
    """Split a strain history into its loading branches (strain increasing).

    Parameters
    ----------
    q_or_ds, eps_a
        As in :func:`secant_modulus`: a Dataset with ``q`` and ``eps_a`` or arrays.
    min_amplitude : float
        Reversals smaller than this strain (noise) are ignored (a zigzag filter).

    Returns
    -------
    list of xr.Dataset over ``time``
        One per loading branch, from its start (a reversal or the first sample) to its
        peak, with ``eps_a`` and ``q`` as given; feed them to :func:`degradation_curve`
        (e.g. the second and third small-strain cycles, as the paper does).
    """
    qa, ea, dim, src = _q_eps(q_or_ds, eps_a)
    ok = np.isfinite(ea)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return []
    e = ea[idx]
    # zigzag: turning points where the path reverses by more than min_amplitude
    turns = [0]
    up = None
    ext = 0
    for k in range(1, e.size):
        if up is None:
            if abs(e[k] - e[0]) > min_amplitude:
                up = e[k] > e[0]
                ext = k
            continue
        if (e[k] > e[ext]) == up and e[k] != e[ext]:
            ext = k
        elif abs(e[k] - e[ext]) > min_amplitude:
            turns.append(ext)
            up = not up
            ext = k
    turns.append(ext if up is not None else e.size - 1)
    out = []
    coords = _coords_of(src, dim)
    for a, b in itertools.pairwise(turns):
        if b > a and e[b] > e[a]:
            sl = idx[a : b + 1]
            ds = xr.Dataset(
                {"eps_a": (dim, ea[sl]), "q": (dim, qa[sl])},
                coords={k: v.isel({dim: sl}) for k, v in coords.items()},
            )
            out.append(annotate(ds))
    return out


def degradation_curve(
    stages: Sequence,
    *,
    bins_per_decade: int = 10,
    min_strain: float = 1e-6,
    max_strain: float | None = None,
) -> xr.Dataset:
    """Secant stiffness against strain on log-spaced bins, from several stages.

    Parameters
    ----------
    stages : sequence of xr.Dataset or (eps_a, q) pairs
        Each a loading stage (small-strain cycle or monotonic loading) with ``eps_a``
        (1) and ``q`` (kPa) over time, from its own start. Only the first loading
        branch of each (up to its largest strain) is used; unloading is dropped.
    bins_per_decade : int
        Number of log-spaced strain bins per decade.
    min_strain, max_strain : float
        Strain range of the bins (the upper default is the largest strain seen).

    Returns
    -------
    xr.Dataset over ``bin``
        ``eps_a`` (mean strain of the samples in the bin), ``E_sec`` (MPa, mean),
        ``E_sec_std``, ``n_points``; coordinates ``bin_lower``, ``bin_upper``. Bins
        without samples are dropped.
    """
    if isinstance(stages, xr.Dataset):
        stages = [stages]
    if len(stages) == 0:
        raise ValueError("stages is empty; pass at least one loading stage")
    if bins_per_decade < 1:
        raise ValueError(f"bins_per_decade must be >= 1; got {bins_per_decade}")
    es, ee = [], []
    for k, st in enumerate(stages):
        if isinstance(st, xr.Dataset):
            sec = secant_modulus(st)
        else:
            try:
                ea, qa = st
            except (TypeError, ValueError) as exc:
                raise TypeError(f"stages[{k}] must be a Dataset or an (eps_a, q) pair") from exc
            sec = secant_modulus(qa, ea)
        e = sec["eps_a"].values
        if not np.isfinite(e).any():
            continue
        peak = int(np.nanargmax(e))
        e = e[: peak + 1]
        v = sec["E_sec"].values[: peak + 1]
        ok = np.isfinite(v) & (e >= min_strain)
        es.append(e[ok])
        ee.append(v[ok])
    e = np.concatenate(es) if es else np.empty(0)
    v = np.concatenate(ee) if ee else np.empty(0)
    if e.size == 0:
        raise ValueError(f"no loading samples with strain >= min_strain={min_strain}")
    top = float(e.max()) if max_strain is None else float(max_strain)
    lo = np.floor(np.log10(min_strain) * bins_per_decade) / bins_per_decade
    hi = np.ceil(np.log10(top) * bins_per_decade) / bins_per_decade
    edges = 10.0 ** np.linspace(lo, hi, round((hi - lo) * bins_per_decade) + 1)
    which = np.searchsorted(edges, e, side="right") - 1
    keep = (which >= 0) & (which < edges.size - 1) & (e <= top)
    which, e, v = which[keep], e[keep], v[keep]
    nb = edges.size - 1
    cnt = np.bincount(which, minlength=nb).astype(float)
    se = np.bincount(which, e, minlength=nb)
    sv = np.bincount(which, v, minlength=nb)
    svv = np.bincount(which, v * v, minlength=nb)
    full = cnt > 0
    c = cnt[full]
    mean_v = sv[full] / c
    # one sample has no scatter to speak of: NaN, not a zero that would pose as exact
    var = np.maximum(svv[full] / c - mean_v**2, 0.0) * np.where(
        c > 1, c / np.maximum(c - 1, 1), np.nan
    )
    ds = xr.Dataset(
        {
            "eps_a": ("bin", se[full] / c),
            "E_sec": ("bin", mean_v),
            "E_sec_std": ("bin", np.sqrt(var)),
            "n_points": ("bin", c.astype(np.int64)),
        },
        coords={
            "bin_lower": ("bin", edges[:-1][full]),
            "bin_upper": ("bin", edges[1:][full]),
        },
        attrs={"bins_per_decade": int(bins_per_decade)},
    )
    return annotate(ds)


def modified_hyperbola(eps, *, E0: float, eps_ref: float, a: float):
    """Modified hyperbola ``E = E0 / (1 + (eps/eps_ref)^a)`` (Vardanega & Bolton form).

    Examples
    --------
    >>> float(modified_hyperbola(1e-3, E0=100.0, eps_ref=1e-3, a=1.0))
    50.0
    """
    e = np.abs(np.asarray(eps, dtype=float))
    return E0 / (1.0 + (e / eps_ref) ** a)


@dataclass(frozen=True, kw_only=True)
class HyperbolaFit:
    """Result of :func:`fit_modified_hyperbola`: parameters and standard errors."""

    E0: float
    eps_ref: float
    a: float
    E0_stderr: float
    eps_ref_stderr: float
    a_stderr: float
    rms: float
    n_points: int

    def predict(self, eps):
        """Young's modulus (MPa) of the fitted curve at strain ``eps``."""
        return modified_hyperbola(eps, E0=self.E0, eps_ref=self.eps_ref, a=self.a)

    def to_dataset(self) -> xr.Dataset:
        """Scalars ``E0``, ``eps_ref``, ``curvature`` and their ``*_stderr``."""
        ds = xr.Dataset(
            {
                "E0": self.E0,
                "E0_stderr": self.E0_stderr,
                "eps_ref": self.eps_ref,
                "eps_ref_stderr": self.eps_ref_stderr,
                "curvature": self.a,
                "curvature_stderr": self.a_stderr,
                "n_points": self.n_points,
            },
            attrs={"model": "E/E0 = 1/(1 + (eps/eps_ref)^a)", "rms_MPa": self.rms},
        )
        return annotate(ds)


def fit_modified_hyperbola(
    strain, E, *, E0: float | None = None, sigma=None, p0=None
) -> HyperbolaFit:
    """Fit ``E/E0 = 1/(1 + (eps/eps_ref)^a)`` to a stiffness degradation curve.

    Parameters
    ----------
    strain : array-like
        Strain (1, > 0), e.g. ``degradation_curve(...).eps_a``.
    E : array-like
        Secant modulus (MPa) at those strains.
    E0 : float, optional
        Fix the small-strain modulus instead of fitting it.
    sigma : array-like, optional
        Standard deviations of ``E`` (weights; relative, as in ``curve_fit``).
    p0 : (E0, eps_ref, a), optional
        Starting values; default from the data.

    Returns
    -------
    HyperbolaFit
        Parameters with standard errors from the covariance of ``curve_fit`` (the
        reference strain is fitted as ``log10(eps_ref)`` and its error propagated).
    """
    from scipy.optimize import curve_fit

    x = np.asarray(strain, dtype=float).ravel()
    y = np.asarray(E, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"strain and E must have the same size; got {x.size} and {y.size}")
    s = None if sigma is None else np.asarray(sigma, dtype=float).ravel()
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0)
    if s is not None:
        ok &= np.isfinite(s) & (s > 0)
    x, y = x[ok], y[ok]
    s = None if s is None else s[ok]
    n_par = 2 if E0 is not None else 3
    if x.size <= n_par:
        raise ValueError(f"need more than {n_par} finite points with strain > 0; got {x.size}")
    if p0 is None:
        e0g = float(np.max(y)) * 1.05 if E0 is None else float(E0)
        half = x[np.argmin(np.abs(y - e0g / 2))]
        p0 = (e0g, float(half), 1.0)
    lx = np.log10(x)

    def model3(lx_, e0, lref, a):
        return e0 / (1.0 + 10.0 ** (a * (lx_ - lref)))

    if E0 is None:
        f = model3
        start = [p0[0], np.log10(p0[1]), p0[2]]
        bounds = ([0.0, -12.0, 0.05], [np.inf, 2.0, 10.0])
    else:

        def f(lx_, lref, a):
            return model3(lx_, float(E0), lref, a)

        start = [np.log10(p0[1]), p0[2]]
        bounds = ([-12.0, 0.05], [2.0, 10.0])
    popt, pcov = curve_fit(f, lx, y, p0=start, sigma=s, bounds=bounds, maxfev=20000)
    perr = np.sqrt(np.clip(np.diag(pcov), 0, None))
    if E0 is None:
        e0, lref, a = popt
        e0_se, lref_se, a_se = perr
    else:
        e0, e0_se = float(E0), 0.0
        lref, a = popt
        lref_se, a_se = perr
    eps_ref = 10.0**lref
    resid = y - f(lx, *popt)
    return HyperbolaFit(
        E0=float(e0),
        eps_ref=float(eps_ref),
        a=float(a),
        E0_stderr=float(e0_se),
        eps_ref_stderr=float(eps_ref * np.log(10.0) * lref_se),
        a_stderr=float(a_se),
        rms=float(np.sqrt(np.mean(resid**2))),
        n_points=int(x.size),
    )
