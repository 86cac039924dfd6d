"""Triaxial test stages with their true global quantities, test log and ground truth.

The paper's programme (Kasaoka clay, Cases NL and L) is: (i) three undrained
small-strain cycles to ``eps_a = 0.05 %`` at 0.2 %/h from ``p' = 70 kPa``, photographed
every 5 s; (ii) isotropic compression to 300 kPa at 8 kPa/h; (iii) 2,700 min creep;
(iv) isotropic swelling to 250 kPa at -8 kPa/h; (v) the same cycles as (i); (vi)
undrained loading to 15 % at 0.6 %/h, photographed every 30 s below 1 % and every
10 min above. Each generator here returns a :class:`Stage`; :func:`paper_programme`
chains them.

Mechanics
---------
* Undrained shear follows a stiffness-degradation law :class:`ModifiedHyperbola`
  (``E_sec = E0 / (1 + (eps/eps_ref)^a)``, ``q = E_sec eps``) on first loading and the
  Masing rule after each strain reversal (:func:`masing_response`); the volume is
  constant, ``eps_r = 1 - 1/sqrt(1 - eps_a)``; the pore pressure rises by
  ``skempton_A * q`` at constant cell pressure (``B = 1``), so
  ``p' = p'_0 + q/3 - A q``.
* Drained isotropic stages follow ``eps_v = slope / (1 + e0) ln(p'/p'_0)`` with the
  compression (``lambda_``) or swelling (``kappa``) slope; ``eps_r = k eps_a`` with the
  anisotropy ratio ``k`` (1: isotropic strain), solved exactly from
  ``(1 - eps_a)(1 - k eps_a)^2 = 1 - eps_v``.
* Strains are nominal, compression positive, relative to the stage start (as in the
  paper). Global ``eps_r`` is the area-equivalent one (:doc:`/algorithms`):
  ``eps_r = 1 - sqrt((1 - eps_v)/(1 - eps_a))`` (the paper's Eq. 7 with its misprint
  corrected).

Common keyword options of the generators
----------------------------------------
Every generator takes, besides its own parameters and ``name`` (the stage name
stored in the attributes), the options of :class:`StageSetup` as keywords: specimen
size and axis, end condition (``case``, ``nl_model``, ``drift``, ``end_ratio``),
apparatus and log noise (``rng``). The drained stages take :class:`DrainedSetup`:
the same with their own ``end_ratio`` default, plus the strain split
``strain_ratio``.

Test log
--------
``axial_load = q A 1e-6`` kN with the area correction ``A = A0 (1-eps_v)/(1-eps_a)``;
``ram_displacement = eps_a H0 + bedding + compliance`` mm where (see
:class:`Apparatus`) ``bedding = b (1 - exp(-max_{s<=t} |F(s)| / F_b))`` (an
irrecoverable seating that closes as the load first builds up) and
``compliance = C F``, both computed from the noise-free load ``F`` and exposed in
``Stage.truth`` as ``ram_bedding`` and ``ram_compliance``; ``volume_change = eps_v V0``
mm3 (expulsion positive); ``cell_pressure`` and ``pore_pressure`` kPa. Noise, if a
Generator is passed, is Gaussian with the apparatus resolutions.
"""

from __future__ import annotations

import difflib
import inspect
import math
from dataclasses import dataclass
from typing import TypedDict, Unpack

import numpy as np
import xarray as xr

from .. import vocabulary
from .._validation import check_choice
from .deform import (
    FRONT_RIGHT,
    Barrelling,
    Deformation,
    HomogeneousStrain,
    Lubricated,
    SliceBarrelling,
    TimeSeries,
    compose,
)
from .specimen import FACE_THETA, FACES, Specimen

__all__ = [
    "CASES",
    "NL_MODELS",
    "Apparatus",
    "DrainedSetup",
    "Frozen",
    "ModifiedHyperbola",
    "Stage",
    "StageSetup",
    "creep",
    "ground_truth",
    "isotropic",
    "masing_response",
    "monotonic_undrained",
    "paper_programme",
    "small_strain_cycles",
]

#: Models of the non-lubricated case: :class:`Barrelling` (uniform axial strain) or
#: :class:`SliceBarrelling` (axial strain concentrated at mid-height).
NL_MODELS: tuple[str, ...] = ("barrelling", "slice")

#: End conditions: the paper's Case NL (barrelling), Case L (uniform + drift), or
#: an ideal uniform specimen.
CASES: tuple[str, ...] = ("NL", "L", "uniform")

_HOUR = 3600.0


