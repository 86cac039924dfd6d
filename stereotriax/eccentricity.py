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
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from stereotriax._dot_offsets import (
    _FLAGS,
    MAX_OBLIQUITY,
    DotOffsets,
    correct_pixels,
    cylinder_normals,
    dot_offsets,
    iterate_corrected,
)
from stereotriax._validation import as_points, check_choice
from stereotriax.calibrate import _calibrate_matched, _match, calibrate_from_targets
from stereotriax.camera import CalibrationReport, PinholeCamera
from stereotriax.vocabulary import annotate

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
