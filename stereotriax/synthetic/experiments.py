"""Shared set-up of the mechanics notebooks: chained stages and "measured" 3D points.

The image pipeline (rendering, tracking, triangulation) is too slow for stages of
hundreds of photographs, so the mechanics notebooks (06-09) start from the synthetic
ground truth and add measurement error at the precision the paper reports for
relative displacements (0.002 mm in the image plane, 0.003 mm in depth, per frame)
plus a slow drift common to all targets of a face (camera and cell movement).
Notebook 03 measures that precision from rendered images.

* :func:`measured_points` - ground-truth points + per-frame noise + common drift.
* :func:`chain` - several :class:`~stereotriax.synthetic.stages.Stage` run one after
  the other as one stage (e.g. consolidation, creep and swelling, whose strains the
  paper counts from the start of consolidation).
* :func:`consolidation_swelling` - the paper's stages (ii)-(iv), chained.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Unpack

import numpy as np
import xarray as xr

from .. import vocabulary
from .._validation import check_choice
from .deform import Deformation, Lubricated
from .specimen import FACE_THETA
from .stages import _DRAINED_DEFAULTS, DrainedSetup, Stage, _stage_setup, creep, isotropic

__all__ = [
    "PAPER_PRECISION",
    "PAPER_VOID_RATIO",
    "Chained",
    "chain",
    "consolidation_swelling",
    "measured_points",
]

#: The paper's precision of relative displacements per frame (mm): along the face's
#: horizontal image direction, vertical, and in depth (the pair's viewing direction).
PAPER_PRECISION: tuple[float, float, float] = (0.002, 0.002, 0.003)


def _smooth_walk(rng: np.random.Generator, n: int, size: tuple[int, ...], rms: float):
    """Slow random walks ``(n, *size)`` starting at 0, scaled to ``rms`` over time."""
    if n < 2 or rms == 0:
        return np.zeros((n, *size))
    steps = rng.normal(size=(n, *size))
    walk = np.cumsum(steps, axis=0)
    walk -= walk[:1]
    scale = np.sqrt(np.mean(walk**2, axis=0, keepdims=True))
    return rms * walk / np.where(scale > 0, scale, 1.0)


def measured_points(
    truth: xr.Dataset,
    *,
    rng: np.random.Generator,
    sigma: Sequence[float] = PAPER_PRECISION,
    drift: float = 0.002,
) -> xr.Dataset:
    """Ground-truth points with measurement error, as the pipeline would deliver them.

    Parameters
    ----------
    truth : xr.Dataset
        3D points over ``(time, face, target)`` (e.g.
        :func:`~stereotriax.synthetic.stages.ground_truth`); faces named as in
        :data:`~stereotriax.synthetic.specimen.FACE_THETA`.
    rng : numpy.random.Generator
        Source of all randomness.
    sigma : (3,) float
        Standard deviation (mm) of the independent per-frame, per-target error in the
        face's frame: horizontal in the image (tangential at the face centre),
        vertical (world ``y``) and depth (radial at the face centre, the camera
        pair's viewing direction). Default :data:`PAPER_PRECISION`.
    drift : float
        RMS (mm) over the series of a slow random-walk translation common to all
        targets of a face (independent per face and axis), starting at 0.

    Returns
    -------
    xr.Dataset
        A copy of ``truth`` with noisy ``x``, ``y``, ``z`` (NaN kept where a face does
        not see a target) and attrs ``sigma`` and ``drift``.

    Notes
    -----
    Relative displacements (to a reference target of the same face) cancel the drift,
    as in the paper's Fig. 7; strains from differences of neighbouring targets and the
    regression slope of the ``dY - Y`` profile are insensitive to it; the nominal
    radial strain about the cell axis is not.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
    sig = np.asarray(sigma, dtype=np.float64)
    if sig.shape != (3,) or not np.all(np.isfinite(sig)) or np.any(sig < 0):
        raise ValueError(f"sigma must be three non-negative numbers (mm); got {sigma!r}")
    if not (math.isfinite(drift) and drift >= 0):
        raise ValueError(f"drift must be a non-negative number (mm); got {drift!r}")
    faces = [str(f) for f in truth["face"].values]
    for f in faces:
        check_choice("face", f, FACE_THETA)
    dims = ("time", "face", "target")
    xyz = np.stack([truth[v].transpose(*dims).values for v in "xyz"], axis=-1)
    t_, f_, n_, _ = xyz.shape
    th = np.array([FACE_THETA[f] for f in faces])
    # face frames (world components): tangential, vertical, depth (outward radial)
    tang = np.stack([np.cos(th), np.zeros(f_), -np.sin(th)], axis=-1)
    vert = np.tile([0.0, 1.0, 0.0], (f_, 1))
    depth = np.stack([np.sin(th), np.zeros(f_), np.cos(th)], axis=-1)
    basis = np.stack([tang, vert, depth], axis=-2)  # (face, 3 local, 3 world)
    local = rng.normal(size=(t_, f_, n_, 3)) * sig
    local = local + _smooth_walk(rng, t_, (f_, 1, 3), drift)
    noisy = xyz + np.einsum("tfnk,fkw->tfnw", local, basis)
    out = truth.copy()
    for k, v in enumerate("xyz"):
        out[v] = (dims, noisy[..., k], truth[v].attrs)
    out.attrs = {
        **truth.attrs,
        "source": "synthetic ground truth + measurement error (experiments.measured_points)",
        "sigma": tuple(float(s) for s in sig),
        "drift": float(drift),
    }
    return vocabulary.annotate(out)


@dataclass(frozen=True, kw_only=True)
class Chained(Deformation):
    """Stages one after the other, as one deformation.

    At time ``t`` in stage ``k``'s window: the earlier stages' end states, then stage
    ``k``'s deformation at ``t - offsets[k]``.

    Parameters
    ----------
    deformations : tuple of Deformation
        Each stage's own deformation (from its start state, its own time).
    offsets : tuple of float
        Start time of each stage on the chained clock, s (increasing, first 0).
    ends : tuple of float
        End time of each stage on its own clock, s.
    """

    deformations: tuple[Deformation, ...]
    offsets: tuple[float, ...]
    ends: tuple[float, ...]

    def _stage(self, t) -> int:
        k = int(np.searchsorted(np.asarray(self.offsets), float(t), side="right")) - 1
        return min(max(k, 0), len(self.deformations) - 1)

    def _apply(self, xyz, t):
        k = self._stage(t)
        for d, end in zip(self.deformations[:k], self.ends[:k], strict=True):
            xyz = d._apply(xyz, end)
        return self.deformations[k]._apply(xyz, float(t) - self.offsets[k])

    def _invert(self, xyz, t):
        k = self._stage(t)
        xyz = self.deformations[k]._invert(xyz, float(t) - self.offsets[k])
        for d, end in zip(self.deformations[:k][::-1], self.ends[:k][::-1], strict=True):
            xyz = d._invert(xyz, end)
        return xyz

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,).

        Products of the stages' stretches, each stage's field evaluated at the height
        the earlier stages moved the point to (the radial stretch about each stage's
        own axis; exact for the axisymmetric presets).
        """
        Y = np.asarray(Y, dtype=np.float64)
        k = self._stage(t)
        sa = np.ones(Y.shape)
        sr = np.ones(Y.shape)
        y = Y
        parts = [(d, e) for d, e in zip(self.deformations[:k], self.ends[:k], strict=True)]
        parts.append((self.deformations[k], float(t) - self.offsets[k]))
        for d, tt in parts:
            ea, er = d.strain(y, tt)
            sa = sa * (1 - ea)
            sr = sr * (1 - er)
            pts = np.stack([np.zeros(y.shape), y, np.zeros(y.shape)], axis=-1)
            if getattr(d, "axis", None) is not None:
                pts[..., 0], pts[..., 2] = d.axis
            y = d._apply(pts, tt)[..., 1]
        return 1 - sa, 1 - sr


def _axis_history(stage: Stage) -> np.ndarray:
    """True axis position (n, 2) = (x, z) over the stage's photo times."""
    d = stage.deformation
    base = np.asarray(getattr(d, "axis", (0.0, 0.0)), dtype=np.float64)
    out = np.tile(base, (stage.times.size, 1))
    if isinstance(d, Lubricated):
        out = out + np.stack([d.drift_vector(t)[[0, 2]] for t in stage.times])
    return out