@dataclass(frozen=True, kw_only=True)
class ModifiedHyperbola:
    """Stiffness degradation law ``E_sec(eps) = E0 / (1 + (|eps| / eps_ref)^a)``.

    Parameters
    ----------
    E0 : float
        Maximum (small-strain) Young's modulus, MPa.
    eps_ref : float
        Reference strain (fraction) at which ``E_sec = E0 / 2``.
    a : float
        Curvature exponent (``a < 1`` keeps ``q`` rising with strain).

    Notes
    -----
    :doc:`/algorithms`, "Global strains and stiffness": ``E/E0 = 1/(1+(e/e_ref)^a)``.
    ``q = E_sec eps`` in kPa (``E_sec`` in MPa times 1000); ``q`` is odd in ``eps``.
    """

    E0: float
    eps_ref: float
    a: float = 1.0

    def __post_init__(self):
        for name in ("E0", "eps_ref", "a"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite; got {v!r}")

    @classmethod
    def kasaoka(cls, p_eff: float = 250.0, *, a: float = 0.9, eps_ref: float = 1e-3):
        """A law resembling the paper's Kasaoka clay at mean effective stress ``p_eff``.

        ``E0 = 120 (p'/250)^0.86`` MPa, from Table 3 (Case L over ``H/3``: 36 and
        108 MPa at 70 and 250 kPa, taken as 0.89 ``E0`` at 0.01 %, the Vucetic and
        Dobry ratio the paper quotes); ``eps_ref = 0.1 %`` and ``a = 0.9`` give
        ``E_sec/E0 = 0.89`` at 0.01 % and ``q`` of about 200 kPa at 15 %.
        """
        return cls(E0=120.0 * (p_eff / 250.0) ** 0.86, eps_ref=eps_ref, a=a)

    def secant(self, eps) -> np.ndarray:
        """Secant modulus (MPa) at strain ``eps`` (...,)."""
        e = np.abs(np.asarray(eps, dtype=np.float64))
        return self.E0 / (1.0 + (e / self.eps_ref) ** self.a)

    def q(self, eps) -> np.ndarray:
        """Deviator stress (kPa) on first loading, ``1000 E_sec(eps) eps``."""
        eps = np.asarray(eps, dtype=np.float64)
        return 1000.0 * self.secant(eps) * eps

    def tangent(self, eps) -> np.ndarray:
        """Tangent modulus ``dq/deps`` (MPa) on first loading.

        ``E0 (1 + (1 - a) x) / (1 + x)^2`` with ``x = (|eps| / eps_ref)^a``.
        """
        x = (np.abs(np.asarray(eps, dtype=np.float64)) / self.eps_ref) ** self.a
        return self.E0 * (1 + (1 - self.a) * x) / (1 + x) ** 2


def masing_response(law: ModifiedHyperbola, eps) -> np.ndarray:
    """Deviator stress (kPa) along a strain path with reversals (Masing rules).

    Parameters
    ----------
    law : ModifiedHyperbola
    eps : array_like
        (n,) strain path starting at 0; reversals must be samples of the path.

    Returns
    -------
    numpy.ndarray
        (n,) ``q``: first loading on the backbone ``law.q(eps)``; after a reversal at
        ``(eps_r, q_r)``, ``q = q_r + 2 law.q((eps - eps_r) / 2)``. (No return to the
        backbone: paths that go beyond the first reversal strain are not handled.)
    """
    eps = np.asarray(eps, dtype=np.float64)
    if eps.ndim != 1 or eps.size == 0:
        raise ValueError(f"eps must be a 1-D strain path; got shape {eps.shape}")
    q = np.empty_like(eps)
    d = np.sign(np.diff(eps))
    # index of each reversal: where the direction of the (non-zero) increments changes
    nz = np.flatnonzero(d)
    rev = [int(nz[k]) for k in range(1, nz.size) if d[nz[k]] != d[nz[k - 1]]]
    starts = [0, *rev]
    ends = [*rev, eps.size - 1]
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        seg = eps[s : e + 1]
        if k == 0:
            q[s : e + 1] = law.q(seg)
        else:
            q[s : e + 1] = q[s] + 2.0 * law.q((seg - eps[s]) / 2.0)
    return q


@dataclass(frozen=True, kw_only=True)
class Apparatus:
    """Errors and resolutions of the global (external) measurements.

    Parameters
    ----------
    bedding : float
        Maximum bedding (seating) error of the ram displacement, mm.
    bedding_load : float
        Load scale over which the bedding closes, kN.
    compliance : float
        Apparatus compliance, mm per kN of axial load.
    back_pressure : float
        Back pressure, kPa (pore pressure of drained stages; start of undrained ones).
    load_noise, ram_noise, volume_noise, pressure_noise : float
        Standard deviations of the log noise (kN, mm, mm3, kPa) when a Generator is
        passed; the ram default is the paper's 150 nm motor resolution.
    """

    bedding: float = 0.005
    bedding_load: float = 0.02
    compliance: float = 0.02
    back_pressure: float = 200.0
    load_noise: float = 0.0005
    ram_noise: float = 0.00015
    volume_noise: float = 5.0
    pressure_noise: float = 0.1

    def __post_init__(self):
        for name in ("bedding", "compliance", "load_noise", "ram_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)!r}")
        if self.bedding_load <= 0:
            raise ValueError(f"bedding_load must be positive (kN); got {self.bedding_load!r}")

    def bedding_error(self, load) -> np.ndarray:
        """Bedding error (mm) along a load history (n,) kN."""
        peak = np.maximum.accumulate(np.abs(np.asarray(load, dtype=np.float64)))
        return self.bedding * (1.0 - np.exp(-peak / self.bedding_load))

    def compliance_error(self, load) -> np.ndarray:
        """Compliance error (mm) at load (...,) kN."""
        return self.compliance * np.asarray(load, dtype=np.float64)


class StageSetup(TypedDict, total=False):
    """The options every stage generator takes as keywords, besides its own.

    A plain dict of keywords (``StageSetup(case="NL", rng=rng)`` is
    ``{"case": "NL", "rng": rng}``): pass it as ``**setup`` to any generator, or the
    keywords one by one. A key not given takes the default below.

    Parameters
    ----------
    height, radius : float
        Specimen size at the stage start, mm (default 150 and 37.5).
    axis : tuple of float
        Axis position ``(x0, z0)`` at the stage start, mm (default ``(0, 0)``).
    case : {"NL", "L", "uniform"}
        End condition (default "L"). Case NL, non-lubricated, deforms as
        :class:`Barrelling` (``nl_model="barrelling"``: uniform axial strain, radial
        strain dying away toward the platens) or :class:`SliceBarrelling`
        (``nl_model="slice"``: axial strain also concentrated at mid-height); Case L,
        lubricated, deforms uniformly with the axis drifting (:class:`Lubricated`);
        "uniform" is :class:`HomogeneousStrain`.
    nl_model : {"barrelling", "slice"}
        Model of Case NL (default "barrelling").
    drift : float
        Case L axis drift, mm per unit axial strain (default 10).
    drift_angle : float or None
        Direction of the drift, rad (default None: Front-Right, as :class:`Lubricated`).
    end_ratio : float
        Case NL strain at the platens over strain at mid-height (default 0; 0.3 for
        the drained stages, see :class:`DrainedSetup`).
    apparatus : Apparatus or None
        Bedding, compliance, back pressure and log noise levels (default None:
        ``Apparatus()``).
    rng : numpy.random.Generator or None
        Noise on the log; None (the default) gives a noise-free log.
    """

    height: float
    radius: float
    axis: tuple[float, float]
    case: str
    nl_model: str
    drift: float
    drift_angle: float | None
    end_ratio: float
    apparatus: Apparatus | None
    rng: np.random.Generator | None


class DrainedSetup(StageSetup, total=False):
    """The options of the drained stages (:func:`isotropic`, :func:`creep`).

    Those of :class:`StageSetup`, with ``end_ratio`` 0.3 by default, and:

    Parameters
    ----------
    strain_ratio : float
        ``eps_r / eps_a`` of the drained strain (default 1.3: the paper saw horizontal
        strains greater than axial; 1 gives isotropic strain).
    """

    strain_ratio: float


_SETUP_DEFAULTS: StageSetup = {
    "height": 150.0,
    "radius": 37.5,
    "axis": (0.0, 0.0),
    "case": "L",
    "nl_model": "barrelling",
    "drift": 10.0,
    "drift_angle": None,
    "end_ratio": 0.0,
    "apparatus": None,
    "rng": None,
}
_DRAINED_DEFAULTS: DrainedSetup = {**_SETUP_DEFAULTS, "end_ratio": 0.3, "strain_ratio": 1.3}


def _stage_setup(caller, options, defaults=_SETUP_DEFAULTS) -> StageSetup:
    """``options`` checked and completed: every key of ``defaults`` set.

    The one place the common options (:class:`StageSetup`, :class:`DrainedSetup`)
    get their defaults and checks; an unknown key raises a TypeError naming
    ``caller`` (the generator) and the valid keywords.
    """
    valid = list(defaults)
    unknown = [k for k in options if k not in valid]
    if unknown:
        own = [k for k in inspect.signature(caller).parameters if k != "setup"]
        close = difflib.get_close_matches(unknown[0], own + valid, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise TypeError(
            f"{caller.__name__}() got an unexpected keyword argument {unknown[0]!r}{hint}; "
            f"it takes {own} and the stage options {valid}"
        )
    s = {**defaults, **options}
    check_choice("case", s["case"], CASES)
    check_choice("nl_model", s["nl_model"], NL_MODELS)
    if s["apparatus"] is None:
        s["apparatus"] = Apparatus()
    if s["drift_angle"] is None:
        s["drift_angle"] = FRONT_RIGHT
    rng = s["rng"]
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator or None; got {type(rng)}")
    if s.get("strain_ratio", 1.0) <= 0:
        raise ValueError(f"strain_ratio must be positive; got {s['strain_ratio']!r}")
    return s


@dataclass(frozen=True, kw_only=True)
class Frozen(Deformation):
    """A deformation held at a fixed time: ``Frozen(d, t_end)(xyz, t) = d(xyz, t_end)``."""

    deformation: Deformation
    at: float

    def _apply(self, xyz, t):
        return self.deformation._apply(xyz, self.at)

    def _invert(self, xyz, t):
        return self.deformation._invert(xyz, self.at)

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        return self.deformation.strain(Y, self.at)


@dataclass(frozen=True, kw_only=True, eq=False)
class Stage:
    """One test stage: photo times, true quantities, deformation and test log.

    Attributes
    ----------
    name : str
    times : numpy.ndarray
        (n,) photo times, s from the stage start.
    truth : xarray.Dataset
        Over ``time``: ``eps_a``, ``eps_v``, ``eps_r`` (global, nominal, relative to
        the stage start), ``q``, ``p_eff``, ``cell_pressure`` (kPa, the log's without
        its noise), ``ram_bedding``, ``ram_compliance`` (mm, the error terms in the
        logged ram displacement).
    log : xarray.Dataset
        Over ``time``: ``axial_load`` (kN), ``ram_displacement`` (mm),
        ``volume_change`` (mm3), ``cell_pressure``, ``pore_pressure`` (kPa).
    deformation : Deformation
        Maps the stage-start surface to the current surface, ``deformation(xyz, t)``.
    height, radius : float
        Specimen size at the stage start, mm.
    apparatus : Apparatus
    """

    name: str
    times: np.ndarray
    truth: xr.Dataset
    log: xr.Dataset
    deformation: Deformation
    height: float
    radius: float
    apparatus: Apparatus

    @property
    def duration(self) -> float:
        """Stage duration, s."""
        return float(self.times[-1] - self.times[0])

    def final(self) -> Frozen:
        """The deformation at the end of the stage (for chaining stages)."""
        return Frozen(deformation=self.deformation, at=float(self.times[-1]))

    @property
    def end_height(self) -> float:
        """Specimen height at the end of the stage, mm."""
        return self.height * (1.0 - float(self.truth["eps_a"].values[-1]))

    @property
    def end_radius(self) -> float:
        """Area-equivalent radius at the end of the stage, mm."""
        return self.radius * (1.0 - float(self.truth["eps_r"].values[-1]))


# --- helpers ------------------------------------------------------------------------


def _global_eps_r(eps_a, eps_v):
    return 1.0 - np.sqrt((1.0 - eps_v) / (1.0 - eps_a))


def _deformation(times, eps_a, eps_v, eps_r, setup: StageSetup):
    case, axis, end_ratio = setup["case"], setup["axis"], setup["end_ratio"]
    ea = TimeSeries(times, eps_a)
    if case == "NL":
        cls = Barrelling if setup["nl_model"] == "barrelling" else SliceBarrelling
        ev = TimeSeries(times, eps_v)
        return cls(eps_a=ea, eps_v=ev, height=setup["height"], end_ratio=end_ratio, axis=axis)
    er = TimeSeries(times, eps_r)
    if case == "L":
        drift, angle = setup["drift"], setup["drift_angle"]
        return Lubricated(eps_a=ea, eps_r=er, drift=drift, drift_angle=angle, axis=axis)
    return HomogeneousStrain(eps_a=ea, eps_r=er, axis=axis)


def _log_dataset(
    name, times, coords, load, ram, volume, cell, pore, *, apparatus, rng, height, area0, volume0
):
    """The loading frame's log of a stage: true values plus the apparatus' noise.

    ``load`` (kN), ``ram`` (mm), ``volume`` (mm3) over ``times`` (s); ``cell`` and
    ``pore`` (kPa) scalars or arrays over ``times``; noise drawn from ``rng`` (None:
    none) with the apparatus' standard deviations.
    """
    cell = np.broadcast_to(np.asarray(cell, dtype=np.float64), times.shape).copy()
    pore = np.broadcast_to(np.asarray(pore, dtype=np.float64), times.shape).copy()
    log = {
        "axial_load": load.copy(),
        "ram_displacement": ram,
        "volume_change": volume,
        "cell_pressure": cell,
        "pore_pressure": pore,
    }
    if rng is not None:
        sig = {
            "axial_load": apparatus.load_noise,
            "ram_displacement": apparatus.ram_noise,
            "volume_change": apparatus.volume_noise,
            "cell_pressure": apparatus.pressure_noise,
            "pore_pressure": apparatus.pressure_noise,
        }
        for k in log:
            log[k] = log[k] + rng.normal(0.0, sig[k], times.shape)
    log_ds = xr.Dataset(
        {k: ("time", v) for k, v in log.items()},
        coords=coords,
        attrs={
            "stage": name,
            "initial_height": height,
            "initial_area": area0,
            "initial_volume": volume0,
            "bedding": apparatus.bedding,
            "bedding_load": apparatus.bedding_load,
            "compliance": apparatus.compliance,
            "noise": int(rng is not None),
            "ram_displacement_model": "eps_a*H0 + bedding*(1-exp(-max|F|/bedding_load)) "
            "+ compliance*F",
        },
    )
    return log_ds


def _build(name, times, eps_a, eps_v, q, p_eff, cell, pore, setup: StageSetup):
    """The :class:`Stage` of true ``eps_a``, ``eps_v``, ``q``, ``p_eff``, ``cell``, ``pore``.

    ``setup`` is complete (:func:`_stage_setup`).
    """
    height, radius, apparatus = setup["height"], setup["radius"], setup["apparatus"]
    times = np.asarray(times, dtype=np.float64)
    eps_r = _global_eps_r(eps_a, eps_v)
    area0 = math.pi * radius**2
    volume0 = area0 * height
    area = area0 * (1.0 - eps_v) / (1.0 - eps_a)
    load = q * area * 1e-6
    bedding = apparatus.bedding_error(load)
    compliance = apparatus.compliance_error(load)
    ram = eps_a * height + bedding + compliance
    volume = eps_v * volume0
    coords = {"time": ("time", times, {"long_name": "time since the stage start", "units": "s"})}
    truth = xr.Dataset(
        {
            "eps_a": ("time", eps_a),
            "eps_v": ("time", eps_v),
            "eps_r": ("time", eps_r),
            "q": ("time", q),
            "p_eff": ("time", p_eff),
            "ram_bedding": ("time", bedding),
            "ram_compliance": ("time", compliance),
            "cell_pressure": (
                "time",
                np.broadcast_to(np.asarray(cell, float), times.shape).copy(),
            ),
        },
        coords=coords,
        attrs={"stage": name, "height": height, "radius": radius},
    )
    log_ds = _log_dataset(
        name, times, coords, load, ram, volume, cell, pore,
        apparatus=apparatus, rng=setup["rng"], height=height, area0=area0, volume0=volume0,
    )  # fmt: skip
    deformation = _deformation(times, eps_a, eps_v, eps_r, setup)
    return Stage(
        name=name,
        times=times,
        truth=vocabulary.annotate(truth),
        log=vocabulary.annotate(log_ds),
        deformation=deformation,
        height=float(height),
        radius=float(radius),
        apparatus=apparatus,
    )


def _times(duration, interval):
    if interval <= 0:
        raise ValueError(f"photo interval must be positive (s); got {interval!r}")
    n = math.floor(duration / interval + 1e-9)
    t = interval * np.arange(n + 1)
    if duration - t[-1] > 1e-9 * max(duration, 1.0):
        t = np.append(t, duration)
    return t


# --- stage generators -----------------------------------------------------------------


def small_strain_cycles(
    law: ModifiedHyperbola,
    *,
    amplitude: float = 5e-4,
    n_cycles: int = 3,
    rate: float = 0.002 / _HOUR,
    photo_interval: float = 5.0,
    p_eff: float = 250.0,
    skempton_A: float = 1.0 / 3.0,
    name: str = "small_strain_cycles",
    **setup: Unpack[StageSetup],
) -> Stage:
    """Undrained axial loading/unloading cycles (paper stages (i) and (v)).

    ``eps_a(t)`` is a triangle wave from 0 to ``amplitude`` and back at ``rate``
    (1/s; paper 0.2 %/h, 0.05 %: 1800 s a cycle, 360 photos at 5 s). ``q`` follows
    :func:`masing_response`; ``skempton_A = 1/3`` (isotropic elastic) keeps ``p'``
    constant. Other options: :class:`StageSetup`.

    Returns
    -------
    Stage
    """
    setup = _stage_setup(small_strain_cycles, setup)
    if amplitude <= 0 or rate <= 0 or n_cycles < 1:
        raise ValueError("amplitude and rate must be positive and n_cycles >= 1")
    half = amplitude / rate
    duration = 2 * half * n_cycles
    photos = _times(duration, photo_interval)
    reversals = half * np.arange(2 * n_cycles + 1)
    dense = np.union1d(photos, reversals)
    phase = (dense % (2 * half)) / (2 * half)
    phase[np.isclose(dense, duration)] = 1.0
    eps_dense = amplitude * (1.0 - np.abs(1.0 - 2.0 * phase))
    q_dense = masing_response(law, eps_dense)
    keep = np.isin(dense, photos)
    eps_a, q = eps_dense[keep], q_dense[keep]
    eps_v = np.zeros_like(eps_a)
    app = setup["apparatus"]
    pore = app.back_pressure + skempton_A * q
    p = p_eff + q / 3.0 - skempton_A * q
    return _build(
        name,
        photos,
        eps_a,
        eps_v,
        q,
        p,
        app.back_pressure + p_eff,
        pore,
        setup,
    )


def monotonic_undrained(
    law: ModifiedHyperbola,
    *,
    eps_max: float = 0.15,
    rate: float = 0.006 / _HOUR,
    intervals: tuple[tuple[float, float], ...] = ((0.01, 30.0), (0.15, 600.0)),
    p_eff: float = 250.0,
    skempton_A: float = 0.6,
    name: str = "monotonic_undrained",
    **setup: Unpack[StageSetup],
) -> Stage:
    """Undrained axial compression at constant rate (paper stage (vi)).

    ``intervals`` lists ``(strain up to, photo interval s)``: the paper's 30 s below
    1 % (200 photos) and 10 min to 15 % (140 photos) at 0.6 %/h. Volume is constant;
    pore pressure rises by ``skempton_A * q``. Other options: :class:`StageSetup`.

    Returns
    -------
    Stage
    """
    setup = _stage_setup(monotonic_undrained, setup)
    if eps_max <= 0 or rate <= 0:
        raise ValueError("eps_max and rate must be positive")
    t_parts = [np.zeros(1)]
    e_start = 0.0
    for e_end, dt in intervals:
        e_end = min(e_end, eps_max)
        if e_end <= e_start:
            continue
        seg = _times((e_end - e_start) / rate, dt)[1:] + e_start / rate
        t_parts.append(seg)
        e_start = e_end
    if e_start < eps_max:
        raise ValueError(f"intervals must reach eps_max={eps_max}; the last ends at {e_start}")
    times = np.concatenate(t_parts)
    eps_a = rate * times
    q = law.q(eps_a)
    app = setup["apparatus"]
    p = p_eff + q / 3.0 - skempton_A * q
    return _build(
        name,
        times,
        eps_a,
        np.zeros_like(eps_a),
        q,
        p,
        app.back_pressure + p_eff,
        app.back_pressure + skempton_A * q,
        setup,
    )


def _axial_from_volumetric(eps_v, ratio):
    """Solve ``(1 - e)(1 - k e)^2 = 1 - eps_v`` for ``e`` (Newton, vectorised)."""
    ev = np.asarray(eps_v, dtype=np.float64)
    e = ev / (1.0 + 2.0 * ratio)
    for _ in range(50):
        f = (1 - e) * (1 - ratio * e) ** 2 - (1 - ev)
        df = -((1 - ratio * e) ** 2) - 2 * ratio * (1 - e) * (1 - ratio * e)
        step = f / df
        e = e - step
        if np.all(np.abs(step) < 1e-16):
            break
    return e


def isotropic(
    *,
    p_start: float = 70.0,
    p_end: float = 300.0,
    rate: float = 8.0 / _HOUR,
    photo_interval: float = 600.0,
    lambda_: float = 0.10,
    kappa: float = 0.02,
    e0: float = 1.04,
    name: str | None = None,
    **setup: Unpack[DrainedSetup],
) -> Stage:
    """Drained isotropic compression or swelling (paper stages (ii) and (iv)).

    ``p'`` changes linearly at ``rate`` (kPa/s; paper 8 kPa/h) from ``p_start`` to
    ``p_end`` by the cell pressure, at constant back pressure.
    ``eps_v = slope / (1 + e0) ln(p'/p_start)``, slope ``lambda_`` in compression and
    ``kappa`` in swelling. ``strain_ratio = eps_r / eps_a`` (the paper saw horizontal
    strains greater than axial, so > 1); 1 gives ``eps_a = eps_r``
    (``~eps_v / 3``). ``q = 0``. Other options: :class:`DrainedSetup`.

    Returns
    -------
    Stage
    """
    setup = _stage_setup(isotropic, setup, _DRAINED_DEFAULTS)
    if p_start <= 0 or p_end <= 0 or p_start == p_end or rate <= 0:
        raise ValueError("need positive p_start != p_end and a positive rate (kPa/s)")
    times = _times(abs(p_end - p_start) / rate, photo_interval)
    p = p_start + np.sign(p_end - p_start) * rate * times
    slope = lambda_ if p_end > p_start else kappa
    eps_v = slope / (1.0 + e0) * np.log(p / p_start)
    eps_a = _axial_from_volumetric(eps_v, setup["strain_ratio"])
    app = setup["apparatus"]
    return _build(
        name or ("isotropic_compression" if p_end > p_start else "isotropic_swelling"),
        times,
        eps_a,
        eps_v,
        np.zeros_like(p),
        p,
        app.back_pressure + p,
        app.back_pressure,
        setup,
    )


def creep(
    *,
    p_eff: float = 300.0,
    duration: float = 2700 * 60.0,
    photo_interval: float = 1800.0,
    c_alpha: float = 0.004,
    t_ref: float = 3600.0,
    e0: float = 0.95,
    name: str = "creep",
    **setup: Unpack[DrainedSetup],
) -> Stage:
    """Drained creep at constant ``p'`` (paper stage (iii), 2,700 min).

    ``eps_v = c_alpha / (1 + e0) log10(1 + t / t_ref)``, split as in :func:`isotropic`.
    Other options: :class:`DrainedSetup`.

    Returns
    -------
    Stage
    """
    setup = _stage_setup(creep, setup, _DRAINED_DEFAULTS)
    times = _times(duration, photo_interval)
    eps_v = c_alpha / (1.0 + e0) * np.log10(1.0 + times / t_ref)
    eps_a = _axial_from_volumetric(eps_v, setup["strain_ratio"])
    app = setup["apparatus"]
    return _build(
        name,
        times,
        eps_a,
        eps_v,
        np.zeros_like(times),
        np.full(times.shape, float(p_eff)),
        app.back_pressure + p_eff,
        app.back_pressure,
        setup,
    )


def paper_programme(
    *, photo_scale: float = 1.0, **setup: Unpack[StageSetup]
) -> list[tuple[Stage, Deformation]]:
    """The paper's stages (i)-(vi), chained.

    Parameters
    ----------
    photo_scale : float
        Multiplies every photo interval (e.g. 10 for a quick, sparse programme).
    **setup
        :class:`StageSetup` of the first stage (``case``, ``rng``, ...), shared by all;
        ``end_ratio`` not given, each stage takes its own default.

    Stages after a lubricated stage act about the drifted axis; each stage's
    ``height``/``radius`` are the previous stage's end values.

    Returns
    -------
    list of (Stage, Deformation)
        Each stage with its *cumulative* deformation from the original specimen
        (the previous stages' end states composed with this stage's deformation), so
        ``ground_truth(specimen, cumulative, stage.times)`` gives absolute positions.
        Each stage's own strains and log are relative to its start, as in the paper.
    """
    first = _stage_setup(paper_programme, setup)
    given = {**setup, "apparatus": first["apparatus"]}  # the stages fill in the rest
    ps = float(photo_scale)
    specs = [
        (
            small_strain_cycles,
            {
                "law": ModifiedHyperbola.kasaoka(70.0),
                "p_eff": 70.0,
                "photo_interval": 5.0 * ps,
                "name": "(i) cycles p'=70",
            },
        ),
        (
            isotropic,
            {
                "p_start": 70.0,
                "p_end": 300.0,
                "photo_interval": 600.0 * ps,
                "name": "(ii) compression",
            },
        ),
        (creep, {"p_eff": 300.0, "photo_interval": 1800.0 * ps, "name": "(iii) creep"}),
        (
            isotropic,
            {
                "p_start": 300.0,
                "p_end": 250.0,
                "photo_interval": 600.0 * ps,
                "name": "(iv) swelling",
            },
        ),
        (
            small_strain_cycles,
            {
                "law": ModifiedHyperbola.kasaoka(250.0),
                "p_eff": 250.0,
                "photo_interval": 5.0 * ps,
                "name": "(v) cycles p'=250",
            },
        ),
        (
            monotonic_undrained,
            {
                "law": ModifiedHyperbola.kasaoka(250.0),
                "p_eff": 250.0,
                "intervals": ((0.01, 30.0 * ps), (0.15, 600.0 * ps)),
                "name": "(vi) monotonic",
            },
        ),
    ]
    out = []
    previous: list[Deformation] = []
    h, r, axis = first["height"], first["radius"], np.asarray(first["axis"], dtype=np.float64)
    for fn, kw in specs:
        start = {"height": h, "radius": r, "axis": (float(axis[0]), float(axis[1]))}
        stage = fn(**kw, **{**given, **start})
        cumulative = compose(*previous, stage.deformation) if previous else stage.deformation
        out.append((stage, cumulative))
        previous.append(stage.final())
        h, r = stage.end_height, stage.end_radius
        if isinstance(stage.deformation, Lubricated):
            axis = axis + stage.deformation.drift_vector(stage.times[-1])[[0, 2]]
    return out


# --- ground truth -----------------------------------------------------------------------


def ground_truth(
    specimen: Specimen,
    deformation: Deformation | Stage,
    times=None,
    faces=FACES,
    *,
    half_angle: float = math.radians(50.0),
) -> xr.Dataset:
    """True current target positions as the 3D-points contract.

    Parameters
    ----------
    specimen : Specimen
    deformation : Deformation or Stage
        A Stage gives its deformation and, by default, its times.
    times : array_like, optional
        (n,) times (s) at which to evaluate; default the stage's photo times.
    faces : sequence of str
        Faces to include, from :data:`~stereotriax.synthetic.specimen.FACES`.
    half_angle : float
        A face sees the non-hidden targets with ``theta0`` within this angle (rad) of
        its centre (:data:`~stereotriax.synthetic.specimen.FACE_THETA`).

    Returns
    -------
    xarray.Dataset
        Dims ``(time, face, target)``: ``x``, ``y``, ``z`` (mm; NaN where the face does
        not see the target). Coordinates ``time`` (s), ``face``, ``target``,
        ``row(target)``, ``col(target)`` (global labels), ``kind(target)``,
        ``Y0(face, target)``, ``theta0(face, target)`` (NaN where unseen),
        ``face_row(face, target)``, ``face_col(face, target)`` (labels from each
        face's own reference intersection; -9999 where unseen) and
        ``visible(face, target)``.

    Examples
    --------
    >>> from stereotriax.synthetic import HomogeneousStrain, Specimen, ground_truth
    >>> gt = ground_truth(Specimen(), HomogeneousStrain(eps_a=0.01), [0.0, 1.0])
    >>> gt["x"].dims, int(gt["visible"].sel(face="front").sum())
    (('time', 'face', 'target'), 247)
    """
    if isinstance(deformation, Stage):
        if times is None:
            times = deformation.times
        deformation = deformation.deformation
    if not isinstance(deformation, Deformation):
        raise TypeError(f"deformation must be a Deformation or Stage; got {type(deformation)}")
    if times is None:
        raise ValueError("times is required unless a Stage is passed")
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    faces = tuple(faces)
    for f in faces:
        check_choice("face", f, FACE_THETA)
    tg = specimen.targets()
    xyz0 = np.stack([tg["x"].values, tg["y"].values, tg["z"].values], axis=-1)
    cur = np.stack([deformation(xyz0, float(t)) for t in times])  # (time, target, 3)
    labels = [specimen.labels_for_face(f, half_angle=half_angle) for f in faces]
    vis = np.stack([lab["visible"].values for lab in labels])  # (face, target)
    mask = np.where(vis, 1.0, np.nan)
    data = {
        c: (("time", "face", "target"), cur[:, None, :, k] * mask) for k, c in enumerate("xyz")
    }
    missing = np.int64(-9999)
    ds = xr.Dataset(
        data,
        coords={
            "time": ("time", times, {"long_name": "time", "units": "s"}),
            "face": list(faces),
            "target": tg["target"].values,
            "row": ("target", tg["row"].values),
            "col": ("target", tg["col"].values),
            "kind": ("target", tg["kind"].values),
            "Y0": (("face", "target"), tg["Y0"].values[None, :] * mask),
            "theta0": (("face", "target"), tg["theta0"].values[None, :] * mask),
            "face_row": (
                ("face", "target"),
                np.stack(
                    [
                        np.where(vis[k], lab["face_row"].values, missing)
                        for k, lab in enumerate(labels)
                    ]
                ),
            ),
            "face_col": (
                ("face", "target"),
                np.stack(
                    [
                        np.where(vis[k], lab["face_col"].values, missing)
                        for k, lab in enumerate(labels)
                    ]
                ),
            ),
            "visible": (("face", "target"), vis),
        },
        attrs={"half_angle": half_angle, "source": "stereotriax.synthetic ground truth"},
    )
    return vocabulary.annotate(ds)
