"""The calibration sheet as wrapped: its radius or its print scale, fitted with the cameras.

The sheet's CSV gives every dot where the sheet would be if it were printed at 100 %
and wrapped on the cell's typed outer radius. Neither holds exactly: a catalogue
radius is off by up to 0.5 % (a pi-tape reads the circumference to 0.05-0.1 mm on
the radius), and a printer scales the page by up to +-0.2 %. Wrapped on a radius
``R`` and printed at scale ``s``, the dot of a column at arc length ``A`` (mm on the
page, from the reference column) and a row at ``Y`` (from the reference row) lies at

``theta = theta_ref + s A / R``, ``y = y_ref + s Y``, radius ``R``,

the reference dot (row 0, column 0) where the user put it (``theta_ref``,
``y_ref``: the frame of the calibration). The images determine the sheet's shape but
not its size: the scene with ``(R, s)`` is the scene with ``(R / s, 1)`` enlarged by
``s`` about the reference dot's height on the axis, and cameras moved with it give
the same photos. So the photos measure one number, the curvature radius in printed
millimetres ``R / s``: :func:`fit_sheet` fits the radius with the scale typed (a
measured scale bar, :func:`scaled_known`; default 1) or the scale with the radius
typed (a pi-tape), never both. :doc:`/algorithms` ("The sheet as wrapped") gives the
measured standard errors and what each departure does to the 3D points.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from stereotriax._camera_kernels import _dist5, _project_kernel
from stereotriax._validation import check_choice
from stereotriax.camera import (
    _DIST_NAMES,
    CalibrationReport,
    PinholeCamera,
    _refine_start,
    _refine_unpack,
    _standard_errors,
)
from stereotriax.errors import CalibrationError

__all__ = ["FITS", "SheetFit", "fit_sheet", "scaled_known", "sheet_reference", "wrapped_xyz"]

log = logging.getLogger(__name__)

#: What :func:`fit_sheet` can fit: nothing, the wrap radius (scale typed) or the print
#: scale (radius typed).
FITS = ("none", "radius", "scale")

#: Largest departure from the typed geometry a fit may report (relative): beyond it
#: the numbering, the CSV or the photos are wrong, not the tape or the printer.
MAX_RELATIVE_CHANGE = 0.02


@dataclass(frozen=True, kw_only=True)
class SheetFit:
    """The sheet's geometry as the calibration used it.

    Attributes
    ----------
    fitted : {"none", "radius", "scale"}
        What was fitted (the other is as typed).
    radius : float
        Radius of the dots' cylinder, mm (the cell's outer radius plus the paper).
    scale : float
        Print scale (1: printed at 100 %).
    standard_error : float
        Of the fitted one (mm for the radius, 1 for the scale); NaN when nothing was
        fitted.
    nominal_radius : float
        The radius of the sheet's CSV, mm.
    reference : (float, float)
        ``theta`` (rad) and ``y`` (mm) of the reference dot.
    n_cameras : int
        Cameras fitted together.
    rms_px : float
        Reprojection RMS of the joint fit over every camera's used dots, pixel.
    """

    fitted: str
    radius: float
    scale: float
    standard_error: float
    nominal_radius: float
    reference: tuple[float, float]
    n_cameras: int
    rms_px: float

    @property
    def radius_change(self) -> float:
        """Fitted (or typed) minus the CSV's radius, mm."""
        return float(self.radius - self.nominal_radius)

    def to_dict(self) -> dict:
        """JSON-ready facts (the calibration report's ``sheet`` entry)."""
        return {
            "fitted": self.fitted,
            "radius_mm": float(self.radius),
            "radius_change_mm": self.radius_change,
            "scale": float(self.scale),
            "standard_error": float(self.standard_error),
            "nominal_radius_mm": float(self.nominal_radius),
            "n_cameras": int(self.n_cameras),
            "rms_px": float(self.rms_px),
            "description": self.describe(),
        }

    def describe(self) -> str:
        """One sentence for the report."""
        if self.fitted == "radius":
            return (
                f"sheet radius fitted: {self.radius:.3f} +- {self.standard_error:.3f} mm "
                f"({self.radius_change:+.3f} mm from the CSV's {self.nominal_radius:g}; "
                f"print scale {self.scale:g} as typed), {self.n_cameras} camera(s)"
            )
        if self.fitted == "scale":
            return (
                f"sheet print scale fitted: {self.scale:.5f} +- {self.standard_error:.5f} "
                f"(radius {self.radius:g} mm as typed), {self.n_cameras} camera(s)"
            )
        return f"sheet as typed: radius {self.radius:g} mm, print scale {self.scale:g}"