def chain(stages: Sequence[Stage], *, name: str | None = None) -> Stage:
    """Join consecutive stages into one, with strains counted from the first start.

    Parameters
    ----------
    stages : sequence of Stage
        Stages built one after the other (each from the previous one's end height,
        radius and axis, as :func:`~stereotriax.synthetic.stages.paper_programme`
        does).
    name : str, optional

    Returns
    -------
    Stage
        Times on one clock (each later stage's first photo, a duplicate of the
        previous last one, dropped); ``truth`` with cumulative ``eps_a``, ``eps_v``,
        ``eps_r`` (nominal, from the first start), ``q``, ``p_eff``, the ram error
        terms, plus ``axis_x``, ``axis_z`` (mm, the true specimen axis) and
        ``stage`` (int, index of the stage); ``log`` with ``ram_displacement`` and
        ``volume_change`` cumulative (each stage's log offset by the previous stage's
        last logged value) and the other channels as logged; ``deformation`` a
        :class:`Chained`; ``height``, ``radius`` of the first stage.
    """
    stages = list(stages)
    if not stages:
        raise ValueError("stages is empty; pass at least one Stage")
    times, idx, truth_parts, log_parts, axes = [], [], [], [], []
    offset = 0.0
    offsets, ends = [], []
    sa, sv = 1.0, 1.0  # stretch products of the previous stages
    ram0 = vol0 = 0.0
    bed0 = comp0 = 0.0
    for k, st in enumerate(stages):
        keep = slice(None) if k == 0 else slice(1, None)
        tr = st.truth.isel(time=keep)
        lg = st.log.isel(time=keep)
        t = st.times[keep] + offset
        offsets.append(offset)
        ends.append(float(st.times[-1]))
        times.append(t)
        idx.append(np.full(t.size, k))
        ea = 1 - sa * (1 - tr["eps_a"].values)
        ev = 1 - sv * (1 - tr["eps_v"].values)
        truth_parts.append(
            {
                "eps_a": ea,
                "eps_v": ev,
                "q": tr["q"].values,
                "p_eff": tr["p_eff"].values,
                "ram_bedding": tr["ram_bedding"].values + bed0,
                "ram_compliance": tr["ram_compliance"].values + comp0,
            }
        )
        log_parts.append(
            {
                "axial_load": lg["axial_load"].values,
                "ram_displacement": lg["ram_displacement"].values + ram0,
                "volume_change": lg["volume_change"].values + vol0,
                "cell_pressure": lg["cell_pressure"].values,
                "pore_pressure": lg["pore_pressure"].values,
            }
        )
        axes.append(_axis_history(st)[keep])
        sa *= 1 - float(st.truth["eps_a"].values[-1])
        sv *= 1 - float(st.truth["eps_v"].values[-1])
        ram0 += float(st.log["ram_displacement"].values[-1])
        vol0 += float(st.log["volume_change"].values[-1])
        bed0 += float(st.truth["ram_bedding"].values[-1])
        comp0 += float(st.truth["ram_compliance"].values[-1])
        offset += float(st.times[-1])
    t = np.concatenate(times)
    coords = {"time": ("time", t, {"long_name": "time since the first stage start", "units": "s"})}

    def cat(parts, key):
        return np.concatenate([p[key] for p in parts])

    ea, ev = cat(truth_parts, "eps_a"), cat(truth_parts, "eps_v")
    ax = np.concatenate(axes)
    first = stages[0]
    label = name or " + ".join(s.name for s in stages)
    truth = xr.Dataset(
        {
            "eps_a": ("time", ea),
            "eps_v": ("time", ev),
            "eps_r": ("time", 1.0 - np.sqrt((1.0 - ev) / (1.0 - ea))),
            **{
                k: ("time", cat(truth_parts, k))
                for k in truth_parts[0]
                if k not in ("eps_a", "eps_v")
            },
            "axis_x": ("time", ax[:, 0], {"long_name": "true axis position x", "units": "mm"}),
            "axis_z": ("time", ax[:, 1], {"long_name": "true axis position z", "units": "mm"}),
            "stage": ("time", np.concatenate(idx), {"long_name": "stage index"}),
        },
        coords=coords,
        attrs={"stage": label, "height": first.height, "radius": first.radius},
    )
    log = xr.Dataset(
        {k: ("time", cat(log_parts, k)) for k in log_parts[0]},
        coords=coords,
        attrs={**first.log.attrs, "stage": label},
    )
    deformation = Chained(
        deformations=tuple(s.deformation for s in stages),
        offsets=tuple(offsets),
        ends=tuple(ends),
    )
    # the first stage's geometry and apparatus, the chained series
    return replace(
        first,
        name=label,
        times=t,
        truth=vocabulary.annotate(truth),
        log=vocabulary.annotate(log),
        deformation=deformation,
    )


