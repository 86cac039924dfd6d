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
from stereotriax.camera import DISTORTION_MODELS, CalibrationReport, PinholeCamera
from stereotriax.errors import CalibrationError
from stereotriax.residuals import residual_figure, residual_pattern

__all__ = [
    "IntrinsicCalibration",
    "SheetCalibration",
    "calibrate_camera_from_photos",
    "calibrate_from_targets",
    "calibrate_intrinsics_opencv",
    "calibrate_planar_views",
    "calibration_problems",
    "detections_to_views",
    "find_pattern",
    "pattern_points",
    "residual_figure",
    "write_calibration_report",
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
    distortion : {"none", "k1", "k1k2", "k1k2p1p2", "brown"}
        Distortion to fit in the refinement (without ``intrinsics``); see
        :meth:`PinholeCamera.refine`.
    loss, f_scale
        Robust loss of the refinement (see :meth:`PinholeCamera.refine`).
    min_points : int
        Fewest matched targets accepted.

    Returns
    -------
    camera : PinholeCamera
        The fitted camera.
    report : CalibrationReport
        Of its final refinement.

    Raises
    ------
    CalibrationError
        Too few matched targets, collinear targets, coplanar targets without
        ``intrinsics`` (a DLT needs depth: a sheet wrapped on the cell's outer cylinder
        has it), or targets behind the fitted camera (a numbering mirrored with respect
        to the known coordinates fits with a small RMS from behind the sheet).

    Notes
    -----
    Paper Eq. (3) (DLT, p34 = 1) then reprojection refinement (:doc:`/algorithms`,
    "Calibration"). Calibrate in air, on a sheet on the cell's outer surface, and
    model the cell explicitly (a DLT through the cell cannot absorb refraction).
    """
    uv, xyz, _ = _match(detections, known_xyz)
    size = None
    if "width" in detections.attrs and "height" in detections.attrs:
        size = (int(detections.attrs["width"]), int(detections.attrs["height"]))
    return _calibrate_matched(
        uv, xyz, size=size, intrinsics=intrinsics, distortion=distortion, loss=loss,
        f_scale=f_scale, min_points=min_points,
    )  # fmt: skip


def _check_spread(xyz: np.ndarray, *, planar_ok: bool) -> None:
    """Refuse coplanar (without intrinsics) or collinear targets, saying what to do."""
    c = xyz - xyz.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[1] <= 1e-6 * s[0]:
        raise CalibrationError(
            "the matched targets are collinear (one row or one column of the sheet): "
            "photograph more of the sheet so that several rows and columns are numbered"
        )
    if not planar_ok and s[2] <= 1e-3 * s[0]:
        raise CalibrationError(
            f"the matched targets are coplanar (depth spread {s[2] / s[0]:.1e} of their "
            "extent): a DLT needs depth. Wrap the sheet on the cell (its curvature gives "
            "depth) and number more columns, or give OpenCV intrinsics from chessboard "
            "views so that only the pose is fitted"
        )


def _check_in_front(cam: PinholeCamera, xyz: np.ndarray, stage: str) -> None:
    """Refuse a camera with targets on or behind it (a mirrored numbering fits so)."""
    depth = cam.to_camera(xyz)[:, 2]
    behind = int(np.sum(~(depth > 0)))
    if behind:
        raise CalibrationError(
            f"{stage}: {behind} of {depth.size} calibration targets lie behind the fitted "
            "camera. A numbering mirrored with respect to the sheet's coordinates (a "
            "flipped photo, the sheet's CSV of another sheet, rows or columns counted the "
            "other way, a reference_angle on the wrong side) fits with a small RMS from "
            "behind the sheet. Check the photo is not mirrored and that the sheet's CSV "
            "or parameters are those of the printed sheet"
        )


def _calibrate_matched(
    uv, xyz, *, size, intrinsics, distortion, loss, f_scale, min_points
) -> tuple[PinholeCamera, CalibrationReport]:
    """Calibrate from matched ``uv`` (n, 2) and ``xyz`` (n, 3); see calibrate_from_targets."""
    if uv.shape[0] < min_points:
        raise CalibrationError(
            f"only {uv.shape[0]} detected targets match known coordinates; need "
            f"{min_points}. Check that detections and known_xyz use the same (row, col) "
            "numbering (origin at the reference intersection)"
        )
    _check_spread(xyz, planar_ok=intrinsics is not None)
    if intrinsics is not None:
        K, dist, _, _ = intrinsics.to_opencv()
        ok, rvec, tvec = cv2.solvePnP(xyz, uv, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("cv2.solvePnP failed on the matched targets")
        rvec, tvec = cv2.solvePnPRefineLM(xyz, uv, K, dist, rvec, tvec)
        cam = PinholeCamera.from_opencv(K, dist, rvec, tvec, size=intrinsics.size)
        _check_in_front(cam, xyz, "solvePnP")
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
    _check_in_front(cam0, xyz, "DLT")
    cam, report = cam0.refine(uv, xyz, distortion=distortion, loss=loss, f_scale=f_scale)
    _check_in_front(cam, xyz, "refinement")
    return cam, report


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


# --- a camera from photos of the calibration sheet: the ``stereotriax calibrate`` steps ----


@dataclass(frozen=True, kw_only=True, eq=False)
class SheetCalibration:
    """One camera calibrated from its photos of the calibration sheet.

    Attributes
    ----------
    name : str
        Camera name.
    camera : PinholeCamera
    report : CalibrationReport
        Of the final fit (DLT then refinement, or solvePnP with given intrinsics).
    points : xarray.Dataset
        Over ``point`` (every matched target of every photo): ``u``, ``v`` (measured,
        pixel), ``du``, ``dv`` (projected minus measured, pixel), ``error`` (pixel),
        ``x``, ``y``, ``z`` (the sheet's coordinates, mm), ``used`` (bool: in the fit;
        False for dots too oblique for the perspective correction); coordinates
        ``photo`` (index into ``photos``), ``row``, ``col``. With the perspective
        correction, the model of a dot's centroid is the projected centre plus its
        predicted offset.
    photos : tuple of str
        The photos used, in order.
    covariance : CalibrationCovariance or None
        The fitted parameters' covariance and their sensitivity to the sheet's print
        scale and dot diameter (:func:`stereotriax.uncertainty.calibration_covariance`),
        the calibration's share of the systematic uncertainty (:doc:`/uncertainty`).
    """

    name: str
    camera: PinholeCamera
    report: CalibrationReport
    points: xr.Dataset
    photos: tuple[str, ...]
    covariance: object | None = None

    @property
    def rms_px(self) -> float:
        """Reprojection RMS over the targets used in the fit, pixel."""
        e = self.points["error"].values[self.points["used"].values]
        return float(np.sqrt(np.mean(e**2)))

    @property
    def n_points(self) -> int:
        """Number of matched targets used in the fit (over all photos)."""
        return int(self.points["used"].sum())

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the sheet's (world) frame, (3,) mm."""
        return np.asarray(self.camera.center, dtype=np.float64)

    @property
    def distance_from_axis(self) -> float:
        """Distance of the camera centre from the cell axis (world ``y`` axis), mm."""
        return float(np.hypot(self.centre[0], self.centre[2]))

    def worst(self, n: int = 10) -> xr.Dataset:
        """The ``n`` targets with the largest reprojection error, largest first."""
        order = np.argsort(-self.points["error"].values)[: int(n)]
        return self.points.isel(point=order)

    def facts(self) -> dict:
        """JSON-ready facts for :func:`stereotriax.io.save_cameras` ``calibration=``."""
        return {
            "rms_px": self.rms_px,
            "n_points": self.n_points,
            "n_photos": len(self.photos),
            "max_error_px": float(self.points["error"].max()),
            "centre_mm": [float(v) for v in self.centre],
            "distance_from_axis_mm": self.distance_from_axis,
            "method": self.report.message,
            **({} if self.covariance is None else {"covariance": self.covariance.to_dict()}),
        }


def _detect_photo(grid, image, where: str) -> xr.Dataset:
    from stereotriax.errors import DetectionError
    from stereotriax.io import read_image

    img = read_image(image, grey=False) if not isinstance(image, np.ndarray) else image
    try:
        return grid.detect(img)
    except DetectionError as exc:
        raise CalibrationError(
            f"{where}: the sheet's dots could not be found or numbered: {exc}. Check the "
            "photo shows the sheet with its red row and green column, in focus"
        ) from exc


def calibrate_camera_from_photos(
    photos: Sequence,
    known_xyz,
    *,
    name: str = "camera",
    grid=None,
    intrinsics: PinholeCamera | None = None,
    distortion: str = "none",
    min_points: int = 30,
    dot_diameter: float | None = None,
) -> SheetCalibration:
    """Detect, number and calibrate one camera from its photos of the calibration sheet.

    Every photo must show the sheet from the same camera pose (several photos average
    the noise); their matched targets are fitted together: DLT (paper Eq. 3) then
    reprojection refinement (:func:`calibrate_from_targets`), or solvePnP with given
    ``intrinsics``.

    Parameters
    ----------
    photos : sequence of path or uint8 array
        The sheet photos of this camera.
    known_xyz
        The sheet's coordinates (:func:`calibrate_from_targets`), e.g.
        :meth:`stereotriax.sheet.CalibrationSheet.known_xyz` or
        :func:`stereotriax.sheet.read_sheet_csv`.
    name : str
        Camera name, for messages.
    grid : TargetGrid, optional
        Detection options (default: red reference row, green reference column).
    intrinsics : PinholeCamera, optional
        Known intrinsics and distortion (OpenCV chessboard calibration).
    distortion : {"none", "k1", "k1k2", "k1k2p1p2", "brown"}
        Distortion fitted in the refinement (without ``intrinsics``); ``"k1k2p1p2"``
        for a lens that distorts (:doc:`/algorithms`, "Distortion in the loop").
    min_points : int
        Fewest matched targets accepted (over all photos).
    dot_diameter : float, optional
        Printed dot diameter, mm, of a sheet wrapped on a cylinder about the world
        ``y`` axis (the cell). Given, the perspective offset of each dot's image
        centroid from the image of its centre is predicted from the fitted camera
        (:func:`stereotriax.eccentricity.dot_offsets`) and the fit repeated with the
        measured centroids corrected until the camera centre stops moving
        (:func:`stereotriax.eccentricity.iterate_corrected`; dots seen more obliquely
        than the offsets are trusted for are left out): on the demo's sheet this takes
        the camera centres from 0.11 mm to under 0.01 mm of the truth. None: no
        correction.

    Returns
    -------
    SheetCalibration

    Raises
    ------
    CalibrationError
        A photo where the sheet cannot be numbered, too few or coplanar targets,
        targets behind the fitted camera (a mirrored numbering), photos of different
        sizes.
    """
    from stereotriax.targets import TargetGrid

    check_choice("distortion", distortion, DISTORTION_MODELS)
    if len(photos) == 0:
        raise CalibrationError(f"camera {name!r}: no photos of the calibration sheet given")
    grid = grid or TargetGrid()
    uvs, xyzs, rcs, idx, labels, size = [], [], [], [], [], None
    for k, ph in enumerate(photos):
        label = str(ph) if not isinstance(ph, np.ndarray) else f"photo {k}"
        ds = _detect_photo(grid, ph, f"camera {name!r}, {label}")
        this = (int(ds.attrs["width"]), int(ds.attrs["height"]))
        if size is not None and this != size:
            raise CalibrationError(
                f"camera {name!r}: {label} is {this[0]} x {this[1]} px, the first photo "
                f"{size[0]} x {size[1]}; every photo of a camera must have the same size"
            )
        size = this
        uv, xyz, rc = _match(ds, known_xyz)
        log.info("camera %s, %s: %d targets numbered and matched", name, label, uv.shape[0])
        uvs.append(uv)
        xyzs.append(xyz)
        rcs.append(rc)
        idx.append(np.full(uv.shape[0], k))
        labels.append(label)
    uv, xyz, rc = np.concatenate(uvs), np.concatenate(xyzs), np.concatenate(rcs)
    kw = {
        "size": size, "intrinsics": intrinsics, "distortion": distortion, "loss": "soft_l1",
        "f_scale": 1.0, "min_points": min_points,
    }  # fmt: skip
    bias = np.zeros_like(uv)
    used = np.ones(uv.shape[0], dtype=bool)
    try:
        cam, report = _calibrate_matched(uv, xyz, **kw)
        if dot_diameter is not None:
            # a dot's image centroid is not the image of its centre (perspective on the
            # cylinder): refit with corrected centroids until the camera stops moving
            from stereotriax._dot_offsets import cylinder_normals, iterate_corrected

            _check_on_cylinder(xyz, name)
            normals, radii = cylinder_normals(xyz)
            cam, report, off, used, _ = iterate_corrected(
                lambda u, x: _calibrate_matched(u, x, **kw),
                uv, xyz, normals, radii, float(dot_diameter), camera=cam,
            )  # fmt: skip
            bias = np.where(used[:, None], off.offset, 0.0)
    except CalibrationError as exc:
        raise CalibrationError(f"camera {name!r}: {exc}") from exc
    res = cam.project(xyz) + bias - uv
    cov = _calibration_covariance(cam, report, uv, xyz, rc, bias, used, dot_diameter)
    points = _sheet_points(uv, res, used, xyz, np.concatenate(idx), rc, name=name, size=size)
    return SheetCalibration(
        name=name, camera=cam, report=report, points=points, photos=tuple(labels),
        covariance=cov,
    )  # fmt: skip


def _sheet_points(uv, res, used, xyz, photo, rc, *, name: str, size) -> xr.Dataset:
    """The matched dots of one camera as :attr:`SheetCalibration.points`.

    ``uv`` (n, 2) measured centroids and ``res`` (n, 2) residuals (projected minus
    measured), pixel; ``used`` (n,) bool; ``xyz`` (n, 3) mm; ``photo`` (n,) photo index;
    ``rc`` (n, 2) row and column; ``size`` the image's (width, height).
    """
    px = {"units": "pixel"}
    mm = {"units": "mm"}
    return xr.Dataset(
        {
            "u": ("point", uv[:, 0], px),
            "v": ("point", uv[:, 1], px),
            "du": ("point", res[:, 0], px),
            "dv": ("point", res[:, 1], px),
            "error": ("point", np.hypot(res[:, 0], res[:, 1]), px),
            "used": ("point", np.asarray(used, dtype=bool)),
            "x": ("point", xyz[:, 0], mm),
            "y": ("point", xyz[:, 1], mm),
            "z": ("point", xyz[:, 2], mm),
        },
        coords={
            "photo": ("point", np.asarray(photo)),
            "row": ("point", rc[:, 0]),
            "col": ("point", rc[:, 1]),
        },
        attrs={"camera": name, "width": size[0], "height": size[1]},
    )


def _calibration_covariance(cam, report, uv, xyz, rc, bias, used, dot_diameter):
    """The fit's :class:`~stereotriax.uncertainty.CalibrationCovariance` (None: none).

    Its parameters are the refinement's (or the pose's, with given intrinsics); the
    print scale's sensitivity from the sheet's geometry, the dot diameter's from the
    eccentricity model's offsets (:func:`stereotriax.eccentricity.dot_offsets`).
    """
    from stereotriax import uncertainty as unc

    names = tuple(report.parameter_names)
    if not set(names) <= set(unc.CAMERA_PARAMETERS) or used.sum() * 2 <= len(names):
        return None
    u, x, b = uv[used], xyz[used], bias[used]
    diam = None
    if dot_diameter is not None:
        from stereotriax._dot_offsets import cylinder_normals, dot_offsets

        normals, radii = cylinder_normals(x)
        h = 0.01 * float(dot_diameter)
        off = [
            dot_offsets(cam, x, normals, float(dot_diameter) + sh, radius=radii).offset
            for sh in (h, -h)
        ]
        diam = np.nan_to_num((off[0] - off[1]) / (2 * h))
    scale = unc.sheet_scale_derivative(x, rc[used])
    try:
        return unc.calibration_covariance(
            cam, u, x, names=names, bias=b, scale_derivative=scale, bias_diameter_derivative=diam
        )
    except (ValueError, np.linalg.LinAlgError) as exc:  # pragma: no cover - degenerate fit
        log.warning("no calibration covariance: %s", exc)
        return None


def _check_on_cylinder(xyz: np.ndarray, name: str) -> None:
    r = np.hypot(xyz[:, 0], xyz[:, 2])
    if np.ptp(r) > 1e-3 * max(float(r.mean()), 1.0):
        raise CalibrationError(
            f"camera {name!r}: the perspective correction (dot_diameter) needs the dots on "
            f"a cylinder about the cell axis; their radii span {r.min():.3f}-{r.max():.3f} mm"
        )


def calibration_problems(
    results: Mapping[str, SheetCalibration],
    *,
    rms_threshold: float | None = None,
    cell_outer_radius: float | None = None,
    patterns: Mapping | None = None,
) -> list[str]:
    """What is wrong with a set of calibrated cameras, one sentence each (empty: nothing).

    Checks: a camera centre inside the cell (closer to the cell axis than
    ``cell_outer_radius``), a reprojection RMS above ``rms_threshold`` (pixel), and
    residuals with the pattern of a lens distortion the model leaves out
    (:func:`stereotriax.residuals.residual_pattern`, computed unless ``patterns`` gives
    them by camera): the refusal names the residual figure of the report
    (``<camera>_residuals.png``) and the model to fit.
    """
    out = []
    for name, r in results.items():
        if cell_outer_radius is not None and r.distance_from_axis <= cell_outer_radius:
            out.append(
                f"camera {name!r}: its centre is {r.distance_from_axis:.1f} mm from the cell "
                f"axis, inside the cell (outer radius {cell_outer_radius:g} mm). The sheet's "
                "coordinates do not match the photos: check the sheet's CSV or parameters "
                "(outer_radius, pitch, reference_angle) are those of the printed sheet, and "
                "calibration.cell_outer_radius"
            )
        pattern = patterns[name] if patterns is not None else residual_pattern(r)
        lens = pattern.verdict(f"{name}_residuals.png") if pattern.fit_distortion else None
        if rms_threshold is not None and not r.rms_px <= rms_threshold:
            w = r.worst(1)
            todo = (
                lens
                or f'Fit distortion (distortion = "{pattern.richer or "k1k2p1p2"}"), give '
                "intrinsics from chessboard views"
            )
            out.append(
                f"camera {name!r}: reprojection RMS {r.rms_px:.3f} px is above the threshold "
                f"{rms_threshold:g} px (worst target row {int(w.row[0])}, col {int(w.col[0])}: "
                f"{float(w.error[0]):.2f} px); {todo}; check the sheet lies flat on the cell "
                "and the photos are sharp, or raise rms_threshold if this is the expected "
                "accuracy"
            )
        elif lens:
            out.append(
                f"camera {name!r}: reprojection RMS {r.rms_px:.3f} px, but {lens}: a model "
                "that leaves the lens out moves the camera (0.05 mm for decentring of 1e-4)"
            )
    return out


def write_calibration_report(
    folder,
    results: Mapping[str, SheetCalibration],
    *,
    problems: Sequence[str] = (),
    n_worst: int = 10,
    settings: Mapping | None = None,
    patterns: Mapping | None = None,
    sheet: Mapping | None = None,
) -> dict:
    """Write the calibration report: numbers, residuals and figures.

    Files in ``folder``: ``summary.json`` (per camera: ``rms_px``, ``n_points``,
    centre, distance from the cell axis, what its residuals say (``residuals``:
    :meth:`stereotriax.residuals.ResidualPattern.to_dict` and its ``verdict``); the
    sheet's geometry, the ``problems``), ``report.txt`` (the same in sentences),
    ``cameras.csv`` (camera centres, mm, and their distances from the cell axis),
    ``residuals.csv`` (every matched target: camera, photo, row, col, u, v, du, dv,
    error in pixel, x, y, z in mm), ``worst_residuals.csv`` (the ``n_worst`` largest
    per camera) and ``<camera>_residuals.png`` (the residual vectors over the image and
    the radial residual against the image radius:
    :func:`stereotriax.residuals.residual_figure`).

    Parameters
    ----------
    folder
        The report folder (created).
    results : mapping of str to SheetCalibration
    problems : sequence of str
        :func:`calibration_problems`.
    n_worst : int
        Worst targets per camera in ``worst_residuals.csv``.
    settings : mapping, optional
        Recorded as given.
    patterns : mapping of str to ResidualPattern, optional
        By camera (computed when None).
    sheet : mapping, optional
        The sheet's geometry (:meth:`stereotriax.sheetfit.SheetFit.to_dict`).

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    import json
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    patterns = patterns or {n: residual_pattern(r) for n, r in results.items()}
    cams = {}
    for n, r in results.items():
        verdict = patterns[n].verdict(f"{n}_residuals.png")
        cams[n] = {**r.facts(), "residuals": {**patterns[n].to_dict(), "verdict": verdict}}
    summary = {
        "cameras": cams,
        "sheet": dict(sheet or {}),
        "problems": list(problems),
        "settings": dict(settings or {}),
    }
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    (folder / "report.txt").write_text(_report_text(summary))
    _write_tables(folder, results, n_worst)
    for n, r in results.items():
        residual_figure(r, patterns[n]).savefig(folder / f"{n}_residuals.png", dpi=100)
    return summary


def _report_text(summary: dict) -> str:
    """The report's sentences: each camera, the sheet, the problems."""
    lines = ["stereotriax calibrate: the calibration report", ""]
    for n, c in summary["cameras"].items():
        x, y, z = c["centre_mm"]
        lines.append(
            f"{n}: RMS {c['rms_px']:.4f} px over {c['n_points']} targets in "
            f"{c['n_photos']} photo(s); centre ({x:.3f}, {y:.3f}, {z:.3f}) mm, "
            f"{c['distance_from_axis_mm']:.3f} mm from the cell axis"
        )
        lines.append(f"  {c['residuals']['verdict']}")
    if summary["sheet"]:
        s = summary["sheet"]
        lines += ["", f"sheet: {s.get('description', s)}"]
    lines += ["", "problems:" if summary["problems"] else "no problems"]
    lines += [f"  {p}" for p in summary["problems"]]
    return "\n".join(lines) + "\n"


def _write_tables(folder, results, n_worst: int) -> None:
    """``cameras.csv``, ``residuals.csv`` and ``worst_residuals.csv``."""
    import csv

    with open(folder / "cameras.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["camera", "x_mm", "y_mm", "z_mm", "distance_from_axis_mm", "rms_px", "n_points"]
        )
        for n, r in results.items():
            c = r.centre
            w.writerow(
                [n, f"{c[0]:.4f}", f"{c[1]:.4f}", f"{c[2]:.4f}", f"{r.distance_from_axis:.4f}",
                 f"{r.rms_px:.5f}", r.n_points]
            )  # fmt: skip
    head = ["camera", "photo", "row", "col", "u_px", "v_px", "du_px", "dv_px", "error_px"]
    head += ["x_mm", "y_mm", "z_mm"]
    for fname, pick in (("residuals.csv", None), ("worst_residuals.csv", n_worst)):
        with open(folder / fname, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(head)
            for n, r in results.items():
                p = r.points if pick is None else r.worst(pick)
                for k in range(p.sizes["point"]):
                    q = p.isel(point=k)
                    w.writerow(
                        [n, r.photos[int(q.photo)], int(q.row), int(q.col)]
                        + [f"{float(q[v]):.5f}" for v in ("u", "v", "du", "dv", "error")]
                        + [f"{float(q[v]):.5f}" for v in ("x", "y", "z")]
                    )