def sheet_reference(known) -> tuple[float, float, float]:
    """``(radius, theta_ref, y_ref)`` of a sheet's known coordinates on a cylinder.

    Parameters
    ----------
    known : mapping ``{(row, col): (x, y, z)}``
        The sheet's CSV (:func:`stereotriax.sheet.read_sheet_csv`): dots on a cylinder
        about the world ``y`` axis, the reference dot ``(0, 0)`` among them.

    Raises
    ------
    CalibrationError
        No reference dot, or dots off one cylinder about the ``y`` axis.
    """
    if (0, 0) not in known:
        raise CalibrationError(
            "the sheet's coordinates have no reference dot (row 0, col 0): the radius or "
            "scale of the sheet is fitted about it; use the CSV `stereotriax sheet` wrote"
        )
    xyz = np.asarray(list(known.values()), dtype=np.float64)
    r = np.hypot(xyz[:, 0], xyz[:, 2])
    R = float(np.median(r))
    if np.ptp(r) > 1e-3 * max(R, 1.0):
        raise CalibrationError(
            f"the sheet's dots are not on one cylinder about the cell axis (radii "
            f"{r.min():.3f}-{r.max():.3f} mm): its radius or scale cannot be fitted"
        )
    x0, y0, z0 = known[(0, 0)]
    return R, float(math.atan2(x0, z0)), float(y0)


def wrapped_xyz(xyz, *, nominal_radius, radius, scale, reference) -> np.ndarray:
    """The dots of a CSV written for ``nominal_radius`` as wrapped on ``radius`` at ``scale``.

    ``xyz`` (n, 3) on the cylinder of ``nominal_radius`` -> (n, 3) mm: arc lengths and
    heights from the reference dot (``reference = (theta_ref, y_ref)``) scaled by
    ``scale``, angles from the arc length on the new ``radius`` (see the module
    docstring).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    th_ref, y_ref = reference
    th = np.arctan2(xyz[..., 0], xyz[..., 2])
    arc = nominal_radius * ((th - th_ref + math.pi) % (2 * math.pi) - math.pi)
    th2 = th_ref + scale * arc / radius
    y = y_ref + scale * (xyz[..., 1] - y_ref)
    return np.stack([radius * np.sin(th2), y, radius * np.cos(th2)], axis=-1)


def scaled_known(known, scale: float) -> dict:
    """The sheet's known coordinates printed at ``scale`` (a measured scale bar), radius kept.

    ``scale`` is the scale bar's measured length over its printed length; 1 returns
    ``known`` itself.
    """
    scale = float(scale)
    if not (math.isfinite(scale) and abs(scale - 1.0) <= MAX_RELATIVE_CHANGE):
        raise ValueError(
            f"scale must be the print's scale within 1 +- {MAX_RELATIVE_CHANGE:g} (the "
            f"scale bar's measured over printed length); got {scale!r}"
        )
    if scale == 1.0:
        return known
    R, th, y = sheet_reference(known)
    keys = list(known)
    xyz = wrapped_xyz(
        np.array([known[k] for k in keys]), nominal_radius=R, radius=R, scale=scale,
        reference=(th, y),
    )  # fmt: skip
    return {k: tuple(float(v) for v in p) for k, p in zip(keys, xyz, strict=True)}


# --- the joint fit ----------------------------------------------------------------------


@dataclass
class _View:
    """One camera's data and parameter layout in the joint fit."""

    uv: np.ndarray  # (m, 2) measured centroids of the used dots
    xyz: np.ndarray  # (m, 3) their CSV coordinates
    bias: np.ndarray  # (m, 2) predicted perspective offset of each centroid
    layout: tuple | None  # _refine_unpack's (fix_aspect, fit_skew, free_dist); None: pose
    fixed: PinholeCamera  # the camera's own fit (its intrinsics when only the pose moves)
    names: tuple[str, ...]
    x0: np.ndarray


