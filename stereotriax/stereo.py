"""Stereo consistency: views matched by label, the miss a calibration allows, the guard.

The cameras of a face see the same targets; their ``(row, col)`` labels match the
views (:func:`match_views`). Two rays through one target meet only if the cameras, their
photos and the cell belong together: :func:`expected_miss_distance` says how far they
may miss given each camera's calibration RMS, and :func:`check_stereo` stops a face whose
first-frame rays miss by more than :data:`FACE_MISS_RATIO` times that
(docs/reliability.md, "Stereo consistency"). :class:`~stereotriax.rig.Test` runs the
guard after the cell's pose is refined (:mod:`stereotriax.cellfit`); the names are
re-exported by :mod:`stereotriax.rig`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax.errors import StereoConsistencyError
from stereotriax.triangulate import triangulate
from stereotriax.vocabulary import STATUS

__all__ = [
    "DEFAULT_RMS_PX",
    "FACE_MISS_RATIO",
    "MIN_RMS_PX",
    "check_stereo",
    "expected_miss_distance",
    "match_views",
]

log = logging.getLogger(__name__)

_TRACKED = (STATUS["tracking"].tracked, STATUS["tracking"].corrected)
_UNLABELLED = np.iinfo(np.int64).min
_TRI = STATUS["triangulation"]

#: Calibration RMS (pixel) assumed for a camera whose calibration file carries none.
DEFAULT_RMS_PX = 0.5
#: Floor of the per-camera pixel error (pixel): tracking noise and model errors that a
#: calibration's reprojection RMS does not see.
MIN_RMS_PX = 0.1
#: A face whose median first-frame miss distance exceeds this many times what its
#: calibration allows stops the run (:class:`~stereotriax.errors.StereoConsistencyError`).
FACE_MISS_RATIO = 3.0


def match_views(tracks: Sequence[xr.Dataset]) -> tuple[pd.MultiIndex, np.ndarray]:
    """Match the targets of several cameras by their ``(row, col)`` labels.

    Parameters
    ----------
    tracks
        Tracking results, one per camera, over ``(time, target)`` with ``u``, ``v``,
        ``status`` and coordinates ``row``, ``col``; all with the same times.

    Returns
    -------
    labels : pandas.MultiIndex
        The ``(row, col)`` labels seen by at least two cameras, sorted.
    uv : ndarray, shape (n_camera, n_time, n_label, 2)
        Pixel coordinates; NaN where a camera does not see the target or its track is
        not a measurement (status other than tracked or corrected).
    """
    keys = []
    for tr in tracks:
        rc = pd.MultiIndex.from_arrays([tr["row"].values, tr["col"].values])
        keys.append(rc)
    counts = pd.Series(np.concatenate([k.to_numpy() for k in keys])).value_counts()
    common = sorted(k for k, n in counts.items() if n >= 2 and _UNLABELLED not in k)
    labels = pd.MultiIndex.from_tuples(common, names=["row", "col"])
    n_time = tracks[0].sizes["time"]
    uv = np.full((len(tracks), n_time, len(labels), 2), np.nan)
    for i, (tr, rc) in enumerate(zip(tracks, keys, strict=True)):
        if tr.sizes["time"] != n_time:
            raise ValueError("all cameras of a face need the same number of frames")
        pos = labels.get_indexer(rc)
        ok = pos >= 0
        good = np.isin(tr["status"].values, _TRACKED)
        u = np.where(good, tr["u"].values, np.nan)[:, ok]
        v = np.where(good, tr["v"].values, np.nan)[:, ok]
        uv[i][:, pos[ok], 0] = u
        uv[i][:, pos[ok], 1] = v
    return labels, uv


def expected_miss_distance(face, points: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The ray miss distance (mm) a face's calibration allows at each point.

    Each view's pixel error, ``s_c = max(rms_px_c, MIN_RMS_PX)`` pixels (the camera's
    calibration RMS, :data:`DEFAULT_RMS_PX` when its file carries none), is turned
    into millimetres at the point by the pixel footprint ``|X - C_c| / f_c`` (distance
    from the camera centre ``C_c`` to the point over the focal length
    ``f_c = sqrt(fx fy)`` in pixels); the expectation is their RMS over the views
    used::

        expected = sqrt(mean_c (s_c |X - C_c| / f_c)^2)

    Through a cell the straight-line footprint overestimates the true one (refraction
    narrows the ray bundle in the water), so the threshold errs on the lenient side.
    For two views whose rays carry independent errors of ``sigma`` mm, the miss
    distance (RMS distance of the point to the rays) is about ``0.5 sigma``.

    Parameters
    ----------
    face
        The face (its cameras and ``rms_px``).
    points : ndarray, shape (..., 3)
        Triangulated points (mm), NaN where unknown.
    uv : ndarray, shape (n_camera, ..., 2)
        The pixels triangulated, NaN where a camera does not see the point.

    Returns
    -------
    ndarray, shape (...,)
        The expected miss distance (mm); NaN where the point is NaN.
    """
    pts = np.asarray(points, dtype=float)
    uv = np.asarray(uv, dtype=float)
    cams = list(face.cameras)
    if uv.shape[0] != len(cams) or uv.shape[1:-1] != pts.shape[:-1]:
        raise ValueError(
            f"uv must have shape ({len(cams)}, {', '.join(map(str, pts.shape[:-1]))}, 2); "
            f"got {uv.shape}"
        )
    total = np.zeros(pts.shape[:-1])
    count = np.zeros(pts.shape[:-1])
    for k, name in enumerate(cams):
        cam = face.cameras[name]
        f = float(np.sqrt(cam.fx * cam.fy))
        dist = np.linalg.norm(pts - cam.center, axis=-1)
        seen = np.isfinite(uv[k]).all(-1) & np.isfinite(dist)
        s_mm = face.pixel_error(name) * dist / f
        total += np.where(seen, s_mm**2, 0.0)
        count += seen
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)


