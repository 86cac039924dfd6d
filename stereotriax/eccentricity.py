"""Eccentricity of dot targets: the image centroid of a dot is not the image of its centre.

A circular dot seen in perspective (and on a curved surface, and through the cell's
refraction) images as an oval whose area centroid is not the projection of the
dot's centre. Triangulating the centroids of two such views puts the point off the
surface: through the cell, the paper's front pair misplaces the specimen's 2.5 mm
dots by 0.018 mm RMS, at 1/4 and at full resolution alike (a geometric error, in
mm; the offsets reach 0.3 px at full resolution). Displacements barely
notice (the offset is nearly constant while a dot moves a little), but absolute
positions, radii, volumes, the fitted axis and a calibration from a sheet of dots
(which carries the offsets into the camera) do.

The correction predicts the offset from the geometry and subtracts it:

1. the dot's outline is sampled on its surface: a circle of the dot's diameter on
   the *unrolled* cylinder (a printed dot on a sheet wrapped on the cell; a painted
   dot on the membrane), ``n_outline`` points;
2. every outline point is projected with the current camera (``camera.project``, with
   its distortion) or, for a dot in the water, through the cell
   (``RefractiveCell.project``);
3. the area centroid of the projected polygon (shoelace formula) is the centroid of
   the dot's image region, which is where an intensity centroid of a uniformly filled
   dot lands; the projection of the centre subtracted from it is the **offset**;
4. the corrected pixel is the measured centroid minus the offset.

:func:`dot_offsets` is the kernel; :func:`cylinder_normals` gives the normals and
radii of dots on a cylinder; :func:`correct_pixels` applies offsets;
:func:`calibrate_corrected` iterates a camera's calibration from a dot sheet with
corrected centroids until the camera stops moving.

Obliquity limit
---------------
Obliquity is the angle between a dot's normal and the line of sight at the dot, in
the dot's medium (in the water through the cell). Against noise-free rendered dots
at full resolution the predicted centroid agrees with the intensity centroid within
0.01 px at every obliquity tried, up to 80 degrees, in air and through the cell
(``tests/test_eccentricity.py`` holds 0.01 px up to 60 degrees). What limits the
correction is the measured centroid it is applied to: at 1/4 of the paper's
resolution through the cell, the detected centroid of a rendered dot is within
0.002 px (noise-free) / 0.008 px (``CameraNoise.paper()``) RMS of the dot's true
image centroid up to 60 degrees, 0.006 / 0.016 px at 65-70 degrees, where the dot
is 3-4 px wide (``cos 70 = 0.34`` of its height), and the detector drops blobs
beyond about 65-70 degrees (their circularity). Beyond the default limit of
**70 degrees** (``max_obliquity``) the offset is not trusted: status
``too_oblique`` and a NaN offset; :func:`correct_pixels` then leaves such pixels
unchanged (``oblique="keep"``, used for the specimen's dots, so no view is lost) or
sets them to NaN (``oblique="drop"``, used in calibration, which has dots to spare).

Sensitivities (full resolution, through the cell, offsets up to 0.31 px): a 1 mm
move of the dot changes its offset by less than 0.001 px (7.5 mm: 0.007 px); a
normal wrong by 1 degree by up to 0.008 px; the specimen axis 0.5 mm off by
0.006 px; a dot diameter 1 % too large by 0.006 px (the offset grows as the
diameter squared).

Results
-------
``python benchmarks/accuracy_3d.py`` (the synthetic laboratory, ``CameraNoise.paper()``,
specimen dots through the cell, pipeline ``Test.measure``): with the true cameras the
RMS 3D error falls from 0.018 to 0.003 mm at 1/4 scale and from 0.018 to 0.0005 mm at
full scale; calibrating from the rendered sheet with plain centroids puts the camera
centres 0.11 mm off, :func:`calibrate_corrected` within 0.003 mm (1/4) and 0.0012 mm
(full), and with those cameras the corrected dots are within 0.003 / 0.0006 mm RMS.

Notes
-----
The paper calibrates from a sheet on the cell (Fig. 3c, Eq. 3) and concedes absolute
accuracy for precision (section "Stereo-matching and 3D reconstruction"); Zhang et
al. (2014), cited there, reach absolute coordinates in the order of 0.01 mm. The
method is described on the Algorithms page of the docs.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import xarray as xr

from stereotriax._validation import as_points, check_choice
from stereotriax.camera import CalibrationReport, PinholeCamera
from stereotriax.vocabulary import STATUS, annotate

__all__ = [
    "CorrectionInfo",
    "DotOffsets",
    "calibrate_corrected",
    "correct_first_frame",
    "correct_pixels",
    "cylinder_normals",
    "dot_offsets",
    "iterate_corrected",
]

log = logging.getLogger(__name__)

#: default obliquity limit, degrees (see the module docstring)
MAX_OBLIQUITY = 70.0

_FLAGS = STATUS["eccentricity"]
_OBLIQUE = ("keep", "drop")


class DotOffsets(NamedTuple):
    """Predicted eccentricity of dots in one camera (result of :func:`dot_offsets`).

    Attributes
    ----------
    offset : ndarray (..., 2)
        Image centroid minus image of the centre, pixel; NaN where ``status != 0``.
    centre_uv : ndarray (..., 2)
        Image of the dot's centre, pixel.
    centroid_uv : ndarray (..., 2)
        Area centroid of the dot's projected outline, pixel.
    obliquity : ndarray (...,)
        Angle between the dot's normal and the line of sight at the dot (in the
        water through the cell), degrees.
    status : ndarray (...,) int8
        ``vocabulary.STATUS["eccentricity"]``: ``ok``, ``too_oblique``,
        ``facing_away``, ``projection_failed``, ``invalid_input``.
    """

    offset: np.ndarray
    centre_uv: np.ndarray
    centroid_uv: np.ndarray
    obliquity: np.ndarray
    status: np.ndarray


def cylinder_normals(
    xyz, *, axis_point=(0.0, 0.0, 0.0), axis_direction=(0.0, 1.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Outward radial normals and radii of points on a cylinder about an axis.

    Parameters
    ----------
    xyz : (..., 3) array_like
        Points on the cylinder (dot centres), mm. NaN allowed.
    axis_point, axis_direction : (3,) array_like
        The cylinder's axis (default the world ``Y`` axis through the origin: the
        frame of a calibration sheet wrapped on the cell, and of the cell).

    Returns
    -------
    normals : ndarray (..., 3)
        Unit outward normals, perpendicular to the axis.
    radii : ndarray (...,)
        Distances from the axis, mm.
    """
    xyz = as_points("xyz", xyz, 3, allow_nan=True)
    a = as_points("axis_direction", axis_direction, 3)
    p = as_points("axis_point", axis_point, 3)
    if a.shape != (3,) or p.shape != (3,):
        raise ValueError("axis_point and axis_direction must each be one (3,) vector")
    na = np.linalg.norm(a)
    if not na > 0:
        raise ValueError("axis_direction must be a non-zero vector")
    a = a / na
    w = xyz - p
    w = w - (w @ a)[..., None] * a
    r = np.linalg.norm(w, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = w / r[..., None]
    return n, r


def _outline(centres, normals, axial, curvature, radius_mm, phi):
    """Points of circles on the unrolled cylinder, ``(n, 3) ... -> (n, m, 3)``.

    A point at unrolled offsets ``(s, a)`` (arc length along the circumference,
    length along the axis) from the centre ``C`` with normal ``n``, axial unit ``e``
    and circumferential unit ``t = e x n`` lies at
    ``C + (cos(k s) - 1) / k n + sin(k s) / k t + a e`` (``k`` = curvature 1/R; a plane
    for ``k = 0``).
    """
    t = np.cross(axial, normals)
    s = radius_mm[:, None] * np.cos(phi)[None, :]  # (n, m)
    a = radius_mm[:, None] * np.sin(phi)[None, :]
    ks = curvature[:, None] * s  # (n, m)
    along_t = s * np.sinc(ks / np.pi)  # sin(k s) / k
    along_n = -0.5 * curvature[:, None] * s * s * np.sinc(ks / (2 * np.pi)) ** 2  # (cos-1)/k
    return (
        centres[:, None, :]
        + along_n[..., None] * normals[:, None, :]
        + along_t[..., None] * t[:, None, :]
        + a[..., None] * axial[:, None, :]
    )


def _polygon_centroid(uv):
    """Area centroid of closed polygons ``(n, m, 2) -> (n, 2)`` (shoelace formula)."""
    x, y = uv[..., 0], uv[..., 1]
    x1, y1 = np.roll(x, -1, axis=-1), np.roll(y, -1, axis=-1)
    cr = x * y1 - x1 * y
    area = 0.5 * cr.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cu = ((x + x1) * cr).sum(axis=-1) / (6.0 * area)
        cv = ((y + y1) * cr).sum(axis=-1) / (6.0 * area)
    return np.stack([cu, cv], axis=-1)


def _project(camera, xyz, cell):
    """Pixels and ok mask of points (..., 3), in air or through ``cell``."""
    if cell is None:
        uv = camera.project(xyz)
        return uv, np.isfinite(uv).all(axis=-1)
    uv, status = cell.project(camera, xyz)
    return uv, (status == 0) & np.isfinite(uv).all(axis=-1)


def dot_offsets(
    camera: PinholeCamera,
    centres,
    normals,
    dot_diameter,
    *,
    radius=np.inf,
    axis_direction=(0.0, 1.0, 0.0),
    cell=None,
    max_obliquity: float = MAX_OBLIQUITY,
    n_outline: int = 256,
) -> DotOffsets:
    """Predict the offset between each dot's image centroid and the image of its centre.

    Parameters
    ----------
    camera : PinholeCamera
        The camera (its distortion is applied).
    centres : (n, 3) array_like
        Dot centres, mm (world frame). NaN rows give ``invalid_input``.
    normals : (n, 3) array_like
        Outward unit normals of the surface at the centres (e.g. from
        :func:`cylinder_normals`); they are normalised.
    dot_diameter : float or (n,) array_like
        Diameter of the dots on the (unrolled) surface, mm.
    radius : float or (n,) array_like
        Radius of curvature of the cylinder at each dot, mm (``inf``: flat dots).
    axis_direction : (3,) array_like
        The cylinder's axis direction (the dots' axial tangent is its component
        perpendicular to the normal); only its direction matters.
    cell : RefractiveCell, FlatWindow or None
        For dots in the water: the projection goes through the cell. None: in air.
    max_obliquity : float
        Dots seen more obliquely than this (degrees, in the dot's medium) get status
        ``too_oblique`` and a NaN offset (see the module docstring).
    n_outline : int
        Outline points per dot (the polygon's centroid converges as ``1/n_outline^2``;
        256 is within 5e-5 px of the limit for dots 120 px across: the sheet's at full
        resolution).

    Returns
    -------
    DotOffsets
        ``offset``, ``centre_uv``, ``centroid_uv`` (pixel, (n, 2)), ``obliquity``
        (degrees, (n,)), ``status`` ((n,) int8).

    Notes
    -----
    The image centroid of a uniformly filled dot is the area centroid of its image
    region, whose outline is the projection of the dot's outline; the projected
    polygon's centroid is exact to ``O(1/n_outline^2)``. The camera model is the
    paper's Eqs. (1)-(3) with distortion; through the cell, the ray tracing of
    Eqs. (5)-(6) inverted by ``RefractiveCell.project``. The paper concedes absolute
    accuracy (introduction, and section "Stereo-matching and 3D reconstruction";
    Zhang et al. reach the order of 0.01 mm); the Algorithms page of the docs
    describes this correction.

    Examples
    --------
    A 4 mm dot facing the camera on its optical axis images symmetrically (no
    offset); turned 45 degrees about the vertical, its image centroid moves towards
    its nearer edge (which is to the left, ``-u``), the larger half of its image:

    >>> cam = PinholeCamera.look_at(eye=(0, 0, 250), target=(0, 0, 0), f_px=3700,
    ...                             size=(3648, 4864))
    >>> c = 1 / np.sqrt(2)
    >>> off = dot_offsets(cam, [[0, 0, 0], [0, 0, 0]], [[0, 0, 1], [c, 0, c]], 4.0)
    >>> (off.offset.round(3) + 0.0).tolist(), off.obliquity.round(1).tolist()
    ([[0.0, 0.0], [-0.118, 0.0]], [0.0, 45.0])
    """
    if not isinstance(camera, PinholeCamera):
        raise TypeError(f"camera must be a PinholeCamera; got {type(camera).__name__}")
    C = as_points("centres", centres, 3, allow_nan=True)
    if C.ndim != 2:
        raise ValueError(f"centres must have shape (n, 3); got {C.shape}")
    N = as_points("normals", normals, 3, allow_nan=True)
    if N.shape != C.shape:
        raise ValueError(f"normals must have the shape of centres {C.shape}; got {N.shape}")
    n = C.shape[0]
    d = np.broadcast_to(np.asarray(dot_diameter, dtype=np.float64), (n,))
    if np.any(~(d > 0)) or not np.all(np.isfinite(d)):
        raise ValueError(f"dot_diameter must be positive and finite (mm); got {dot_diameter!r}")
    R = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    if np.any(R <= 0):
        raise ValueError(f"radius must be positive (mm; inf for flat dots); got {radius!r}")
    a = as_points("axis_direction", axis_direction, 3)
    if a.shape != (3,) or not np.linalg.norm(a) > 0:
        raise ValueError(f"axis_direction must be one non-zero (3,) vector; got {a!r}")
    if not 0 < float(max_obliquity) <= 90:
        raise ValueError(f"max_obliquity must be in (0, 90] degrees; got {max_obliquity!r}")
    n_outline = int(n_outline)
    if n_outline < 8:
        raise ValueError(f"n_outline must be at least 8 points; got {n_outline}")

    status = np.zeros(n, dtype=np.int8)
    with np.errstate(invalid="ignore", divide="ignore"):
        N = N / np.linalg.norm(N, axis=-1, keepdims=True)
        axial = a / np.linalg.norm(a) - (N @ (a / np.linalg.norm(a)))[:, None] * N
        axial /= np.linalg.norm(axial, axis=-1, keepdims=True)
    bad = ~(np.isfinite(C).all(-1) & np.isfinite(N).all(-1) & np.isfinite(axial).all(-1))
    bad |= np.isnan(R)
    status[bad] = _FLAGS.invalid_input
    nan2 = np.full((n, 2), np.nan)
    centre_uv, centroid_uv, obliquity = nan2.copy(), nan2.copy(), np.full(n, np.nan)
    good = np.flatnonzero(~bad)
    if good.size:
        Cg, Ng, Ag = C[good], N[good], axial[good]
        uv_c, ok = _project(camera, Cg, cell)
        # line of sight at the dot, in the dot's medium
        if cell is None:
            view = camera.center - Cg
        else:
            _, dw, st = cell.trace_pixels(camera, np.where(ok[:, None], uv_c, 0.0))
            view = -dw
            ok &= st == 0
        with np.errstate(invalid="ignore", divide="ignore"):
            view = view / np.linalg.norm(view, axis=-1, keepdims=True)
            cos_o = np.einsum("ij,ij->i", Ng, view)
            obl = np.degrees(np.arccos(np.clip(cos_o, -1.0, 1.0)))
        phi = np.linspace(0.0, 2 * math.pi, n_outline, endpoint=False)
        curv = np.where(np.isinf(R[good]), 0.0, 1.0 / R[good])
        ring = _outline(Cg, Ng, Ag, curv, 0.5 * d[good], phi)
        uv_r, ok_r = _project(camera, ring, cell)
        cen = _polygon_centroid(uv_r)
        fine = ok & ok_r.all(axis=-1) & np.isfinite(cen).all(-1)
        st = np.where(fine, 0, _FLAGS.projection_failed).astype(np.int8)
        st[fine & ~(cos_o > 0)] = _FLAGS.facing_away
        st[fine & (cos_o > 0) & (obl > max_obliquity)] = _FLAGS.too_oblique
        status[good] = st
        centre_uv[good] = np.where(ok[:, None], uv_c, np.nan)
        centroid_uv[good] = np.where(fine[:, None], cen, np.nan)
        obliquity[good] = np.where(ok, obl, np.nan)
    offset = np.where((status == 0)[:, None], centroid_uv - centre_uv, np.nan)
    return DotOffsets(offset, centre_uv, centroid_uv, obliquity, status)


def correct_pixels(uv, offsets: DotOffsets, *, oblique: str = "keep") -> np.ndarray:
    """Subtract predicted offsets from measured centroids, ``(..., n, 2) -> (..., n, 2)``.

    Parameters
    ----------
    uv : (..., n, 2) array_like
        Measured centroids (pixel): one frame ``(n, 2)`` or a series ``(time, n, 2)``;
        the same per-target offset is subtracted from every frame.
    offsets : DotOffsets
        From :func:`dot_offsets` for the same ``n`` targets.
    oblique : {"keep", "drop"}
        Targets whose offset could not be trusted (status other than ``ok``): keep
        their pixels unchanged, or set them to NaN.

    Returns
    -------
    ndarray
        The corrected pixels.
    """
    check_choice("oblique", oblique, _OBLIQUE)
    uv = as_points("uv", uv, 2, allow_nan=True)
    off = np.asarray(offsets.offset, dtype=np.float64)
    if uv.shape[-2:] != off.shape:
        raise ValueError(
            f"uv has {uv.shape[-2]} targets and offsets {off.shape[0]}; give both for the "
            "same targets in the same order"
        )
    ok = np.asarray(offsets.status) == 0
    fill = 0.0 if oblique == "keep" else np.nan
    return uv - np.where(ok[:, None], off, fill)


# --- calibration with corrected centroids ------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class CorrectionInfo:
    """How :func:`calibrate_corrected` converged.

    Attributes
    ----------
    n_iterations : int
        Calibrations after the first, uncorrected one.
    converged : bool
        The camera centre moved less than ``tol`` (mm) in the last iteration.
    centre_shift : tuple of float
        How far the camera centre moved in each iteration, mm.
    offsets : xarray.Dataset
        Over ``target`` (the detections' matched targets): ``u_offset``,
        ``v_offset`` (pixel, the last prediction), ``obliquity`` (degrees),
        ``status`` (``STATUS["eccentricity"]``); coordinates ``row``, ``col``.
    initial : PinholeCamera
        The uncorrected calibration.
    initial_report : CalibrationReport
    """

    n_iterations: int
    converged: bool
    centre_shift: tuple[float, ...]
    offsets: xr.Dataset = field(repr=False)
    initial: PinholeCamera = field(repr=False)
    initial_report: CalibrationReport = field(repr=False)

    def __repr__(self) -> str:
        last = self.centre_shift[-1] if self.centre_shift else float("nan")
        n_bad = int((self.offsets["status"] != 0).sum())
        return (
            f"CorrectionInfo(n_iterations={self.n_iterations}, converged={self.converged}, "
            f"last_shift={last:.2e} mm, flagged={n_bad} of {self.offsets.sizes['target']})"
        )


def _known_normals(normals, xyz, axis_point, axis_direction):
    """(normals (n, 3), radii (n,)) of the matched known points."""
    if normals is None:
        return cylinder_normals(xyz, axis_point=axis_point, axis_direction=axis_direction)
    if callable(normals):
        out = normals(xyz)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise TypeError(
                "normals(xyz) must return (normals (n, 3), radii (n,)); radii inf for flat dots"
            )
        nrm = as_points("normals(xyz)", out[0], 3, allow_nan=True)
        rad = np.broadcast_to(np.asarray(out[1], dtype=np.float64), (xyz.shape[0],))
        if nrm.shape != xyz.shape:
            raise ValueError(f"normals(xyz) returned {nrm.shape}; expected {xyz.shape}")
        return nrm, rad
    raise TypeError(
        "normals must be None (radial from the sheet's axis) or a callable "
        "xyz (n, 3) -> (normals (n, 3), radii (n,))"
    )


def iterate_corrected(
    fit,
    uv,
    xyz,
    normals,
    radii,
    dot_diameter: float,
    *,
    camera: PinholeCamera,
    axis_direction=(0.0, 1.0, 0.0),
    max_obliquity: float = MAX_OBLIQUITY,
    tol: float = 1e-4,
    max_iter: int = 10,
):
    """Refit a camera with eccentricity-corrected centroids until its centre stops moving.

    The one loop behind every corrected calibration (:func:`calibrate_corrected`,
    :func:`stereotriax.calibrate.calibrate_camera_from_photos`): predict each dot's
    offset from the current camera (:func:`dot_offsets`), subtract it from the measured
    centroids, fit again, until the camera centre moves less than ``tol``.

    Parameters
    ----------
    fit : callable
        ``(uv (m, 2), xyz (m, 3)) -> (PinholeCamera, CalibrationReport)``.
    uv, xyz : ndarray, shapes (n, 2) and (n, 3)
        Measured centroids (pixel) and the dots' known centres (mm).
    normals, radii : ndarray, shapes (n, 3) and (n,)
        Outward normals and surface radii of the dots (:func:`cylinder_normals`).
    dot_diameter : float
        mm.
    camera : PinholeCamera
        The uncorrected fit, the start.
    axis_direction, max_obliquity
        As for :func:`dot_offsets`; dots seen more obliquely are left out of the fits.
    tol : float
        Convergence: the camera centre moved less than this, mm.
    max_iter : int
        Most corrected fits.

    Returns
    -------
    camera : PinholeCamera
    report : CalibrationReport
        Of the last fit.
    offsets
        The last prediction (:func:`dot_offsets`).
    used : ndarray of bool, shape (n,)
        Dots in the last fit.
    shifts : list of float
        How far the camera centre moved in each fit, mm.
    """
    if not tol > 0:
        raise ValueError(f"tol must be positive (mm); got {tol!r}")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1; got {max_iter!r}")
    cam, rep, shifts = camera, None, []
    for _ in range(int(max_iter)):
        off = dot_offsets(
            cam,
            xyz,
            normals,
            float(dot_diameter),
            radius=radii,
            axis_direction=axis_direction,
            max_obliquity=max_obliquity,
        )
        fixed = correct_pixels(uv, off, oblique="drop")
        used = np.isfinite(fixed).all(axis=1)
        new, rep = fit(fixed[used], xyz[used])
        shifts.append(float(np.linalg.norm(new.center - cam.center)))
        cam = new
        if shifts[-1] < tol:
            break
    else:
        log.warning(
            "corrected calibration: the camera centre still moved %.2e mm after %d "
            "fits (tol %.1e mm)",
            shifts[-1],
            len(shifts),
            tol,
        )
    return cam, rep, off, used, shifts


def calibrate_corrected(
    detections: xr.Dataset,
    known_xyz,
    *,
    dot_diameter: float,
    normals=None,
    axis_point=(0.0, 0.0, 0.0),
    axis_direction=(0.0, 1.0, 0.0),
    max_obliquity: float = MAX_OBLIQUITY,
    tol: float = 1e-4,
    max_iter: int = 10,
    **options,
) -> tuple[PinholeCamera, CalibrationReport, CorrectionInfo]:
    """Calibrate a camera from a dot sheet, correcting each dot's eccentricity.

    The sheet's dot centroids carry the eccentricity offsets into a plain calibration
    (the camera moves to explain them). Here the camera is calibrated
    (:func:`stereotriax.calibrate.calibrate_from_targets`), the offsets are predicted
    from that camera (:func:`dot_offsets`, in air), the centroids corrected and the
    camera calibrated again, until the camera centre moves less than ``tol``.

    Parameters
    ----------
    detections : xarray.Dataset
        :meth:`stereotriax.targets.TargetGrid.detect` output of the sheet photo.
    known_xyz : Dataset, mapping or callable
        The sheet's known dot centres, as for ``calibrate_from_targets``.
    dot_diameter : float
        Diameter of the sheet's dots, mm (as printed).
    normals : callable, optional
        ``xyz (n, 3) -> (normals (n, 3), radii (n,))`` for the dots (radii ``inf`` for
        a flat target). Default: the sheet is wrapped on a cylinder about
        ``axis_point``, ``axis_direction`` (the world ``Y`` axis: the frame of
        :func:`stereotriax.synthetic.rig.calibration_sheet` and of the sheet CSV):
        normals radial from it, radii the distance from it.
    axis_point, axis_direction : (3,) array_like
        The sheet cylinder's axis (with the default ``normals``; the direction is
        also the dots' axial tangent).
    max_obliquity : float
        Dots seen more obliquely (degrees) are left out of the corrected
        calibrations (flagged ``too_oblique`` in ``info.offsets``).
    tol : float
        Convergence: the camera centre moved less than this, mm.
    max_iter : int
        Most corrected calibrations.
    **options
        Passed to ``calibrate_from_targets`` (``intrinsics``, ``distortion``,
        ``loss``, ``f_scale``, ``min_points``).

    Returns
    -------
    camera : PinholeCamera
        The corrected calibration.
    report : CalibrationReport
        Its report (residuals of the corrected centroids).
    info : CorrectionInfo
        Iterations, centre shifts, the last offsets per target, the uncorrected
        camera and its report.

    Notes
    -----
    The paper calibrates with a sheet on the cell's outer surface (Fig. 3c, Eq. 3);
    the dots' eccentricity is the main error left in such a calibration at the
    paper's resolution. The iteration converges in 2-4 calibrations (the offsets
    depend on the camera only weakly). See the Algorithms page of the docs.
    """
    from stereotriax.calibrate import _calibrate_matched, _match, calibrate_from_targets

    if not isinstance(detections, xr.Dataset):
        raise TypeError(f"detections must be an xarray.Dataset; got {type(detections).__name__}")
    if not (np.isscalar(dot_diameter) and float(dot_diameter) > 0):
        raise ValueError(f"dot_diameter must be a positive number (mm); got {dot_diameter!r}")
    cam0, rep0 = calibrate_from_targets(detections, known_xyz, **options)
    uv, xyz, rc = _match(detections, known_xyz)
    nrm, rad = _known_normals(normals, xyz, axis_point, axis_direction)
    size = None
    if "width" in detections.attrs and "height" in detections.attrs:
        size = (int(detections.attrs["width"]), int(detections.attrs["height"]))
    kw = {"intrinsics": None, "distortion": "none", "loss": "soft_l1", "f_scale": 1.0}
    kw["min_points"] = 12
    kw.update(options)

    def fit(u, x):
        return _calibrate_matched(u, x, size=size, **kw)

    cam, rep, off, _, shifts = iterate_corrected(
        fit, uv, xyz, nrm, rad, dot_diameter, camera=cam0, axis_direction=axis_direction,
        max_obliquity=max_obliquity, tol=tol, max_iter=max_iter,
    )  # fmt: skip
    converged = shifts[-1] < tol
    offsets = xr.Dataset(
        {
            "u_offset": ("target", off.offset[:, 0]),
            "v_offset": ("target", off.offset[:, 1]),
            "obliquity": ("target", off.obliquity),
            "status": ("target", off.status),
        },
        coords={"row": ("target", rc[:, 0]), "col": ("target", rc[:, 1])},
    )
    info = CorrectionInfo(
        n_iterations=len(shifts),
        converged=converged,
        centre_shift=tuple(shifts),
        offsets=annotate(offsets, status=_FLAGS),
        initial=cam0,
        initial_report=rep0,
    )
    log.info("calibrate_corrected: %r", info)
    return cam, rep, info


# --- the specimen's dots through the cell, in the pipeline ----------------------------


def _specimen_axis(X0, rows, cell, axis):
    """Axis point and direction for the normals of the specimen's dots at frame 0."""
    from stereotriax.strain import fit_axis

    direction = np.asarray(getattr(cell, "axis_direction", (0.0, 1.0, 0.0)), dtype=np.float64)
    point = np.asarray(getattr(cell, "axis_point", (0.0, 0.0, 0.0)), dtype=np.float64)
    seen = np.isfinite(X0).all(-1)
    if axis == "fitted" and seen.sum() >= 6:
        pts = xr.Dataset(
            {k: (("time", "face", "target"), X0[None, None, :, i]) for i, k in enumerate("xyz")},
            coords={
                "row": ("target", np.asarray(rows, dtype=np.int64)),
                "col": ("target", np.zeros(len(rows), dtype=np.int64)),
            },
        )
        fit = fit_axis(pts, method="circle")
        ax, az = float(fit["axis_x"][0]), float(fit["axis_z"][0])
        if np.isfinite(ax) and np.isfinite(az):
            return np.array([ax, 0.0, az]), np.array([0.0, 1.0, 0.0]), "fitted"
        log.warning("eccentricity: the specimen axis could not be fitted; using the cell axis")
    return point, direction / np.linalg.norm(direction), "cell"


def correct_first_frame(
    cameras,
    uv,
    *,
    dot_diameter: float,
    cell=None,
    rows=None,
    axis: str = "fitted",
    refine: bool = False,
    max_obliquity: float = MAX_OBLIQUITY,
) -> tuple[np.ndarray, list[DotOffsets], str]:
    """Correct the tracked pixels of a face's dots for their eccentricity at frame 0.

    The first frame is triangulated from the measured centroids; each dot's normal is
    radial from the specimen axis (fitted to those points, or the cell's); each
    camera's offsets are predicted (:func:`dot_offsets`, through ``cell``) and the
    same per-target offset is subtracted from every frame of that camera.

    Parameters
    ----------
    cameras : sequence of PinholeCamera
        The face's cameras, in the order of ``uv``.
    uv : (n_camera, n_time, n_target, 2) array_like
        Tracked pixels (NaN where not measured), e.g. from
        :func:`stereotriax.rig.match_views`.
    dot_diameter : float
        Diameter of the dots on the membrane, mm.
    cell : RefractiveCell, FlatWindow or None
        Between cameras and specimen.
    rows : (n_target,) array_like of int, optional
        Grid rows of the targets (one radius per row in the axis fit; default one
        row for all).
    axis : {"fitted", "cell"}
        Normals radial from a vertical axis fitted to the first frame's points
        (falls back to the cell's axis when it cannot be fitted), or from the cell's
        axis (the world ``Y`` axis without a cell).
    refine : bool
        Reprojection-optimal triangulation of the first frame.
    max_obliquity : float
        Views of a dot more oblique than this (degrees, in the water) are left
        uncorrected (status ``too_oblique``).

    Returns
    -------
    uv : ndarray (n_camera, n_time, n_target, 2)
        Corrected pixels.
    offsets : list of DotOffsets
        Per camera.
    axis : str
        The axis the normals came from (``"fitted"`` or ``"cell"``).

    Notes
    -----
    Why one per-target pixel correction for every frame: the tracker follows the
    material point imaged at the frame-0 centroid, whose image stays offset from the
    image of the dot's centre by the frame-0 offset as long as the view of the dot
    changes little (a 1 mm move changes the offset by less than 0.001 px at full
    resolution, 7.5 mm by 0.007 px). Displacements are unchanged to first order (a constant pixel
    shift), so precision and strains are untouched; every frame's absolute position
    gains the correction, and each frame is triangulated from consistent pixels
    (miss distances and status per frame stay meaningful). At large strain the dots
    deform and their offsets change: the correction then holds for frame 0 and decays
    to the uncorrected error of the changed offset. See the Algorithms page of the
    docs.
    """
    from stereotriax.triangulate import triangulate

    check_choice("axis", axis, ("fitted", "cell"))
    cameras = list(cameras)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 4 or uv.shape[0] != len(cameras) or uv.shape[-1] != 2:
        raise ValueError(
            f"uv must have shape (n_camera={len(cameras)}, n_time, n_target, 2); got {uv.shape}"
        )
    n_target = uv.shape[2]
    rows = np.zeros(n_target, dtype=np.int64) if rows is None else np.asarray(rows)
    if rows.shape != (n_target,):
        raise ValueError(f"rows must have shape ({n_target},); got {rows.shape}")
    X0 = triangulate(cameras, uv[:, 0], cell, refine=refine).points
    point, direction, used = _specimen_axis(X0, rows, cell, axis)
    nrm, rad = cylinder_normals(X0, axis_point=point, axis_direction=direction)
    out = np.empty_like(uv)
    offsets = []
    for i, cam in enumerate(cameras):
        off = dot_offsets(
            cam,
            X0,
            nrm,
            dot_diameter,
            radius=rad,
            axis_direction=direction,
            cell=cell,
            max_obliquity=max_obliquity,
        )
        out[i] = correct_pixels(uv[i], off, oblique="keep")
        offsets.append(off)
    return out, offsets, used