def _layout(report: CalibrationReport):
    """The refinement's layout from its parameter names (None: the pose only)."""
    names = tuple(report.parameter_names)
    if names[0] == "rx":
        return None
    free = tuple(i for i, n in enumerate(_DIST_NAMES) if n in names)
    return ("f" in names, "skew" in names, free)


def _start(cam: PinholeCamera, layout):
    if layout is None:
        names = ("rx", "ry", "rz", "tx", "ty", "tz")
        x0 = np.concatenate([Rotation.from_matrix(cam.R).as_rotvec(), cam.t])
        return names, x0
    names, x0 = _refine_start(cam, *layout)
    return tuple(names), x0


def _camera(view: _View, x: np.ndarray) -> PinholeCamera:
    if view.layout is None:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        return dataclasses.replace(view.fixed, R=R, t=np.asarray(x[3:6], float))
    fx, fy, cx, cy, skew, dist, rv, tv = _refine_unpack(x, *view.layout)
    return PinholeCamera(
        fx=fx, fy=fy, cx=cx, cy=cy, skew=skew, R=Rotation.from_rotvec(rv).as_matrix(), t=tv,
        dist=dist, size=view.fixed.size,
    )  # fmt: skip


def _project(view: _View, x: np.ndarray, X: np.ndarray) -> np.ndarray:
    if view.layout is None:
        c = view.fixed
        xc = X @ Rotation.from_rotvec(x[:3]).as_matrix().T + x[3:6]
        return _project_kernel(
            xc, c.fx, c.fy, c.cx, c.cy, c.skew, _dist5(c.dist), behind_nan=False
        )
    fx, fy, cx, cy, skew, dist, rv, tv = _refine_unpack(x, *view.layout)
    xc = X @ Rotation.from_rotvec(rv).as_matrix().T + tv
    return _project_kernel(xc, fx, fy, cx, cy, skew, dist, behind_nan=False)


def _csv_xyz(points, known) -> np.ndarray:
    """The CSV coordinates of every matched dot, (n, 3) mm, by its ``(row, col)``."""
    rc = zip(points["row"].values, points["col"].values, strict=True)
    try:
        return np.array([known[(int(r), int(c))] for r, c in rc], dtype=np.float64)
    except KeyError as exc:
        raise CalibrationError(
            f"dot (row, col) = {exc.args[0]} was matched but is not in the sheet's "
            "coordinates given to fit_sheet: give the CSV the cameras were fitted to"
        ) from None


def _views(results, known, dot_diameter):
    views = []
    for name, r in results.items():
        p = r.points
        used = p["used"].values.astype(bool)
        uv = np.stack([p["u"].values, p["v"].values], axis=1)[used]
        fitted = np.stack([p[a].values for a in "xyz"], axis=1)[used]
        xyz = _csv_xyz(p, known)[used]
        res = np.stack([p["du"].values, p["dv"].values], axis=1)[used]
        bias = res - (r.camera.project(fitted) - uv)
        if dot_diameter is None:
            bias = np.zeros_like(bias)
        layout = _layout(r.report)
        names, x0 = _start(r.camera, layout)
        if uv.shape[0] * 2 <= len(names):
            raise CalibrationError(f"camera {name!r}: too few dots for the joint fit")
        views.append(_View(uv, xyz, bias, layout, r.camera, names, x0))
    return views


def _offsets(cam, X, dot_diameter):
    """Predicted perspective offsets of the dots at ``X`` (n, 2); 0 where untrusted."""
    from stereotriax._dot_offsets import cylinder_normals, dot_offsets

    normals, radii = cylinder_normals(X)
    off = dot_offsets(cam, X, normals, float(dot_diameter), radius=radii).offset
    return np.nan_to_num(off)