def _flag_large_miss(tri, expected: np.ndarray, tolerance: float):
    """NaN and ``large_miss_distance`` where the rays miss by more than allowed."""
    with np.errstate(invalid="ignore"):
        bad = (tri.status == _TRI.ok) & (tri.miss_distance > tolerance * expected)
    if not bad.any():
        return tri
    status = np.where(bad, _TRI.large_miss_distance, tri.status).astype(tri.status.dtype)
    points = np.where(bad[..., None], np.nan, tri.points)
    return tri._replace(points=points, status=status)


def _detections_as_tracks(det: xr.Dataset) -> xr.Dataset:
    """A first-frame detection in the shape of a one-frame track (for ``match_views``)."""
    tracked, lost = STATUS["tracking"].tracked, STATUS["tracking"].lost
    ok = det["status"].values == STATUS["detection"].ok
    ds = xr.Dataset(
        {
            "u": ("target", det["u"].values),
            "v": ("target", det["v"].values),
            "status": ("target", np.where(ok, tracked, lost).astype(np.int8)),
        },
        coords={"row": ("target", det["row"].values), "col": ("target", det["col"].values)},
    )
    return ds.expand_dims(time=[0])


def check_stereo(
    face,
    first: Mapping[str, xr.Dataset],
    *,
    refine: bool = False,
    limit: float = FACE_MISS_RATIO,
) -> dict:
    """Refuse a face whose cameras' rays do not meet in the first frame.

    The first-frame detections of the face's cameras are matched by ``(row, col)``
    and triangulated through ``face.cell`` (in a run, the cell whose pose
    :mod:`stereotriax.cellfit` refined). The run stops when fewer than half of the
    targets seen by two cameras triangulate, or when the median ratio of the miss
    distance to :func:`expected_miss_distance` exceeds ``limit``: a good
    calibration gives a ratio near 0.5 (docs/reliability.md, "Stereo consistency").

    Parameters
    ----------
    face
        The face.
    first
        ``TargetGrid.detect`` results of the first frame by camera name.
    refine
        Reprojection-optimal triangulation, as the run uses.
    limit
        The largest median ratio accepted (:data:`FACE_MISS_RATIO` by default;
        ``Test(face_miss_ratio=)``, ``[test] face_miss_ratio``).

    Returns
    -------
    dict
        ``median_miss_mm``, ``median_expected_mm``, ``median_ratio``, ``n_targets``.

    Raises
    ------
    StereoConsistencyError
        Naming the likely causes: cameras swapped, a wrong calibration file, a wrong
        cell.
    """
    _, uv = match_views([_detections_as_tracks(first[c]) for c in face.cameras])
    pairs = np.isfinite(uv).all(-1).sum(0) >= 2  # (1, L)
    n_pairs = int(pairs.sum())
    if n_pairs == 0:
        log.warning("face %s: no target is seen by two cameras in the first frame", face.name)
        return {"median_miss_mm": np.nan, "median_expected_mm": np.nan, "median_ratio": np.nan}
    tri = triangulate(list(face.cameras.values()), uv, face.cell, refine=refine)
    ok = (tri.status == _TRI.ok) & pairs
    causes = (
        "Likely causes: the cameras' photos are swapped (check the images folder of each "
        "camera against its name in the calibration file), the calibration file belongs to "
        "other cameras or an earlier set-up (check the face's calibration file), or the cell "
        "is wrong (its radii and refractive indices, or a cell given for a test in air or "
        "none for one in water)."
    )
    if ok.sum() < 0.5 * n_pairs:
        codes, counts = np.unique(tri.status[pairs], return_counts=True)
        why = {_TRI.meanings[c]: int(n) for c, n in zip(codes, counts, strict=True)}
        raise StereoConsistencyError(
            f"face {face.name!r}: only {int(ok.sum())} of the {n_pairs} targets seen by two "
            f"cameras in the first frame triangulate (statuses {why}). {causes}"
        )
    expected = expected_miss_distance(face, tri.points, uv)
    ratio = tri.miss_distance[ok] / expected[ok]
    facts = {
        "median_miss_mm": float(np.median(tri.miss_distance[ok])),
        "median_expected_mm": float(np.median(expected[ok])),
        "median_ratio": float(np.median(ratio)),
        "n_targets": int(ok.sum()),
    }
    log.info(
        "face %s: first-frame miss distance %.3g mm (median of %d), %.2g times the %.3g mm "
        "the calibration allows",
        face.name,
        facts["median_miss_mm"],
        facts["n_targets"],
        facts["median_ratio"],
        facts["median_expected_mm"],
    )
    if facts["median_ratio"] > limit:
        rms = {c: round(face.pixel_error(c), 3) for c in face.cameras}
        raise StereoConsistencyError(
            f"face {face.name!r}: in the first frame the cameras' rays miss each other by "
            f"{facts['median_miss_mm']:.3g} mm (median over {facts['n_targets']} targets), "
            f"{facts['median_ratio']:.0f} times the {facts['median_expected_mm']:.2g} mm the "
            f"calibration allows (pixel errors {rms} px; the limit is {limit:g} times, "
            f"[test] face_miss_ratio). {causes}"
        )
    return facts
