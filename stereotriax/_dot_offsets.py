"""The kernel of :mod:`stereotriax.eccentricity`: a dot's predicted image-centroid offset.

Beneath :mod:`stereotriax.calibrate` (which corrects a sheet's centroids with it) and
:mod:`stereotriax.eccentricity` (which holds the method's description, re-exports these
names and builds the calibration and first-frame corrections on them); users import
from :mod:`stereotriax.eccentricity`.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np

from stereotriax._validation import as_points, check_choice
from stereotriax.camera import PinholeCamera
from stereotriax.vocabulary import STATUS

log = logging.getLogger("stereotriax.eccentricity")  # the users' module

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