def fit_sheet(
    results: Mapping,
    known,
    *,
    fit: str = "radius",
    scale: float = 1.0,
    dot_diameter: float | None = None,
    loss: str = "soft_l1",
    f_scale: float = 1.0,
    n_iter: int = 2,
):
    """Refit the cameras of one sheet together with the sheet's radius or print scale.

    Parameters
    ----------
    results : mapping of str to SheetCalibration
        Every camera's own fit (:func:`stereotriax.calibrate.calibrate_camera_from_photos`)
        on photos of the same wrapped sheet; their parameters (intrinsics, distortion
        and pose, or the pose alone for cameras with given intrinsics) start the joint
        fit.
    known : mapping ``{(row, col): (x, y, z)}``
        The sheet's CSV (:func:`stereotriax.sheet.read_sheet_csv`): the dots for the
        typed radius at 100 %.
    fit : {"radius", "scale", "none"}
        The wrap radius (the print at ``scale``), or the print scale (on the CSV's
        radius); "none" returns ``results`` unchanged.
    scale : float
        The typed print scale (a measured scale bar; the cameras were fitted to the
        CSV scaled by it, :func:`scaled_known`); not used with ``fit="scale"``.
    dot_diameter : float, optional
        Printed dot diameter, mm: the perspective offsets of the centroids are predicted
        again from each refitted camera and sheet (``n_iter`` times).
    loss, f_scale
        Robust loss, as :meth:`PinholeCamera.refine`.
    n_iter : int
        Joint fits (each after predicting the offsets again).

    Returns
    -------
    results : dict of str to SheetCalibration
        The refitted cameras, their reports (the joint fit's standard errors) and
        points (``x, y, z`` the dots as wrapped by the fit).
    sheet : SheetFit

    Raises
    ------
    CalibrationError
        A fit that moves the radius or the scale by more than 2 % (the numbering, the
        CSV or the photos are wrong), or that does not converge.

    Notes
    -----
    One least squares over every camera's reprojection residuals (paper Eq. 3 with
    distortion) and the one sheet parameter; standard errors from the unweighted
    Jacobian scaled by the residual variance, as :meth:`PinholeCamera.refine`. The
    radius and the scale cannot both be fitted: see the module docstring and
    :doc:`/algorithms`.
    """
    check_choice("fit", fit, FITS)
    R0, th_ref, y_ref = sheet_reference(known)
    ref = (th_ref, y_ref)
    if fit == "none":
        sheet = SheetFit(
            fitted="none", radius=R0, scale=float(scale), standard_error=math.nan,
            nominal_radius=R0, reference=ref, n_cameras=len(results), rms_px=math.nan,
        )  # fmt: skip
        return dict(results), sheet
    if not results:
        raise CalibrationError("fit_sheet needs at least one calibrated camera")
    joint = _Joint(_views(results, known, dot_diameter), R0, ref, fit, float(scale))
    x = joint.x0
    for it in range(max(1, int(n_iter))):
        sol = least_squares(
            joint.residuals, x, method="trf", loss=loss, f_scale=f_scale, x_scale="jac"
        )
        x = sol.x
        if not sol.success:
            raise CalibrationError(f"the joint fit of the sheet did not converge: {sol.message}")
        if abs(x[0]) > MAX_RELATIVE_CHANGE:
            what = "radius" if fit == "radius" else "print scale"
            raise CalibrationError(
                f"the joint fit moves the sheet's {what} by {100 * x[0]:+.2f} % (more than "
                f"{100 * MAX_RELATIVE_CHANGE:g} %): check the sheet's CSV is that of the "
                "printed sheet, the cell's outer radius, and the numbering of the photos"
            )
        if dot_diameter is not None and it + 1 < n_iter:
            joint.predict_offsets(x, dot_diameter)
    r = joint.residuals(x)
    se = _standard_errors(joint.residuals, x, r)
    radius, sc = joint.geometry(x[0])
    sheet = SheetFit(
        fitted=fit, radius=radius, scale=sc, standard_error=float(se[0] * joint.unit),
        nominal_radius=R0, reference=ref, n_cameras=len(joint.views),
        rms_px=float(np.sqrt(np.mean(r**2) * 2)),
    )  # fmt: skip
    log.info("%s", sheet.describe())
    out = {}
    for k, (name, r0) in enumerate(results.items()):
        sl = joint.part(k)
        out[name] = _refitted(r0, joint.views[k], x[sl], se[sl], sheet, known, dot_diameter)
    return out, sheet


