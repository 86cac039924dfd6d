"""Camera calibration from targets, chessboards and circle grids.

Two paths, as the paper (Eq. 3, Fig. 3c) and :doc:`/algorithms` prescribe:

* **From targets** (:func:`calibrate_from_targets`): the numbered targets of one
  image of a calibration sheet (on the cell's outer surface, paper Fig. 3c) or of
  the specimen itself in air, matched by ``(row, col)`` to their known 3D
  coordinates, give a DLT (paper Eq. 3) and then a nonlinear refinement of the
  reprojection error (:meth:`PinholeCamera.refine`).
* **Intrinsics through OpenCV** (:func:`calibrate_intrinsics_opencv`,
  :func:`calibrate_planar_views`): several views of a planar chessboard, circle grid or
  numbered dot plate, ``cv2.calibrateCamera`` (Zhang's method) for focal length,
  principal point and Brown-Conrady distortion; then the extrinsics of each view
  (or from the sheet) as :class:`PinholeCamera` objects.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import xarray as xr

from stereotriax._validation import as_points, check_choice
from stereotriax.camera import CalibrationReport, PinholeCamera
from stereotriax.errors import CalibrationError

__all__ = [
    "IntrinsicCalibration",
    "calibrate_from_targets",
    "calibrate_intrinsics_opencv",
    "calibrate_planar_views",
    "detections_to_views",
    "find_pattern",
    "pattern_points",
]

log = logging.getLogger(__name__)

PATTERNS = ("chessboard", "circles", "asymmetric_circles")

_FLAGS = {
    "fix_aspect_ratio": cv2.CALIB_FIX_ASPECT_RATIO,
    "zero_tangent_dist": cv2.CALIB_ZERO_TANGENT_DIST,
    "fix_principal_point": cv2.CALIB_FIX_PRINCIPAL_POINT,
    "fix_k3": cv2.CALIB_FIX_K3,
    "rational_model": cv2.CALIB_RATIONAL_MODEL,
}


@dataclass(frozen=True, kw_only=True, eq=False)
class IntrinsicCalibration:
    """Result of a multi-view planar calibration.

    Attributes
    ----------
    cameras : tuple of PinholeCamera
        One camera per used view: shared intrinsics and distortion, that view's pose
        (world frame = the pattern's frame of that view).
    rms : float
        OpenCV's overall RMS reprojection error (pixel).
    per_view_rms : ndarray (n_views,)
        RMS reprojection error of each view (pixel).
    used : tuple of int
        Indices (into the input images) of the views in which the pattern was found.
    n_points : int
        Number of points used in all.
    flags : int
        The ``cv2.calibrateCamera`` flags.
    """

    cameras: tuple[PinholeCamera, ...]
    rms: float
    per_view_rms: np.ndarray
    used: tuple[int, ...]
    n_points: int
    flags: int

    @property
    def camera(self) -> PinholeCamera:
        """The camera of the first used view (intrinsics are shared by all)."""
        return self.cameras[0]

    @property
    def K(self) -> np.ndarray:
        """Shared intrinsic matrix (3, 3)."""
        return self.cameras[0].K

    @property
    def dist(self) -> np.ndarray | None:
        """Shared distortion coefficients (OpenCV order)."""
        return self.cameras[0].dist

    def __repr__(self) -> str:
        K = self.K
        return (
            f"IntrinsicCalibration(fx={K[0, 0]:.3f}, fy={K[1, 1]:.3f}, cx={K[0, 2]:.3f}, "
            f"cy={K[1, 2]:.3f}, rms={self.rms:.4f} px, views={len(self.used)})"
        )


# --- patterns -------------------------------------------------------------------------


def pattern_points(kind: str, size: tuple[int, int], spacing: float) -> np.ndarray:
    """Planar object points of a pattern, (n, 3) mm, z = 0, in OpenCV's corner order.

    Parameters
    ----------
    kind : {"chessboard", "circles", "asymmetric_circles"}
    size : (int, int)
        ``(columns, rows)`` of inner corners or circles, as OpenCV's ``patternSize``.
    spacing : float
        Square size or circle spacing, mm.
    """
    check_choice("kind", kind, PATTERNS)
    nx, ny = (int(s) for s in size)
    if nx < 2 or ny < 2:
        raise ValueError(f"size must be (columns, rows) >= (2, 2); got {size}")
    if not spacing > 0:
        raise ValueError(f"spacing must be positive (mm); got {spacing}")
    j, i = np.mgrid[0:ny, 0:nx]
    if kind == "asymmetric_circles":
        x = (2 * i + j % 2) * spacing
        y = j * spacing
    else:
        x = i * spacing
        y = j * spacing
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1).astype(np.float64)


def find_pattern(image, kind: str, size: tuple[int, int]) -> np.ndarray | None:
    """Pattern corners/centres in one image, (n, 2) float64, or None if not found.

    Chessboard corners are refined with ``cv2.cornerSubPix`` (11x11 window, the
    OpenCV sample's settings).
    """
    check_choice("kind", kind, PATTERNS)
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise TypeError(f"image must be uint8; got {img.dtype}")
    size = (int(size[0]), int(size[1]))
    if kind == "chessboard":
        ok, corners = cv2.findChessboardCorners(
            img, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not ok:
            return None
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        corners = cv2.cornerSubPix(img, corners, (11, 11), (-1, -1), crit)
    else:
        flag = cv2.CALIB_CB_SYMMETRIC_GRID if kind == "circles" else cv2.CALIB_CB_ASYMMETRIC_GRID
        ok, corners = cv2.findCirclesGrid(img, size, flags=flag)
        if not ok:
            return None
    return corners.reshape(-1, 2).astype(np.float64)


def _flags(flags) -> int:
    if isinstance(flags, (int, np.integer)):
        return int(flags)
    out = 0
    for name in flags:
        check_choice("flags", name, _FLAGS)
        out |= _FLAGS[name]
    return out


def calibrate_planar_views(
    uv_views: Sequence,
    xyz_views: Sequence,
    *,
    size: tuple[int, int],
    flags=("fix_aspect_ratio",),
    used: Sequence[int] | None = None,
) -> IntrinsicCalibration:
    """``cv2.calibrateCamera`` over views of a planar target with known points.

    Parameters
    ----------
    uv_views : sequence of (n_i, 2)
        Measured pixels of each view.
    xyz_views : sequence of (n_i, 3)
        Matching target coordinates, mm, with ``z = 0`` (planar target).
    size : (int, int)
        Image ``(width, height)``.
    flags : sequence of str or int
        Names from ``{"fix_aspect_ratio", "zero_tangent_dist", "fix_principal_point",
        "fix_k3", "rational_model"}`` or raw OpenCV flags.
    used : sequence of int, optional
        Indices reported in the result (default ``range(n_views)``).

    Returns
    -------
    IntrinsicCalibration

    Raises
    ------
    CalibrationError
        Fewer than 3 views, a view with fewer than 6 points, or a non-planar target.
    """
    if len(uv_views) != len(xyz_views):
        raise ValueError(
            f"uv_views and xyz_views must have the same length; got {len(uv_views)} "
            f"and {len(xyz_views)}"
        )
    if len(uv_views) < 3:
        raise CalibrationError(
            f"need at least 3 views of the planar target for intrinsics; got {len(uv_views)}"
        )
    obj, img = [], []
    for k, (uv, xyz) in enumerate(zip(uv_views, xyz_views, strict=True)):
        uv = as_points(f"uv_views[{k}]", uv, 2)
        xyz = as_points(f"xyz_views[{k}]", xyz, 3)
        if uv.shape != (xyz.shape[0], 2) or uv.ndim != 2:
            raise ValueError(f"view {k}: uv {uv.shape} and xyz {xyz.shape} do not match")
        if uv.shape[0] < 6:
            raise CalibrationError(f"view {k} has {uv.shape[0]} points; need at least 6")
        if np.abs(xyz[:, 2]).max() > 1e-9 * max(1.0, np.abs(xyz).max()):
            raise CalibrationError(
                f"view {k}: planar calibration needs target points with z = 0 "
                "(the target's own frame)"
            )
        obj.append(xyz.astype(np.float32))
        img.append(uv.astype(np.float32).reshape(-1, 1, 2))
    fl = _flags(flags)
    w, h = (int(s) for s in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"size must be the image (width, height) in pixels; got {size}")
    K0 = None
    if fl & cv2.CALIB_FIX_ASPECT_RATIO:
        K0 = np.eye(3)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
        obj, img, (w, h), K0, None, flags=fl, criteria=crit
    )
    # views of a plane that are all (nearly) parallel leave the focal length free
    # (Zhang's method needs the plane at different tilts): refuse rather than guess
    normals = np.array([cv2.Rodrigues(np.asarray(r, float))[0][:, 2] for r in rvecs])
    spread = np.degrees(np.arccos(np.clip(np.abs(normals @ normals.T).min(), 0.0, 1.0)))
    if spread < 5.0:
        raise CalibrationError(
            f"the views of the planar target are (nearly) parallel (largest angle between "
            f"them {spread:.1f} deg): the focal length is not determined; photograph the "
            "target tilted by 20-45 degrees in different directions"
        )
    cams = tuple(
        PinholeCamera.from_opencv(K, dist.ravel(), r, t, size=(w, h))
        for r, t in zip(rvecs, tvecs, strict=True)
    )
    return IntrinsicCalibration(
        cameras=cams,
        rms=float(rms),
        per_view_rms=np.asarray(per_view, dtype=np.float64).ravel(),
        used=tuple(range(len(obj))) if used is None else tuple(int(u) for u in used),
        n_points=int(sum(o.shape[0] for o in obj)),
        flags=fl,
    )


def calibrate_intrinsics_opencv(
    images: Sequence,
    pattern: tuple[str, tuple[int, int], float] = ("chessboard", (9, 6), 25.0),
    *,
    flags=("fix_aspect_ratio",),
) -> IntrinsicCalibration:
    """Intrinsic calibration from photos of a chessboard or circle grid (OpenCV).

    Parameters
    ----------
    images : sequence of arrays (h, w) or (h, w, 3), uint8
        The calibration photos (all the same size).
    pattern : (kind, (columns, rows), spacing_mm)
        ``kind`` in {"chessboard", "circles", "asymmetric_circles"}; inner corners or
        circles per row and column; square size or spacing in mm.
    flags : sequence of str or int
        See :func:`calibrate_planar_views` (default: ``CALIB_FIX_ASPECT_RATIO``, as
        OpenCV's ``calibration.cpp`` sample that published the reference values).

    Returns
    -------
    IntrinsicCalibration
        Cameras (one per view where the pattern was found) with shared intrinsics and
        distortion, RMS reprojection error.

    Raises
    ------
    CalibrationError
        The pattern was found in fewer than 3 images.

    Notes
    -----
    ``cv2.findChessboardCorners`` + ``cv2.cornerSubPix`` (or ``cv2.findCirclesGrid``)
    then ``cv2.calibrateCamera`` (Zhang's method with Brown-Conrady distortion).
    """
    kind, psize, spacing = pattern
    obj = pattern_points(kind, psize, spacing)
    uvs, xyzs, used = [], [], []
    shape = None
    for k, im in enumerate(images):
        im = np.asarray(im)
        if shape is None:
            shape = im.shape[:2]
        elif im.shape[:2] != shape:
            raise ValueError(f"image {k} has shape {im.shape[:2]}, the first {shape}")
        uv = find_pattern(im, kind, psize)
        if uv is None:
            log.info("pattern not found in image %d", k)
            continue
        uvs.append(uv)
        xyzs.append(obj)
        used.append(k)
    if len(uvs) < 3:
        raise CalibrationError(
            f"the {kind} {tuple(psize)} was found in {len(uvs)} of {len(images)} images; "
            "need 3. Check pattern=(kind, (columns, rows) of INNER corners, spacing)"
        )
    h, w = shape
    return calibrate_planar_views(uvs, xyzs, size=(w, h), flags=flags, used=used)


# --- from numbered targets ------------------------------------------------------------


def _match(detections: xr.Dataset, known_xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(uv (n, 2), xyz (n, 3), row/col (n, 2)) of targets present in both."""
    for name in ("u", "v"):
        if name not in detections:
            raise ValueError(f"detections must have variable {name!r} (TargetGrid.detect)")
    for name in ("row", "col"):
        if name not in detections.coords:
            raise ValueError(f"detections must have coordinate {name!r} (TargetGrid.detect)")
    if isinstance(known_xyz, xr.Dataset):
        k = known_xyz
        if "hidden" in k:
            k = k.where(~k["hidden"].astype(bool), drop=True)
        table = {
            (int(r), int(c)): (float(x), float(y), float(z))
            for r, c, x, y, z in zip(
                k["row"].values,
                k["col"].values,
                k["x"].values,
                k["y"].values,
                k["z"].values,
                strict=True,
            )
        }
    elif isinstance(known_xyz, Mapping):
        table = {(int(r), int(c)): tuple(map(float, p)) for (r, c), p in known_xyz.items()}
    elif callable(known_xyz):
        table = None
    else:
        raise TypeError(
            "known_xyz must be a Dataset with row, col, x, y, z; a mapping "
            "{(row, col): (x, y, z)}; or a callable (rows, cols) -> (n, 3)"
        )
    rows = detections["row"].values.astype(np.int64)
    cols = detections["col"].values.astype(np.int64)
    uv = np.stack([detections["u"].values, detections["v"].values], axis=1).astype(np.float64)
    ok = np.isfinite(uv).all(axis=1)
    if "status" in detections:
        ok &= detections["status"].values == 0
    if table is None:
        xyz = np.asarray(known_xyz(rows, cols), dtype=np.float64)
        if xyz.shape != (rows.size, 3):
            raise ValueError(
                f"known_xyz(rows, cols) must return ({rows.size}, 3); got {xyz.shape}"
            )
        ok &= np.isfinite(xyz).all(axis=1)
    else:
        xyz = np.array([table.get((r, c), (np.nan,) * 3) for r, c in zip(rows, cols, strict=True)])
        xyz = xyz.reshape(-1, 3)
        ok &= np.isfinite(xyz).all(axis=1)
    return uv[ok], xyz[ok], np.stack([rows[ok], cols[ok]], axis=1)


def calibrate_from_targets(
    detections: xr.Dataset,
    known_xyz,
    *,
    intrinsics: PinholeCamera | None = None,
    distortion: str = "none",
    loss: str = "soft_l1",
    f_scale: float = 1.0,
    min_points: int = 12,
) -> tuple[PinholeCamera, CalibrationReport]:
    """Calibrate a camera from one image of numbered targets with known coordinates.

    Parameters
    ----------
    detections : xarray.Dataset
        :meth:`stereotriax.targets.TargetGrid.detect` output (``u``, ``v``, coords
        ``row``, ``col``; labelled targets only are used).
    known_xyz : Dataset, mapping or callable
        The sheet's (or specimen's) known coordinates, mm: a Dataset over ``target``
        with ``x``, ``y``, ``z`` and coords ``row``, ``col`` (e.g.
        ``Specimen.labels_for_face``; ``hidden`` targets are skipped), a mapping
        ``{(row, col): (x, y, z)}``, or a callable ``(rows, cols) -> (n, 3)``.
    intrinsics : PinholeCamera, optional
        Known intrinsics and distortion (e.g. from :func:`calibrate_intrinsics_opencv`):
        then only the pose is estimated (``cv2.solvePnP``) and refined.
    distortion : {"none", "k1", "k1k2", "brown"}
        Distortion to fit in the refinement (without ``intrinsics``).
    loss, f_scale
        Robust loss of the refinement (see :meth:`PinholeCamera.refine`).
    min_points : int
        Fewest matched targets accepted.

    Returns
    -------
    camera : PinholeCamera
    report : CalibrationReport

    Raises
    ------
    CalibrationError
        Too few matched targets, or coplanar targets without ``intrinsics`` (a DLT
        needs depth: a sheet wrapped on the cell's outer cylinder has it).

    Notes
    -----
    Paper Eq. (3) (DLT, p34 = 1) then reprojection refinement (:doc:`/algorithms`,
    "Calibration"). Calibrate in air, on a sheet on the cell's outer surface, and
    model the cell explicitly (a DLT through the cell cannot absorb refraction).
    """
    uv, xyz, _ = _match(detections, known_xyz)
    if uv.shape[0] < min_points:
        raise CalibrationError(
            f"only {uv.shape[0]} detected targets match known coordinates; need "
            f"{min_points}. Check that detections and known_xyz use the same (row, col) "
            "numbering (origin at the reference intersection)"
        )
    size = None
    if "width" in detections.attrs and "height" in detections.attrs:
        size = (int(detections.attrs["width"]), int(detections.attrs["height"]))
    if intrinsics is not None:
        K, dist, _, _ = intrinsics.to_opencv()
        ok, rvec, tvec = cv2.solvePnP(xyz, uv, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("cv2.solvePnP failed on the matched targets")
        rvec, tvec = cv2.solvePnPRefineLM(xyz, uv, K, dist, rvec, tvec)
        cam = PinholeCamera.from_opencv(K, dist, rvec, tvec, size=intrinsics.size)
        err = cam.reprojection_error(uv, xyz)
        res = cam.project(xyz) - uv
        report = CalibrationReport(
            rms=float(np.sqrt(np.mean(err**2))),
            residuals=res,
            errors=err,
            parameter_names=("rx", "ry", "rz", "tx", "ty", "tz"),
            values=np.concatenate([np.ravel(rvec), np.ravel(tvec)]),
            standard_errors=np.full(6, np.nan),
            n_points=int(uv.shape[0]),
            converged=True,
            message="cv2.solvePnP + solvePnPRefineLM with fixed intrinsics",
        )
        return cam, report
    try:
        cam0 = PinholeCamera.from_dlt(uv, xyz, size=size)
    except CalibrationError:
        raise
    except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - defensive
        raise CalibrationError(f"DLT failed: {exc}") from exc
    return cam0.refine(uv, xyz, distortion=distortion, loss=loss, f_scale=f_scale)


def detections_to_views(
    detections: Sequence[xr.Dataset], known_xyz
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Matched ``(uv, xyz)`` per view from several detections of a planar target."""
    uvs, xyzs = [], []
    for d in detections:
        uv, xyz, _ = _match(d, known_xyz)
        uvs.append(uv)
        xyzs.append(xyz)
    return uvs, xyzs