#: Void ratios of the paper's Table 3 (at p' = 70 and 250 kPa) for Cases NL and L.
PAPER_VOID_RATIO: dict[str, tuple[float, float]] = {"NL": (1.038, 0.914), "L": (1.114, 0.923)}


def consolidation_swelling(
    case: str = "L",
    *,
    photo_scale: float = 1.0,
    e0: float | None = None,
    lambda_: float | None = None,
    kappa: float = 0.02,
    c_alpha: float = 0.004,
    **setup: Unpack[DrainedSetup],
) -> Stage:
    """The paper's stages (ii) compression to 300 kPa, (iii) creep, (iv) swelling to 250.

    Parameters
    ----------
    case : {"NL", "L", "uniform"}
        End condition (:class:`~stereotriax.synthetic.stages.StageSetup`).
    photo_scale : float
        Multiplies the photo intervals (600 s, 1800 s, 600 s).
    e0, lambda_ : float, optional
        Void ratio at the start and compression slope; default from the paper's
        Table 3 void ratios of ``case`` (70 -> 250 kPa), so that the synthetic
        volumetric strain of the three stages matches the paper's.
    kappa, c_alpha : float
        Swelling slope and creep coefficient.
    **setup
        :class:`~stereotriax.synthetic.stages.DrainedSetup` of the first stage
        (``height``, ``radius``, ``drift``, ``strain_ratio``, ``end_ratio``,
        ``apparatus``, ``rng``, ...), shared by the three.

    Returns
    -------
    Stage
        :func:`chain` of the three stages; ``truth["stage"]`` is 0, 1, 2.
    """
    setup = _stage_setup(consolidation_swelling, {**setup, "case": case}, _DRAINED_DEFAULTS)
    ev_paper = None
    e_paper = PAPER_VOID_RATIO.get(setup["case"], PAPER_VOID_RATIO["L"])
    if e0 is None:
        e0 = e_paper[0]
    if lambda_ is None:
        ev_paper = (e_paper[0] - e_paper[1]) / (1 + e_paper[0])
        creep_ev = c_alpha / (1 + e0) * math.log10(1 + 2700 * 60 / 3600)
        swell_ev = kappa / (1 + e0) * math.log(300 / 250)
        lambda_ = (ev_paper - creep_ev + swell_ev) * (1 + e0) / math.log(300 / 70)

    def iso(p_start, p_end, e, name, **start):  # stages (ii) and (iv)
        return isotropic(
            p_start=p_start, p_end=p_end, photo_interval=600.0 * photo_scale,
            lambda_=lambda_, kappa=kappa, e0=e, name=name, **{**setup, **start},
        )  # fmt: skip

    s2 = iso(70.0, 300.0, e0, "(ii) compression")

    def nxt(prev: Stage):
        axis = np.asarray(getattr(prev.deformation, "axis", (0.0, 0.0)), dtype=np.float64)
        if isinstance(prev.deformation, Lubricated):
            axis = axis + prev.deformation.drift_vector(prev.times[-1])[[0, 2]]
        return {
            "height": prev.end_height,
            "radius": prev.end_radius,
            "axis": (float(axis[0]), float(axis[1])),
        }

    e1 = e0 - (1 + e0) * float(s2.truth["eps_v"].values[-1])
    s3 = creep(
        p_eff=300.0,
        photo_interval=1800.0 * photo_scale,
        c_alpha=c_alpha,
        e0=e1,
        name="(iii) creep",
        **{**setup, **nxt(s2)},
    )
    e2 = e1 - (1 + e1) * float(s3.truth["eps_v"].values[-1])
    s4 = iso(300.0, 250.0, e2, "(iv) swelling", **nxt(s3))
    label = f"(ii)-(iv) consolidation, creep, swelling, Case {setup['case']}"
    out = chain([s2, s3, s4], name=label)
    out.truth.attrs["e0"] = float(e0)
    out.truth.attrs["lambda"] = float(lambda_)
    return out