class _Joint:
    """The joint least squares: the sheet's parameter first, then each camera's."""

    def __init__(self, views, R0, ref, fit, scale):
        self.views, self.R0, self.ref, self.fit, self.scale = views, R0, ref, fit, scale
        self.edges = np.cumsum([1, *[v.x0.size for v in views]])
        self.x0 = np.concatenate([[0.0], *[v.x0 for v in views]])
        self.unit = R0 if fit == "radius" else 1.0  # of the sheet's parameter

    def part(self, k: int) -> slice:
        return slice(int(self.edges[k]), int(self.edges[k + 1]))

    def geometry(self, g: float) -> tuple[float, float]:
        """(radius, scale) of the sheet's relative parameter ``g``."""
        if self.fit == "radius":
            return self.R0 * (1.0 + g), self.scale
        return self.R0, 1.0 + g

    def wrapped(self, v: _View, g: float) -> np.ndarray:
        radius, scale = self.geometry(g)
        return wrapped_xyz(
            v.xyz, nominal_radius=self.R0, radius=radius, scale=scale, reference=self.ref
        )

    def residuals(self, x: np.ndarray) -> np.ndarray:
        out = [
            (_project(v, x[self.part(k)], self.wrapped(v, x[0])) + v.bias - v.uv).ravel()
            for k, v in enumerate(self.views)
        ]
        r = np.concatenate(out)
        return np.where(np.isfinite(r), r, 1e6)

    def predict_offsets(self, x: np.ndarray, dot_diameter: float) -> None:
        for k, v in enumerate(self.views):
            v.bias = _offsets(_camera(v, x[self.part(k)]), self.wrapped(v, x[0]), dot_diameter)


def _refitted(r0, view: _View, x, se, sheet: SheetFit, known, dot_diameter):
    """A camera's SheetCalibration after the joint fit (every matched dot rescored)."""
    cam = _camera(view, x)
    p = r0.points
    xyz0 = _csv_xyz(p, known)
    X = wrapped_xyz(
        xyz0, nominal_radius=sheet.nominal_radius, radius=sheet.radius, scale=sheet.scale,
        reference=sheet.reference,
    )  # fmt: skip
    uv = np.stack([p["u"].values, p["v"].values], axis=1)
    used = p["used"].values.astype(bool)
    bias = np.zeros_like(uv)
    if dot_diameter is not None:
        bias[used] = _offsets(cam, X[used], dot_diameter)
    res = cam.project(X) + bias - uv
    err = np.hypot(res[:, 0], res[:, 1])
    points = p.assign(
        du=("point", res[:, 0], p["du"].attrs),
        dv=("point", res[:, 1], p["dv"].attrs),
        error=("point", err, p["error"].attrs),
        x=("point", X[:, 0], p["x"].attrs),
        y=("point", X[:, 1], p["y"].attrs),
        z=("point", X[:, 2], p["z"].attrs),
    )
    report = CalibrationReport(
        rms=float(np.sqrt(np.mean(err[used] ** 2))),
        residuals=res[used],
        errors=err[used],
        parameter_names=view.names,
        values=np.asarray(x, float).copy(),
        standard_errors=np.asarray(se, float).copy(),
        n_points=int(used.sum()),
        converged=True,
        message=f"{r0.report.message}; refitted with the sheet ({sheet.fitted})",
    )
    # the camera's covariance from the refitted parameters (the wrap radius or scale held
    # at its fitted value: its own standard error is not in it)
    from stereotriax.calibrate import _calibration_covariance  # lazy: calibrate is above

    rc = np.stack([p["row"].values, p["col"].values], axis=1)
    cov = _calibration_covariance(cam, report, uv, X, rc, bias, used, dot_diameter)
    return dataclasses.replace(r0, camera=cam, report=report, points=points, covariance=cov)
