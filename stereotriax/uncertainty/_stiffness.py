"""After the points: face averages, the test log's channels, stiffness, Poisson's ratio."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from stereotriax.errors import ConfigurationError
from stereotriax.subpixel._covariance import REFERENCE_SHARE
from stereotriax.uncertainty._parameters import (
    CalibrationCovariance,
    ParameterCovariance,
    SystematicInputs,
)
from stereotriax.uncertainty._points import point_random_covariance
from stereotriax.uncertainty._strains import regression_uncertainty
from stereotriax.vocabulary import annotate, error_name

#: The log's channels a stated uncertainty may name.
LOG_CHANNELS = (
    "axial_load", "deviator_stress", "ram_displacement", "volume_change", "cell_pressure",
    "pore_pressure",
)  # fmt: skip


@dataclass(frozen=True)
class LogUncertainty:
    """What the loading frame's channels leave uncertain (a configuration's statement).

    Parameters
    ----------
    channels : mapping of str to mapping
        Per channel of :data:`LOG_CHANNELS`, ``resolution`` (the reading's step, in the
        library's unit of that channel: kN, kPa, mm, mm3) and ``accuracy`` (the
        calibration class as a relative limit of error, e.g. 0.005 for class 0.5).
        Both are read as uniform distributions: standard uncertainties
        ``resolution / sqrt(12)`` (random, independent between readings) and
        ``accuracy / sqrt(3)`` of the reading (systematic, one error for the whole
        test). A channel not named contributes nothing (said in the attributes).

    Examples
    --------
    >>> u = LogUncertainty({"axial_load": {"resolution": 0.001, "accuracy": 0.005}})
    >>> round(u.random("axial_load"), 6), round(u.relative("axial_load"), 6)
    (0.000289, 0.002887)
    """

    channels: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def __post_init__(self):
        out = {}
        for name, spec in dict(self.channels).items():
            if name not in LOG_CHANNELS:
                raise ValueError(f"log channel {name!r} is not one of {list(LOG_CHANNELS)}")
            if not isinstance(spec, Mapping) or not set(spec) <= {"resolution", "accuracy"}:
                raise ValueError(
                    f"log channel {name!r}: give a table of 'resolution' and/or 'accuracy'; "
                    f"got {spec!r}"
                )
            vals = {}
            for k, v in spec.items():
                if isinstance(v, bool) or not (
                    isinstance(v, int | float) and math.isfinite(v) and v >= 0
                ):
                    raise ValueError(f"log channel {name!r}: {k} must be a number >= 0; got {v!r}")
                vals[k] = float(v)
            out[name] = vals
        object.__setattr__(self, "channels", out)

    def random(self, name: str) -> float:
        """Standard uncertainty of one reading from the resolution (channel's unit)."""
        return self.channels.get(name, {}).get("resolution", 0.0) / math.sqrt(12.0)

    def relative(self, name: str) -> float:
        """Relative standard uncertainty of a reading from the calibration class."""
        return self.channels.get(name, {}).get("accuracy", 0.0) / math.sqrt(3.0)

    def describe(self) -> str:
        """The channels covered, for the results' attributes."""
        if not self.channels:
            return "no log channel uncertainty stated"
        return "; ".join(
            f"{k}: " + ", ".join(f"{a} {b:g}" for a, b in v.items())
            for k, v in self.channels.items()
        )


def increment_variance(var, window: slice, share: float = REFERENCE_SHARE) -> np.ndarray:
    """The random variance of ``Q_t - mean(Q over window)`` from the per-frame ``var (T,)``.

    The frames' errors share a part (the reference photo's noise): ``Cov(Q_t, Q_s) =
    share sqrt(var_t var_s)`` for ``t != s``; frame 0, the reference photo, has none.
    """
    v = np.nan_to_num(np.asarray(var, dtype=np.float64))
    a = np.sqrt(v)
    idx = np.arange(v.size)[window]
    n = idx.size
    s, vv = a[idx].sum(), v[idx].sum()
    inw = np.zeros(v.size, bool)
    inw[idx] = True
    out = v + (share * s * s + (1 - share) * vv) / n**2
    out -= 2.0 / n * (share * a * s + (1 - share) * v * inw)
    return np.where(np.isfinite(var), np.maximum(out, 0.0), np.nan)


def _random_var(grad: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``(T,)`` variance of a linear functional with target gradients ``grad``."""
    if grad.ndim == 3:  # along y only: (T, F, N)
        return (grad**2 * np.nan_to_num(cov[..., 1, 1])).sum(axis=(1, 2))
    return np.einsum("tfna,tfnab,tfnb->t", grad, np.nan_to_num(cov), grad)


def _random_cov(g1, g2, cov) -> np.ndarray:
    """``(T,)`` covariance of two linear functionals of the points."""

    def full(g):
        if g.ndim == 3:
            out = np.zeros((*g.shape, 3))
            out[..., 1] = g
            return out
        return g

    return np.einsum("tfna,tfnab,tfnb->t", full(g1), np.nan_to_num(cov), full(g2))


def _attach(ds, name, random, systematic, dims=("time",)):
    base = np.isfinite(ds[name].transpose(*dims).values)
    with np.errstate(invalid="ignore"):
        r = np.where(base, np.sqrt(np.asarray(random)), np.nan)
        s = np.where(base, np.sqrt(np.asarray(systematic)), np.nan)
    return ds.assign(
        {error_name(name, "random"): (dims, r), error_name(name, "systematic"): (dims, s)}
    )


def analysis_uncertainty(
    parts: dict, points, propagation, *, reference, frames, log_uncertainty=None
) -> dict:
    """The analysis's results (``_analysis.analyse``) with their errors.

    Parameters
    ----------
    parts : dict
        ``axial``, ``average``, ``global_strains``, ``stiffness``, ``degradation``.
    points : xarray.Dataset
        With the random errors of :func:`points_uncertainty`.
    propagation : Propagation or None
        The systematic part in memory (None: a run opened from its file; the face
        averages and stiffness then get the random part of the regression only).
    reference, frames : int
        The stage start and the rest photos averaged for it.
    log_uncertainty : LogUncertainty, optional

    Returns
    -------
    dict
        The same Datasets with ``<v>_random_error`` and ``<v>_systematic_error``.
    """
    lu = log_uncertainty or LogUncertainty()
    cov = point_random_covariance(points)
    out = dict(parts)
    axial, reg_parts = regression_uncertainty(parts["axial"], points, propagation)
    out["axial"] = axial
    window = slice(int(reference), int(reference) + int(frames))
    av = parts["average"]
    series = {}  # name -> (random var (T,), loadings (G, T), gradient)
    for name, (grad, load) in propagation.average.items() if propagation is not None else ():
        if name in av:
            series[name] = (_random_var(grad, cov), load, grad)
    for name, (grad, load) in reg_parts.items():
        series[f"eps_a_regression/{name}"] = (_random_var(grad, cov), load, grad)
    for name, (rv, load, _) in series.items():
        if "/" in name:
            continue
        av = _attach(av, name, rv, (load**2).sum(0))
    if "eps_a_regression" in av:
        doms = [str(d) for d in av["eps_a_regression"]["domain"].values]
        rv = np.stack([series[f"eps_a_regression/{d}"][0] for d in doms])
        sv = np.stack([(series[f"eps_a_regression/{d}"][1] ** 2).sum(0) for d in doms])
        if propagation is None:
            sv = np.full_like(rv, np.nan)
        av = _attach(av, "eps_a_regression", rv, sv, ("domain", "time"))
    out["average"] = annotate(av)
    gs = parts["global_strains"]
    if gs is not None:
        out["global_strains"] = _global_uncertainty(gs, lu, reference)
    st = parts["stiffness"]
    if st is not None:
        out["stiffness"] = _stiffness_uncertainty(
            st, series, out["global_strains"], lu, window, propagation is not None, av, cov
        )
    if parts["degradation"] is not None and st is not None and "E_sec" in st:
        out["degradation"] = _degradation_uncertainty(parts["degradation"], out["stiffness"])
    for k in ("average", "stiffness", "degradation", "global_strains"):
        if out.get(k) is not None:
            out[k].attrs["log_uncertainty"] = lu.describe()
    return out


def _global_uncertainty(gs: xr.Dataset, lu: LogUncertainty, reference: int) -> xr.Dataset:
    """``eps_a``, ``eps_v``, ``q`` of the log with the stated channels' errors."""
    h0, d0 = gs.attrs.get("H0"), gs.attrs.get("D0")
    out = gs
    if h0 is not None and "eps_a" in gs:
        e = gs["eps_a"].values
        r = np.full(e.shape, 2.0 * (lu.random("ram_displacement") / h0) ** 2)
        r[reference] = 0.0
        out = _attach(out, "eps_a", r, (lu.relative("ram_displacement") * e) ** 2)
    if h0 is not None and d0 is not None and "eps_v" in gs:
        v0 = math.pi * d0**2 / 4.0 * h0
        e = gs["eps_v"].values
        r = np.full(e.shape, 2.0 * (lu.random("volume_change") / v0) ** 2)
        r[reference] = 0.0
        out = _attach(out, "eps_v", r, (lu.relative("volume_change") * e) ** 2)
    if "q" in gs:
        rq, sq = _q_error(gs, lu)
        out = _attach(out, "q", rq**2, sq**2)
    return annotate(out)


def _q_error(gs: xr.Dataset, lu: LogUncertainty):
    """Random (one reading) and systematic standard errors of ``q`` (kPa), ``(T,)`` each."""
    q = gs["q"].values
    if "area_corrected" in gs and lu.channels.get("axial_load"):
        from stereotriax.triaxial import q as q_of

        per_kn = q_of(1.0, gs["area_corrected"].values)  # kPa per kN
        return np.abs(per_kn) * lu.random("axial_load"), np.abs(q) * lu.relative("axial_load")
    return np.full(q.shape, lu.random("deviator_stress")), np.abs(q) * lu.relative(
        "deviator_stress"
    )


def _source_strain(src, series, gs, window, n_t, has_systematic):
    """Random and systematic variances of one source's strain increment, ``(T,)`` each."""
    if src == "external":
        if gs is None or error_name("eps_a", "random") not in gs:
            return np.zeros(n_t), np.zeros(n_t)
        return (
            gs[error_name("eps_a", "random")].values ** 2,
            gs[error_name("eps_a", "systematic")].values ** 2,
        )
    key = "eps_a_regression/" + ("whole" if src == "local_whole" else "middle_third")
    if key not in series:
        return np.full(n_t, np.nan), np.full(n_t, np.nan)
    v, load, _ = series[key]
    dl = load - np.nanmean(load[:, window], axis=1, keepdims=True)
    return increment_variance(v, window), (dl**2).sum(0) if has_systematic else np.full(
        n_t, np.nan
    )


def _stiffness_uncertainty(st, series, gs, lu, window, has_systematic, average, cov):
    """``E_sec`` (source, time) and ``nu_sec`` with their random and systematic errors.

    ``E = dq / de``: ``var E / E^2 = var dq / dq^2 + var de / de^2`` for each part, the
    log's ``q`` (its resolution random, its class systematic) and the image strain
    (random: :func:`increment_variance`; systematic: the loadings of the increment).
    """
    out = st
    n_t = st.sizes["time"]
    if "E_sec" in st:
        rq, sq = _q_error(gs, lu) if gs is not None and "q" in gs else (np.zeros(n_t),) * 2
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = (
                np.where(np.abs(gs["q"].values) > 0, sq / np.abs(gs["q"].values), 0.0)
                if gs is not None and "q" in gs
                else np.zeros(n_t)
            )
        nwin = window.stop - window.start
        var_dq = rq**2 + np.nanmean(rq[window] ** 2) / nwin  # independent readings
        dq = st["q"].values
        rand, syst = [], []
        for src in st["source"].values:
            de = st["eps_a"].sel(source=src).values
            e = st["E_sec"].sel(source=src).values
            vr, vs = _source_strain(str(src), series, gs, window, n_t, has_systematic)
            with np.errstate(invalid="ignore", divide="ignore"):
                rand.append(e**2 * (var_dq / dq**2 + vr / de**2))
                syst.append(e**2 * (rel**2 + vs / de**2))
        out = _attach(out, "E_sec", np.stack(rand), np.stack(syst), ("source", "time"))
    if "nu_sec" in st and "eps_lat" in series and "eps_a_regression/whole" in series:
        out = _nu_uncertainty(out, series, window, has_systematic, average, cov)
    return annotate(out)


def increment_covariance(var1, var2, cov12, window: slice, share: float = REFERENCE_SHARE):
    """The random covariance of two increments ``A_t - mean_W A`` and ``B_t - mean_W B``.

    ``var1``, ``var2``, ``cov12`` (T,) the two quantities' variances and covariance in
    each frame; between frames ``t != s`` they share the reference photo's part,
    ``Cov(A_t, B_s) = share rho_s sqrt(var1_t var2_s)`` with ``rho_s`` frame ``s``'s
    correlation (:func:`increment_variance` is the case ``A = B``).
    """
    a1 = np.sqrt(np.nan_to_num(np.asarray(var1, np.float64)))
    a2 = np.sqrt(np.nan_to_num(np.asarray(var2, np.float64)))
    c = np.nan_to_num(np.asarray(cov12, np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(a1 * a2 > 0, c / (a1 * a2), 0.0)
    idx = np.arange(c.size)[window]
    n = idx.size
    inw = np.zeros(c.size, bool)
    inw[idx] = True
    # the frame-to-frame covariance matrix restricted to what is needed, vectorised:
    # C(t, s) = share rho_s a1_t a2_s (t != s), c_t (t == s)
    rb = (rho[idx] * a2[idx]).sum()
    ra = (rho[idx] * a1[idx]).sum()
    t_w = share * a1 * rb + (1 - share) * c * inw  # sum over s in W of C(t, s)
    w_t = share * a2 * ra + (1 - share) * c * inw  # sum over s in W of C(s, t)
    w_w = share * a1[idx].sum() * rb + (1 - share) * c[idx].sum()
    return np.where(np.isfinite(cov12), c - (t_w + w_t) / n + w_w / n**2, np.nan)


def _nu_uncertainty(st, series, window, has_systematic, average, cov):
    """``nu_sec = -d_lat / d_a``, its two increments correlated (the same points)."""
    vl, ll, gl = series["eps_lat"]
    va, la, ga = series["eps_a_regression/whole"]
    nu = st["nu_sec"].values
    e = average["eps_a_regression"].sel(domain="whole").values
    lat = average["eps_lat"].values
    with np.errstate(invalid="ignore"):
        de = e - np.nanmean(e[window])
        dl = lat - np.nanmean(lat[window])
    var_l, var_a = increment_variance(vl, window), increment_variance(va, window)
    c = increment_covariance(vl, va, _random_cov(gl, ga, cov), window)
    dll = ll - np.nanmean(ll[:, window], axis=1, keepdims=True)
    dla = la - np.nanmean(la[:, window], axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        rand = (var_l + nu**2 * var_a + 2.0 * nu * c) / de**2
        load = -(dll + nu[None] * dla) / de[None]
    syst = (load**2).sum(0) if has_systematic else np.full(nu.shape, np.nan)
    del dl
    return _attach(st, "nu_sec", np.maximum(rand, 0.0), syst)


def _degradation_uncertainty(deg: xr.Dataset, st: xr.Dataset, share: float = REFERENCE_SHARE):
    """The degradation curve's ``E_sec`` per bin with the errors of its mean.

    The bin's samples are the stiffness's frames whose strain increment falls in it
    (on the first loading branch, as :func:`~stereotriax.triaxial.degradation_curve`
    takes them); random: ``(sum r_i^2 + share sum_{i != j} r_i r_j) / n^2`` (the frames
    share the reference photo's part), systematic: the mean of the samples' (their
    systematic errors move together).
    """
    rand = np.full((deg.sizes["source"], deg.sizes["bin"]), np.nan)
    syst = np.full_like(rand, np.nan)
    lo, hi = deg["bin_lower"].values, deg["bin_upper"].values
    for i, src in enumerate(deg["source"].values):
        if src not in st["source"].values:
            continue
        e = st["eps_a"].sel(source=src).values
        r = st[error_name("E_sec", "random")].sel(source=src).values
        s = st[error_name("E_sec", "systematic")].sel(source=src).values
        if not np.isfinite(e).any():
            continue
        peak = int(np.nanargmax(e))
        first = np.arange(e.size) <= peak
        ok = first & np.isfinite(st["E_sec"].sel(source=src).values)
        for k in range(lo.size):
            m = ok & (e >= lo[k]) & (e < hi[k])
            n = m.sum()
            if n == 0:
                continue
            rs = np.nan_to_num(r[m])
            rand[i, k] = ((1 - share) * (rs**2).sum() + share * rs.sum() ** 2) / n**2
            syst[i, k] = np.nanmean(s[m]) ** 2
    return annotate(_attach(deg, "E_sec", rand, syst, ("source", "bin")))


def from_tables(table: dict, on: bool, covariances: dict):
    """A run configuration's ``[uncertainty]`` as SystematicInputs and LogUncertainty.

    Parameters
    ----------
    table : dict
        The ``[uncertainty]`` table as checked against its declaration
        (``stereotriax/_schema.py``; the keys: :doc:`/configuration`):
        ``print_scale``, ``sheet_dot_diameter``, ``dot_diameter`` (standard
        uncertainties), ``cell`` (one per :data:`CELL_PARAMETERS`), ``log`` (per
        channel, :class:`LogUncertainty`).
    on : bool
        ``[test] uncertainty``.
    covariances : dict
        Per cameras file, ``{camera: covariance dict}`` (the facts ``stereotriax
        calibrate`` writes, :meth:`CalibrationCovariance.to_dict`).

    Returns
    -------
    (SystematicInputs, LogUncertainty), or ``(None, None)`` when off.

    Raises
    ------
    ConfigurationError
        A camera's covariance in its cameras file that is not one, named.
    """
    if not on:
        return None, None
    cams = {}
    for path, per_camera in covariances.items():
        for name, d in per_camera.items():
            try:
                cams[name] = CalibrationCovariance.from_dict(d)
            except (ValueError, TypeError) as exc:
                raise ConfigurationError(f"{path}: camera {name!r}'s covariance: {exc}") from exc
    cell = table.get("cell")
    if cell is not None:
        cell = ParameterCovariance.from_standard_errors(cell)
    tolerances = ("print_scale", "sheet_dot_diameter", "dot_diameter")
    stated = {k: table.get(k, 0.0) for k in tolerances}
    inputs = SystematicInputs(cameras=cams, cell=cell, **stated)
    return inputs, LogUncertainty(table.get("log", {}))
