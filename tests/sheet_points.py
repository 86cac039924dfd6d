"""Calibrations of one camera from a wrapped sheet's dots without images (fast).

The dots' true positions are projected by a (distorting) camera, the centroids get
Gaussian noise, and the camera is fitted to the dots' CSV coordinates by the DLT and
the refinement, as :func:`stereotriax.calibrate.calibrate_camera_from_photos` does after
detection: a :class:`~stereotriax.calibrate.SheetCalibration` for the tests of
``residuals`` and ``sheetfit``.
"""

import numpy as np

from stereotriax.calibrate import SheetCalibration, _sheet_points
from stereotriax.camera import PinholeCamera


def sheet_calibration(
    camera, known, *, rng, true_xyz=None, distortion="none", sigma=0.02, name="camera"
):
    """``camera`` photographing the sheet's dots (at ``true_xyz``, default the CSV's)."""
    keys = list(known)
    csv = np.array([known[k] for k in keys], dtype=float)
    X = csv if true_xyz is None else np.asarray(true_xyz, float)
    uv = camera.project(X)
    normal = X * np.array([1.0, 0.0, 1.0])
    w, h = camera.size
    keep = np.einsum("ij,ij->i", camera.center - X, normal) > 0.3 * np.linalg.norm(
        camera.center - X, axis=1
    ) * np.linalg.norm(normal, axis=1)
    keep &= (uv[:, 0] > 5) & (uv[:, 0] < w - 5) & (uv[:, 1] > 5) & (uv[:, 1] < h - 5)
    uv = uv[keep] + sigma * rng.standard_normal((int(keep.sum()), 2))
    csv = csv[keep]
    rc = np.array(keys)[keep]
    fit, report = PinholeCamera.from_dlt(uv, csv, size=camera.size).refine(
        uv, csv, distortion=distortion
    )
    res = fit.project(csv) - uv
    n = uv.shape[0]
    points = _sheet_points(
        uv, res, np.ones(n, bool), csv, np.zeros(n, int), rc, name=name, size=camera.size
    )
    return SheetCalibration(name=name, camera=fit, report=report, points=points, photos=("s",))
