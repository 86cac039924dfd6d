"""The cell that finds itself: the cell axis refined from the specimen's first photos.

A triaxial cell is lifted off to set up the specimen and put back; its axis then sits
where the base's seat puts it, not exactly where the calibration sheet was wrapped.
The rays of a stereo pair traced through the nominal cell then miss each other, and
absolute positions, radii and volumes are off by a tenth of a millimetre or more
(``docs/algorithms.md``, "The cell's pose"). :func:`fit_cell` finds the actual axis
from the targets of the first frame: the four parameters of a free line (the axis
point in the horizontal plane and the axis direction) that, jointly over every face
looking through the cell, minimise the reprojection errors of the points
triangulated through it.

The method (variable projection): for a trial pose ``theta`` every target is
triangulated through the cell at that pose, reprojection-optimally
(:func:`~stereotriax.triangulate.triangulate` with ``refine=True``), and the residual
is the difference between the observed pixels and the pixels of that point through
the same cell. Gauss-Newton steps on ``theta`` use the Jacobian of these reduced
residuals by central differences (it contains the points' re-optimisation, so
``J^T J`` is the Schur complement of the full bundle's normal matrix). A Gaussian
prior ties the pose to the nominal one with the seating tolerance (default 1 mm and
0.5 degree, one standard deviation): a parameter that the photos determine well is
set by them, one they cannot see (an offset toward a single stereo pair) stays near
the nominal value instead of following the noise.

One stereo pair cannot tell an offset of the cell toward it from an error of the
typed water index (0.003 in the index reads as about 2 mm of that offset on the
paper's front pair). Each parameter's move under an index error of
``index_uncertainty`` is computed first; a parameter moved beyond :data:`CONFOUNDED`
is *held* at its nominal value, its standard error the seating tolerance, and the
others are refined.

Standard errors come from the Jacobian and the residuals: the pixel error ``s`` is
the RMS of the final residuals over their degrees of freedom (observations less
three per point), and the covariance is ``(J^T J / s^2 + P)^-1`` with ``P`` the
prior's precision. The residuals, not the calibration RMS, set ``s`` because they
measure the pixel scatter actually present in these photos (detection noise, dot
eccentricity, what the model leaves out). ``data_stderr`` is the same without the
prior (``s^2 (J^T J)^-1``): what the photos alone determine, the measure of
observability. The calibration's own error (the cameras' poses) is not in them.

The cell's state per frame, its water index from the logged temperature and its wall's
radii from the logged cell pressure (:mod:`stereotriax.media`), comes from
:func:`cell_states`; :func:`triangulate_states` triangulates a series through it,
vectorised over frames.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr

from stereotriax.camera import PinholeCamera
from stereotriax.errors import CellFitError, ConfigurationError
from stereotriax.refraction import RefractiveCell, _local_basis
from stereotriax.triangulate import triangulate
from stereotriax.vocabulary import STATUS, annotate

__all__ = [
    "CONFOUNDED",
    "INDEX_UNCERTAINTY",
    "MAX_OFFSET_MM",
    "MAX_TILT_DEG",
    "OBSERVABLE",
    "PARAMETERS",
    "SEATING_OFFSET_MM",
    "SEATING_TILT_DEG",
    "CellFit",
    "cell_states",
    "fit_cell",
    "fits_dataset",
    "refine_faces",
    "state_at",
    "states_from_log",
    "triangulate_states",
]

log = logging.getLogger(__name__)

#: The four pose parameters: offsets of the axis (mm) along the nominal frame's
#: ``x`` and ``z`` at the reference height, and tilts of its direction (degrees)
#: toward ``+x`` and ``+z``.
PARAMETERS = ("offset_x", "offset_z", "tilt_x", "tilt_z")
_UNITS = ("mm", "mm", "degree", "degree")
#: Seating tolerance of the cell (one standard deviation of the prior): how far a
#: re-seated cell plausibly sits from where the calibration sheet was wrapped.
SEATING_OFFSET_MM = 1.0
SEATING_TILT_DEG = 0.5
#: A refined pose farther than this from the nominal one stops the run
#: (:class:`~stereotriax.errors.CellFitError`): no seat puts a cell back so far off.
MAX_OFFSET_MM = 5.0
MAX_TILT_DEG = 2.0
#: How far the typed water index may be off, and how far that may move a refined
#: parameter (mm, degree) before it is held instead (:func:`fit_cell`).
INDEX_UNCERTAINTY = 0.003
CONFOUNDED = {"offset_x": 0.05, "offset_z": 0.05, "tilt_x": 0.02, "tilt_z": 0.02}
#: A parameter is *observable* when the photos alone (without the prior) determine it
#: within this standard error, so that twice it stays within the 0.05 mm and 0.02
#: degree the pose is wanted to.
OBSERVABLE = {"offset_x": 0.025, "offset_z": 0.025, "tilt_x": 0.01, "tilt_z": 0.01}
#: Central-difference steps of the Jacobian (mm, mm, degree, degree): the residuals
#: are smooth, and far above the 1e-6 px projection tolerance.
_STEPS = np.array([0.02, 0.02, 0.005, 0.005])
#: The Jacobian is taken again when the pose has moved this far since (mm, mm, degree,
#: degree); between, its last value serves (chord steps: it changes little).
_RELINEARISE = np.array([0.1, 0.1, 0.05, 0.05])
#: Central-difference step of the points' coordinates (mm).
_POINT_STEP = 1e-3
#: Convergence: a step below a tenth of a standard error, or below this (mm, mm,
#: degree, degree) where the pixels are nearly exact (the 1e-6 px projection
#: tolerance); or a step that lowers the cost (chi-square) by less than _CHI2_TOL.
_TOL = np.array([1e-5, 1e-5, 1e-6, 1e-6])
_CHI2_TOL = 1e-3
#: Floor of the pixel error (pixel) where the residuals vanish (exact projections).
_S_FLOOR = 1e-4
_TRI_OK = STATUS["triangulation"].ok
_FIT = STATUS["cell_fit"]


@dataclass(frozen=True, kw_only=True, eq=False)
class CellFit:
    """The cell's pose refined from the first frame (:func:`fit_cell`).

    Attributes
    ----------
    nominal, cell : RefractiveCell
        The cell as typed and the refined one (same radii and indices; its
        ``axis_point`` is the refined axis at the reference height).
    values, stderr, data_stderr : dict
        By :data:`PARAMETERS`: the refined pose relative to the nominal one (mm,
        degree), its standard error with the seating prior, and without it (what the
        photos alone determine).
    covariance : ndarray, shape (4, 4)
        Posterior covariance of the parameters (mm and degree).
    reference_height : float
        Where along the nominal axis the offsets are measured (mm): the foot of the
        targets' centroid, so that offsets and tilts hardly correlate.
    residual_px : float
        RMS reprojection residual at the refined pose over its degrees of freedom
        (the pixel error ``s`` of the covariance), pixel.
    residual_nominal_px : float
        The same at the nominal pose.
    position_stderr : float
        RMS over the targets of the standard error of their 3D positions that the
        pose's covariance implies (mm).
    n_targets, n_rejected, iterations : int
        Targets used, targets left out as outliers, Gauss-Newton iterations.
    confounding : dict
        By parameter: how far an error of ``index_uncertainty`` in the water's index
        would move it (mm, degree), were it refined.
    held : tuple of str
        The parameters not refined (confounded with the index beyond
        :data:`CONFOUNDED`): held at the nominal value, their standard error the seating
        tolerance.
    """

    nominal: RefractiveCell
    cell: RefractiveCell
    values: dict
    stderr: dict
    data_stderr: dict
    covariance: np.ndarray
    reference_height: float
    residual_px: float
    residual_nominal_px: float
    position_stderr: float
    n_targets: int
    n_rejected: int
    iterations: int
    confounding: dict
    held: tuple

    @property
    def observable(self) -> dict:
        """By parameter: refined (not held), and within :data:`OBSERVABLE` from the photos."""
        return {
            p: bool(p not in self.held and self.data_stderr[p] <= OBSERVABLE[p])
            for p in PARAMETERS
        }

    def summary(self) -> dict:
        """A JSON-safe dictionary of the fit (values, standard errors, observability)."""
        return {
            "values": {p: float(v) for p, v in self.values.items()},
            "stderr": {p: float(v) for p, v in self.stderr.items()},
            "data_stderr": {p: float(v) for p, v in self.data_stderr.items()},
            "observable": self.observable,
            "held": list(self.held),
            "confounding": {p: float(v) for p, v in self.confounding.items()},
            "units": dict(zip(PARAMETERS, _UNITS, strict=True)),
            "axis_point_mm": list(self.cell.axis_point),
            "axis_direction": list(self.cell.axis_direction),
            "reference_height_mm": self.reference_height,
            "residual_px": self.residual_px,
            "residual_nominal_px": self.residual_nominal_px,
            "position_stderr_mm": self.position_stderr,
            "n_targets": self.n_targets,
            "n_rejected": self.n_rejected,
            "iterations": self.iterations,
        }


class _Pose:
    """The map from the four parameters to a cell, about a nominal cell."""

    def __init__(self, nominal: RefractiveCell, centroid: np.ndarray):
        self.nominal = nominal
        d0 = np.asarray(nominal.axis_direction)
        p0 = np.asarray(nominal.axis_point)
        basis = _local_basis(d0, 1)  # rows: e_x-like, the axis, e_z-like
        self.e1, self.d0, self.e2 = basis[0], basis[1], basis[2]
        self.q0 = p0 + ((centroid - p0) @ d0) * d0  # the nominal axis at the targets
        self.height = float(self.q0[1])

    def cell(self, theta, **fields) -> RefractiveCell:
        """The cell at pose ``theta``, with other fields of the cell changed as given."""
        ox, oz, tx, tz = (float(v) for v in theta)
        point = self.q0 + ox * self.e1 + oz * self.e2
        direction = self.d0 + math.tan(math.radians(tx)) * self.e1
        direction = direction + math.tan(math.radians(tz)) * self.e2
        return dataclasses.replace(
            self.nominal, axis_point=tuple(point), axis_direction=tuple(direction), **fields
        )


def _residuals(views, cell, keep):
    """Reduced residuals (pixel) and points per view at one cell.

    Each view's targets in ``keep`` are triangulated reprojection-optimally through
    ``cell`` and reprojected. Returns the residuals per view, ``(n_k, 2 n_camera)``
    (target-major; 0 where a camera does not see the target), the points ``(n_k, 3)``
    (NaN where the triangulation or a projection fails) and the number that failed.
    """
    res, pts, failed = [], [], 0
    for (cams, uv), k in zip(views, keep, strict=True):
        obs = uv[:, k]
        tri = triangulate(cams, obs, cell, refine=True)
        proj = np.stack([cell.project(c, tri.points)[0] for c in cams])
        r = proj - obs
        seen = np.isfinite(obs).all(-1)
        bad = (seen & ~np.isfinite(r).all(-1)).any(0) | (tri.status != _TRI_OK)
        failed += int(bad.sum())
        r = np.where(seen[..., None] & ~bad[:, None], r, 0.0)
        res.append(r.transpose(1, 0, 2).reshape(int(k.sum()), -1))
        pts.append(np.where(bad[:, None], np.nan, tri.points))
    return res, pts, failed


def _flat(res) -> np.ndarray:
    return np.concatenate([r.reshape(-1) for r in res])


def _rows(res, *pts) -> np.ndarray:
    """The entries of the flat residuals whose target has a point in every ``pts``."""
    return np.concatenate([
        np.repeat(np.all([np.isfinite(p[v]).all(-1) for p in pts], 0), r.shape[1])
        for v, r in enumerate(res)
    ])  # fmt: skip


def _jacobian(views, pose, theta, keep, pts, extra=()):
    """Jacobian ``(m, 4)`` of the reduced residuals, and ``dX/dtheta (n, 3, 4)`` per view.

    ``extra``: ``(field, step)`` of other fields of the cell (e.g. ``n_water``) whose
    columns follow the pose's (``(m, 4 + len(extra))``).

    The points are held at their optimum ``X(theta)`` (``pts``, from
    :func:`_residuals`): ``J_theta`` (pixels of the fixed points through the moved
    cell) and ``J_X`` (pixels of the moved points) by central differences. Eliminating
    each point's three coordinates (the Schur complement: ``J_theta`` projected off the
    columns of ``J_X``) gives the Jacobian of the residuals with the points
    re-optimised, and ``dX/dtheta = -(J_X^T J_X)^-1 J_X^T J_theta``.
    """
    cell = pose.cell(theta)
    cols, dpts = [], []
    for (cams, uv), k, X in zip(views, keep, pts, strict=True):
        use = np.isfinite(uv[:, k]).all(-1) & np.isfinite(X).all(-1)  # (camera, n)

        def pixels(cl, Y, cams=cams):
            return np.stack([cl.project(c, Y)[0] for c in cams])  # (camera, n, 2)

        jt = []
        for i, h in enumerate(_STEPS):
            e = np.zeros(4)
            e[i] = h
            up, down = pixels(pose.cell(theta + e), X), pixels(pose.cell(theta - e), X)
            jt.append((up - down) / (2 * h))
        for name, h in extra:
            value = getattr(cell, name)
            up = pixels(pose.cell(theta, **{name: value + h}), X)
            jt.append((up - pixels(pose.cell(theta, **{name: value - h}), X)) / (2 * h))
        n_cam, n = use.shape
        moved = X[None] + _POINT_STEP * np.concatenate([np.eye(3), -np.eye(3)])[:, None]
        px = pixels(cell, moved.reshape(-1, 3)).reshape(n_cam, 6, n, 2)  # one call a camera
        jx = [(px[:, i] - px[:, i + 3]) / (2 * _POINT_STEP) for i in range(3)]
        Jt, JX = (
            np.where(use[..., None, None], np.stack(a, -1), 0.0)
            .transpose(1, 0, 2, 3)
            .reshape(n, 2 * n_cam, -1)
            for a in (jt, jx)
        )
        N = np.einsum("nri,nrj->nij", JX, JX)
        dX = -np.linalg.pinv(N) @ np.einsum("nri,nrj->nij", JX, Jt)  # (n, 3, 4)
        cols.append((Jt + JX @ dX).reshape(-1, Jt.shape[-1]))
        dpts.append(dX)
    return np.concatenate(cols), dpts


def _dof(views, keep) -> int:
    """Degrees of freedom of the residuals: observations less three per point, less 4."""
    n_obs = sum(
        2 * int(np.isfinite(uv[:, k]).all(-1).sum())
        for (_, uv), k in zip(views, keep, strict=True)
    )
    n_pts = sum(int(k.sum()) for k in keep)
    return n_obs - 3 * n_pts - 4


def _check_positive(**options) -> None:
    for name, value in options.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number; got {value!r}")


def _check_views(views, cell):
    if not isinstance(cell, RefractiveCell):
        raise TypeError(f"cell must be a RefractiveCell; got {type(cell).__name__}")
    out = []
    for i, view in enumerate(views):
        try:
            cams, uv = view
        except (TypeError, ValueError) as exc:
            raise TypeError(f"views[{i}] must be a (cameras, uv) pair") from exc
        cams = list(cams)
        if len(cams) < 2 or not all(isinstance(c, PinholeCamera) for c in cams):
            raise TypeError(f"views[{i}] needs two or more PinholeCamera")
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 3 or uv.shape[0] != len(cams) or uv.shape[-1] != 2:
            raise ValueError(
                f"views[{i}] uv must have shape ({len(cams)}, n_target, 2); got {uv.shape}"
            )
        out.append((cams, uv))
    if not out:
        raise ValueError("views is empty: fit_cell needs at least one face's first frame")
    return out


def fit_cell(
    views: Sequence[tuple[Sequence[PinholeCamera], np.ndarray]],
    cell: RefractiveCell,
    *,
    seating_offset: float = SEATING_OFFSET_MM,
    seating_tilt: float = SEATING_TILT_DEG,
    max_offset: float = MAX_OFFSET_MM,
    max_tilt: float = MAX_TILT_DEG,
    index_uncertainty: float = INDEX_UNCERTAINTY,
    max_iter: int = 8,
    min_targets: int = 12,
) -> CellFit:
    """Refine the cell's axis from the targets that every face sees through it.

    Parameters
    ----------
    views : sequence of (cameras, uv)
        One entry per face looking through the cell: its calibrated cameras and the
        first frame's pixels of its targets, ``uv (n_camera, n_target, 2)`` with NaN
        where a camera does not see a target (matched by label,
        :func:`stereotriax.rig.match_views`).
    cell : RefractiveCell
        The nominal cell (what the user typed): radii and indices are kept, the axis
        is refined.
    seating_offset, seating_tilt
        Standard deviation of the prior on the offsets (mm) and the tilts (degree):
        how far a re-seated cell plausibly sits from where it was calibrated.
    max_offset, max_tilt
        A refined pose farther from the nominal one than this (mm, degree) is refused.
    index_uncertainty
        How far the typed water index may be off (default 0.003: 1.33 typed for water
        at 20 degC, 1.3330). A parameter that an index error of this size would move by
        more than :data:`CONFOUNDED` is not refined but held at its nominal value, with
        the seating tolerance as its standard error: the photos cannot tell it from the
        index (with one stereo pair, the offset toward the cameras).
    max_iter
        Gauss-Newton iterations.
    min_targets
        Fewest targets (seen by two cameras) to fit at all.

    Returns
    -------
    CellFit

    Raises
    ------
    CellFitError
        Too few targets triangulate, the fit does not converge, or it moves the cell
        farther than ``max_offset``/``max_tilt``: the message names the likely cause
        (cameras swapped, a wrong calibration file, a wrong cell, cameras moved).

    Notes
    -----
    Variable projection on the reprojection errors through the cell (the paper's
    Eq. 5-6 ray model, :doc:`/algorithms`, "The cell's pose"); see the module
    docstring for the standard errors.
    """
    views = _check_views(views, cell)
    _check_positive(
        index_uncertainty=index_uncertainty, seating_offset=seating_offset,
        seating_tilt=seating_tilt, max_offset=max_offset, max_tilt=max_tilt,
    )  # fmt: skip
    # the targets that triangulate through the nominal cell
    pairs = [np.isfinite(uv).all(-1).sum(0) >= 2 for _, uv in views]
    res, pts, _ = _residuals(views, cell, pairs)
    keep, res, pts, _ = _select(pairs, res, pts, None)
    n = int(sum(k.sum() for k in keep))
    if n < min_targets:
        raise CellFitError(
            f"only {n} targets seen by two cameras triangulate through the nominal cell; "
            f"the cell's pose needs at least {min_targets}. {_CAUSES}"
        )
    pose = _Pose(cell, np.concatenate(pts).mean(0))
    prior = 1.0 / np.array([seating_offset, seating_offset, seating_tilt, seating_tilt]) ** 2
    J, dpts = _jacobian(views, pose, np.zeros(4), keep, pts, extra=(("n_water", 1e-4),))
    free, bias = _unconfounded(J[:, :4], J[:, 4] * index_uncertainty)
    r = _flat(res)
    s_nominal = math.sqrt(float(r @ r) / max(_dof(views, keep), 1))
    state = {"theta": np.zeros(4), "at": np.zeros(4), "keep": keep, "res": res, "pts": pts,
             "J": J[:, :4], "dpts": [d[..., :4] for d in dpts], "iterations": 0}  # fmt: skip
    limits = (max_offset, max_tilt, max_iter)
    _gauss_newton(views, pose, state, prior, free, limits)
    # outliers judged at the solution (at the nominal pose a departure's residuals are
    # no noise), left out, and the fit finished without them
    state["keep"], state["res"], state["pts"], n_rejected = _select(
        state["keep"], state["res"], state["pts"], 5.0
    )
    if n_rejected:
        state["at"] = np.full(4, np.inf)
        _gauss_newton(views, pose, state, prior, free, limits)
    theta = state["theta"]
    if np.any(np.abs(theta - state["at"]) > _RELINEARISE):  # the covariance's Jacobian
        state["J"], state["dpts"] = _jacobian(views, pose, theta, state["keep"], state["pts"])
    r = _flat(state["res"])
    linear = (r, state["J"], state["dpts"])
    dof = _dof(views, state["keep"])
    return _result(pose, (theta, free, bias), linear, prior, dof, s_nominal, n_rejected,
                   state["iterations"], state["keep"])  # fmt: skip


def _gauss_newton(views, pose, state, prior, free, limits) -> None:
    """Gauss-Newton on the free parameters from ``state`` (updated in place).

    Chord steps: the Jacobian is taken again only when the pose has moved by more than
    :data:`_RELINEARISE` since; a step that does not lower the cost is halved.
    """
    max_offset, max_tilt, max_iter = limits
    theta, keep, pts = state["theta"], state["keep"], state["pts"]
    r = _flat(state["res"])
    n = int(sum(k.sum() for k in keep))
    dof = _dof(views, keep)
    for _ in range(max_iter):
        state["iterations"] += 1
        if np.any(np.abs(theta - state["at"]) > _RELINEARISE):
            state["J"], state["dpts"] = _jacobian(views, pose, theta, keep, pts)
            state["at"] = theta.copy()
        s2 = max(float(r @ r) / max(dof, 1), _S_FLOOR**2)
        Jf = state["J"][:, free]
        A = Jf.T @ Jf / s2 + np.diag(prior[free])
        step, sd = np.zeros(4), np.full(4, np.inf)
        step[free] = -np.linalg.solve(A, Jf.T @ r / s2 + prior[free] * theta[free])
        sd[free] = np.sqrt(np.diag(np.linalg.inv(A)))
        if np.all(np.abs(step) < np.maximum(0.1 * sd, _TOL)):
            return  # the Gauss-Newton step is immaterial: theta is the minimum
        trial = step
        for _ in range(6):  # halve a step that does not lower the cost
            res, pts_new, failed = _residuals(views, pose.cell(theta + trial), keep)
            r_new = _flat(res)
            both = _rows(state["res"], pts, pts_new)  # the targets valid before and after
            cost = float(r[both] @ r[both]) / s2 + float(prior @ theta**2)
            new = float(r_new[both] @ r_new[both]) / s2 + float(prior @ (theta + trial) ** 2)
            if new <= cost and failed * 10 <= n:
                break
            trial = 0.5 * trial
        else:
            # no lower cost along the step: at the minimum within the numerical noise of
            # the residuals if the step is small; a step of a stale Jacobian is taken
            # again from a fresh one; else lost
            if np.all(np.abs(step) <= 0.1 * sd):
                return
            if np.any(state["at"] != theta):
                state["at"] = np.full(4, np.inf)
                continue
            break
        theta = theta + trial
        state.update(theta=theta, res=res, pts=pts_new)
        r, pts = r_new, pts_new
        _check_plausible(theta, max_offset, max_tilt)
        if cost - new < _CHI2_TOL:
            return  # the cost no longer moves: the steps are the residuals' noise
    raise CellFitError(
        f"the cell's pose did not converge in {state['iterations']} iterations (last pose "
        f"{_describe(theta)}). {_CAUSES}"
    )


def _result(pose, fit, linear, prior, dof, s_nominal, n_rejected, iterations, keep):
    """The :class:`CellFit` at the converged pose: covariances and position errors.

    ``fit``: the pose, the mask of the refined parameters and the pose change an index
    error would cause; ``linear``: the residuals, their Jacobian and the points'
    derivatives at the pose. A held parameter has the prior's variance, and the refined
    ones carry what it does to them (they were fitted with it at its nominal value).
    """
    theta, free, bias = fit
    r, J, dpts = linear
    s2 = max(float(r @ r) / max(dof, 1), _S_FLOOR**2)
    # the refined parameters given the held ones, and what the held ones' uncertainty
    # (the seating tolerance) does to them through G = d theta_free / d theta_held
    Jf, Jh = J[:, free], J[:, ~free]
    cf = np.linalg.inv(Jf.T @ Jf / s2 + np.diag(prior[free]))
    G = -cf @ Jf.T @ Jh / s2
    sh = np.diag(1.0 / prior[~free])
    cov = np.diag(1.0 / prior)
    cov[np.ix_(free, free)] = cf + G @ sh @ G.T
    cov[np.ix_(free, ~free)] = G @ sh
    cov[np.ix_(~free, free)] = sh @ G.T
    try:  # what the photos alone determine, had every parameter been refined
        data_sd = np.sqrt(np.clip(np.diag(np.linalg.inv(J.T @ J / s2)), 0, None))
    except np.linalg.LinAlgError:
        data_sd = np.full(4, np.inf)
    # standard error of each target's position from the pose's covariance
    S = np.concatenate(dpts)  # (n, 3, n_parameter)
    var = np.einsum("nai,ij,naj->n", S, cov, S)
    pos_sd = float(np.sqrt(np.nanmean(var)))
    return CellFit(
        nominal=pose.nominal,
        cell=pose.cell(theta),
        values=dict(zip(PARAMETERS, theta.tolist(), strict=True)),
        stderr=dict(zip(PARAMETERS, np.sqrt(np.diag(cov)).tolist(), strict=True)),
        data_stderr=dict(zip(PARAMETERS, data_sd.tolist(), strict=True)),
        confounding=dict(zip(PARAMETERS, bias.tolist(), strict=True)),
        held=tuple(p for p, f in zip(PARAMETERS, free, strict=True) if not f),
        covariance=cov,
        reference_height=pose.height,
        residual_px=math.sqrt(s2),
        residual_nominal_px=s_nominal,
        position_stderr=pos_sd,
        n_targets=int(sum(k.sum() for k in keep)),
        n_rejected=n_rejected,
        iterations=iterations,
    )


def _unconfounded(J, column):
    """The parameters an index error does not move far, and how far it moves each.

    ``column``: the residuals' change for an index error of the stated size. The pose
    change it would cause, ``-(J^T J)^-1 J^T column``, is compared with
    :data:`CONFOUNDED`; the worst parameter beyond it is held and the others solved
    again, until every refined one stays within.
    """
    free = np.ones(4, dtype=bool)
    limit = np.array([CONFOUNDED[p] for p in PARAMETERS])
    report = np.zeros(4)  # a held parameter: the move that held it
    while True:
        bias = np.zeros(4)
        bias[free] = -np.linalg.lstsq(J[:, free], column, rcond=None)[0]
        report[free] = bias[free]
        ratio = np.where(free, np.abs(bias) / limit, 0.0)
        if ratio.max() <= 1.0 or free.sum() == 1:
            return free, report
        free[np.argmax(ratio)] = False


def _select(keep, res, pts, limit):
    """The targets to fit: triangulated, and within ``limit`` robust deviations.

    ``keep``: the masks per view over all targets of those in ``res`` and ``pts``;
    ``limit`` None: no residual test. Returns the new masks, the residuals and points of
    the selected targets, and the number of outliers left out.
    """
    keep_out, res_out, pts_out, n_out = [], [], [], 0
    for k, r, p in zip(keep, res, pts, strict=True):
        ok = np.isfinite(p).all(-1)
        out = np.zeros_like(ok)
        if limit is not None and ok.any():
            norm = np.sqrt((r**2).sum(-1))
            out = ok & (norm > limit * (1.4826 * np.median(norm[ok]) + 1e-9))
        n_out += int(out.sum())
        sel = ok & ~out
        k = k.copy()
        k[np.flatnonzero(k)[~sel]] = False
        keep_out.append(k)
        res_out.append(r[sel])
        pts_out.append(p[sel])
    return keep_out, res_out, pts_out, n_out


_CAUSES = (
    "Likely causes: the cameras' photos are swapped, the calibration file belongs to "
    "other cameras or an earlier set-up, a camera moved after calibration, or the cell "
    "typed is wrong (radii, refractive indices)."
)


def _describe(theta) -> str:
    return ", ".join(
        f"{p} {v:+.3g} {u}" for p, v, u in zip(PARAMETERS, list(theta), _UNITS, strict=True)
    )


def _check_plausible(theta, max_offset, max_tilt) -> None:
    off = float(np.hypot(theta[0], theta[1]))
    tilt = float(np.degrees(np.arctan(np.hypot(*np.tan(np.radians(theta[2:]))))))
    if off > max_offset or tilt > max_tilt:
        raise CellFitError(
            f"refining the cell's pose from the first frame moves its axis "
            f"{off:.2f} mm and tilts it {tilt:.2f} degrees from the nominal cell "
            f"({_describe(theta)}), beyond the plausible {max_offset:g} mm and "
            f"{max_tilt:g} degrees (options max_offset, max_tilt). {_CAUSES}"
        )


def fits_dataset(fits: dict) -> xr.Dataset:
    """The ``cell`` group of the results: the refined pose of each face's cell.

    Parameters
    ----------
    fits
        :class:`CellFit` (or None where the cell was not refined) by face name.

    Returns
    -------
    xarray.Dataset
        Over ``face``: ``cell_<p>`` (mm or degree), ``cell_<p>_stderr``,
        ``cell_<p>_data_stderr``, ``cell_<p>_confounding`` (the move an index error of
        ``index_uncertainty`` would cause) and ``cell_<p>_held`` (1: held at the typed
        value) for each ``p`` of :data:`PARAMETERS`;
        ``cell_axis_point`` (mm) and ``cell_axis_direction`` (1) over
        ``(face, axis)``; ``cell_reference_height`` (mm), ``cell_residual_px`` and
        ``cell_residual_nominal_px`` (pixel), ``cell_position_stderr`` (mm),
        ``cell_fit_targets`` (1), ``cell_fit_status`` (``STATUS["cell_fit"]``).
    """
    faces = list(fits)
    data = {}
    keys = (("", "values"), ("_stderr", "stderr"), ("_data_stderr", "data_stderr"),
            ("_confounding", "confounding"))  # fmt: skip
    for p in PARAMETERS:
        for sfx, key in keys:
            data[f"cell_{p}{sfx}"] = (
                "face",
                [np.nan if f is None else getattr(f, key)[p] for f in fits.values()],
            )
        held = [1 if f is None or p in f.held else 0 for f in fits.values()]
        data[f"cell_{p}_held"] = ("face", np.array(held, dtype=np.int8))

    def vec(get):
        return (
            ("face", "axis"),
            [[np.nan] * 3 if f is None else list(get(f)) for f in fits.values()],
        )

    data["cell_axis_point"] = vec(lambda f: f.cell.axis_point)
    data["cell_axis_direction"] = vec(lambda f: f.cell.axis_direction)
    for name, attr in (
        ("cell_reference_height", "reference_height"),
        ("cell_residual_px", "residual_px"),
        ("cell_residual_nominal_px", "residual_nominal_px"),
        ("cell_position_stderr", "position_stderr"),
    ):
        data[name] = ("face", [np.nan if f is None else getattr(f, attr) for f in fits.values()])
    data["cell_fit_targets"] = ("face", [0 if f is None else f.n_targets for f in fits.values()])
    status = [_FIT.not_fitted if f is None else _FIT.fitted for f in fits.values()]
    data["cell_fit_status"] = ("face", np.array(status, dtype=np.int8))
    ds = xr.Dataset(data, coords={"face": faces, "axis": ["x", "y", "z"]})
    return annotate(ds, cell_fit_status=_FIT)


def refine_faces(faces, uvs: dict, **options) -> tuple[list, dict]:
    """The faces with their cells' poses refined jointly from the first frame.

    Parameters
    ----------
    faces
        :class:`~stereotriax.rig.Face` objects (anything with ``name``, ``cameras``
        and ``cell``).
    uvs
        By face name: the first frame's pixels of its targets, ``(n_camera, n_target,
        2)``, NaN where unseen (:func:`~stereotriax.rig.match_views`).
    **options
        Passed to :func:`fit_cell`.

    Returns
    -------
    faces : list
        The faces, each looking through its refined cell (the same object where the
        face has no :class:`~stereotriax.refraction.RefractiveCell`).
    fits : dict
        :class:`CellFit` by face name, None where not refined. Faces that type the
        same cell share one fit over all their targets; a cell seen by fewer than
        ``min_targets`` targets keeps its nominal pose, with a warning.
    """
    groups: dict = {}
    for f in faces:
        if isinstance(f.cell, RefractiveCell):
            groups.setdefault(f.cell, []).append(f)
    fits = {f.name: None for f in faces}
    for cell, members in groups.items():
        views = [(list(f.cameras.values()), uvs[f.name]) for f in members]
        n = sum(int((np.isfinite(uv).all(-1).sum(0) >= 2).sum()) for _, uv in views)
        if n < options.get("min_targets", 12):
            log.warning(
                "faces %s: only %d targets seen by two cameras; the cell keeps its nominal "
                "pose", [f.name for f in members], n,
            )  # fmt: skip
            continue
        fit = fit_cell(views, cell, **options)
        log.info(
            "faces %s: cell pose refined (%s; residual %.3g px, %.3g px through the "
            "nominal cell)", [f.name for f in members], _describe(fit.values.values()),
            fit.residual_px, fit.residual_nominal_px,
        )  # fmt: skip
        for f in members:
            fits[f.name] = fit
    out = [dataclasses.replace(f, cell=fits[f.name].cell) if fits[f.name] else f for f in faces]
    return out, fits


# --- the cell's state per frame: water index and wall radii ------------------------------

#: The cell's fields that may change per frame, with the central-difference step of
#: their linearisation and the width of a frame group linearised about one centre.
_STATE = {
    "n_water": (1e-4, 5e-4),
    "outer_radius": (0.01, 0.05),
    "inner_radius": (0.01, 0.05),
}


def cell_states(cell, times, *, temperature=None, pressure=None, modulus=None, poisson=None):
    """The cell's water index and wall radii at each photo, from the test log.

    Parameters
    ----------
    cell : RefractiveCell
        The cell as typed (its radii at zero cell pressure).
    times : array_like, shape (T,)
        The photo times (the ``time`` coordinate of the result).
    temperature : array_like, shape (T,), optional
        Cell water temperature at each photo, degC: the water's index by IAPWS R9-97
        at 589.3 nm, relative to air (:func:`stereotriax.media.water_index`).
    pressure : array_like, shape (T,), optional
        Cell pressure at each photo, kPa over atmospheric: the wall's radii by Lame's
        thick-walled cylinder with open ends (:func:`stereotriax.media.lame_radii`).
    modulus, poisson
        The wall's Young's modulus (MPa) and Poisson's ratio; default acrylic's
        (:data:`stereotriax.media.ACRYLIC_YOUNGS_MODULUS_MPA`, ``ACRYLIC_POISSON``).

    Returns
    -------
    xarray.Dataset
        Over ``time``: ``n_water`` (1) with a temperature, ``outer_radius`` and
        ``inner_radius`` (mm) with a pressure; NaN where the log has no value (the
        typed cell is used there).
    """
    from stereotriax import media

    times = np.asarray(times)
    data = {}
    if temperature is not None:
        t = np.asarray(temperature, dtype=float)
        n = np.full(t.shape, np.nan)
        ok = np.isfinite(t)
        n[ok] = media.water_index(t[ok])
        data["n_water"] = ("time", n)
    if pressure is not None:
        p = np.asarray(pressure, dtype=float)
        ok = np.isfinite(p)
        kw = {}
        if modulus is not None:
            kw["youngs_modulus_mpa"] = modulus
        if poisson is not None:
            kw["poisson"] = poisson
        radii = media.lame_radii(cell.outer_radius, cell.inner_radius, p[ok], **kw)
        for name, value in (("outer_radius", radii.outer), ("inner_radius", radii.inner)):
            arr = np.full(p.shape, np.nan)
            arr[ok] = value
            data[name] = ("time", arr)
    return annotate(xr.Dataset(data, coords={"time": times}))


def triangulate_states(cameras, uv, cell, states=None, *, refine: bool = False):
    """Triangulate ``(N, T, L, 2)`` pixels through a cell whose state changes per frame.

    Parameters
    ----------
    cameras, refine
        As :func:`~stereotriax.triangulate.triangulate`.
    uv : ndarray, shape (N, T, L, 2)
        Pixels over cameras, frames and targets.
    cell
        The cell (its pose); any cell or None when ``states`` is None.
    states : xarray.Dataset, optional
        Over ``time`` (length T): any of ``n_water``, ``outer_radius``,
        ``inner_radius`` per frame (:func:`cell_states`); NaN keeps the cell's value.

    Returns
    -------
    Triangulation
        As :func:`~stereotriax.triangulate.triangulate`, over ``(T, L)``.

    Notes
    -----
    Vectorised over frames and targets: the frames are grouped by their state (groups
    of at most 5e-4 in the water index and 0.05 mm in the radii), and each group is
    triangulated through the cell at its median state and linearised about it
    (central differences, one pair of triangulations per field that varies). The
    positions depend smoothly on the index and radii: over a group the neglected
    second-order term is below 1e-5 mm (measured on the paper's front pair: a 3 K
    warmer water, 2.8e-4 in the index, is linearised within 3e-6 mm;
    ``docs/algorithms.md``, "The cell's state per frame").
    """
    if states is None or not isinstance(cell, RefractiveCell):
        return triangulate(cameras, uv, cell, refine=refine)
    uv = np.asarray(uv, dtype=float)
    T = uv.shape[1]
    fields = [f for f in _STATE if f in states]
    q = np.stack([np.asarray(states[f].values, float) for f in fields], -1)  # (T, k)
    if q.shape[0] != T:
        raise ValueError(f"states has {q.shape[0]} frames; uv has {T}")
    typed = np.array([getattr(cell, f) for f in fields])
    q = np.where(np.isfinite(q), q, typed)
    width = np.array([_STATE[f][1] for f in fields])
    keys = np.floor((q - q[0]) / width).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    points = np.full((T, uv.shape[2], 3), np.nan)
    miss = np.full((T, uv.shape[2]), np.nan)
    n_views = np.zeros((T, uv.shape[2]), dtype=np.int64)
    status = np.zeros((T, uv.shape[2]), dtype=np.int8)
    for g in np.unique(group):
        frames = np.flatnonzero(group.ravel() == g)
        centre = np.median(q[frames], axis=0)
        base_cell = dataclasses.replace(cell, **dict(zip(fields, centre.tolist(), strict=True)))
        sub = uv[:, frames]
        tri = triangulate(cameras, sub, base_cell, refine=refine)
        pts, mis = tri.points.copy(), tri.miss_distance.copy()
        for i, f in enumerate(fields):
            dq = q[frames, i] - centre[i]
            if not np.any(dq):
                continue
            h = _STATE[f][0]
            up = triangulate(cameras, sub, dataclasses.replace(base_cell, **{f: centre[i] + h}),
                             refine=refine)  # fmt: skip
            down = triangulate(cameras, sub, dataclasses.replace(base_cell, **{f: centre[i] - h}),
                               refine=refine)  # fmt: skip
            pts += (up.points - down.points) / (2 * h) * dq[:, None, None]
            mis += (up.miss_distance - down.miss_distance) / (2 * h) * dq[:, None]
        points[frames], miss[frames] = pts, mis
        n_views[frames], status[frames] = tri.n_views, tri.status
    bad = ~np.isfinite(points).all(-1) & (status == _TRI_OK)
    status[bad] = STATUS["triangulation"].not_converged
    points[bad] = np.nan
    return type(tri)(points=points, miss_distance=miss, n_views=n_views, status=status)


def state_at(cell, states, frame: int):
    """``cell`` with the water index and radii of ``states`` at ``frame`` (where given)."""
    if states is None or not isinstance(cell, RefractiveCell):
        return cell
    values = {}
    for f in _STATE:
        if f in states:
            v = float(states[f].values[frame])
            if math.isfinite(v):
                values[f] = v
    return dataclasses.replace(cell, **values)


def states_from_log(
    cells, test_log, times, *, expand_cell=False, wall_modulus=None, wall_poisson=None,
    max_gap=None,
):  # fmt: skip
    """:func:`cell_states` at the photo times from a test log (``[log]`` of a run).

    Parameters
    ----------
    cells
        The faces (:class:`~stereotriax.rig.Face`) or their cells; the
        :class:`~stereotriax.refraction.RefractiveCell` among them must be one (typed
        alike for every face).
    test_log : xarray.Dataset
        The log over ``time`` on the photos' clock (``cell_temperature`` degC,
        ``cell_pressure`` kPa).
    times
        The photo times.
    expand_cell
        The wall's radii from ``cell_pressure`` (else only the temperature is used).
    wall_modulus, wall_poisson, max_gap
        The wall's Young's modulus (MPa) and Poisson's ratio; the longest log gap
        interpolated over (:func:`stereotriax.triaxial.align`).

    Returns
    -------
    xarray.Dataset
        As :func:`cell_states`.
    """
    from stereotriax.triaxial import align

    cells = [getattr(c, "cell", c) for c in cells]  # faces or their cells
    typed = {c for c in cells if isinstance(c, RefractiveCell)}
    if len(typed) != 1:
        raise ConfigurationError(
            "[log] cell_temperature and expand_cell need one cell (a RefractiveCell) typed "
            f"alike for every face; the faces type {len(typed)} different ones"
        )
    at = align(test_log, times, max_gap=max_gap)
    states = cell_states(
        typed.pop(),
        times,
        temperature=at["cell_temperature"].values if "cell_temperature" in at else None,
        pressure=at["cell_pressure"].values if expand_cell else None,
        modulus=wall_modulus,
        poisson=wall_poisson,
    )
    missing = {k: int(np.isnan(v.values).sum()) for k, v in states.items()}
    if any(missing.values()):
        log.warning("no log value at some photos, the cell as typed is used there: %s", missing)
    return states
