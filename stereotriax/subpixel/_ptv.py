"""PTV: the binarised centroid of the blob nearest a prediction (the paper's PTV step)."""

from __future__ import annotations

import cv2
import numpy as np

from stereotriax.subpixel._status import NO_BLOB, OK


def ptv_centroids(
    windows: np.ndarray,
    predicted: np.ndarray,
    polarity: np.ndarray,
    *,
    min_area: float = 4.0,
    min_contrast: float = 0.0,
):
    """Binarised centroid of the blob nearest a prediction, in each window.

    Parameters
    ----------
    windows : (n, h, w) array
        One window per target.
    predicted : (n, 2) array
        Predicted position ``(row, col)`` in window coordinates.
    polarity : (n,) array of +1 / -1
        +1 for bright targets on a dark background, -1 for dark targets.
    min_area : float
        Blobs smaller than this (pixel2) are noise and are ignored.
    min_contrast : float
        Windows whose ``max - min`` is below this are flat: no blob is looked for.

    Returns
    -------
    centroid : (n, 2) float64
        ``(row, col)`` centroid in window coordinates; NaN where no blob was found.
    area : (n,) float64
        Blob area (pixel2); NaN where none.
    status : (n,) int8
        ``ok`` or ``no_blob`` (``STATUS["subpixel"]``).

    Notes
    -----
    The threshold is the window's local mid level ``(min + max) / 2`` (the paper's
    binarisation, "Precision: introduction of sub-pixel DIC", made local). All the
    windows are labelled in one call of ``cv2.connectedComponentsWithStats`` on a
    mosaic of the windows separated by blank rows (8-connectivity); the blob whose
    centroid is nearest the prediction is kept.
    """
    n, h, w = windows.shape
    lo = windows.min(axis=(1, 2))
    hi = windows.max(axis=(1, 2))
    mid = 0.5 * (lo + hi)
    pol = np.asarray(polarity, dtype=np.float64).reshape(n, 1, 1)
    mosaic = np.zeros((n, h + 1, w), np.uint8)
    mosaic[:, :h] = (windows - mid[:, None, None]) * pol > 0
    mosaic[hi - lo <= min_contrast] = 0
    _, _, stats, cents = cv2.connectedComponentsWithStats(
        mosaic.reshape(n * (h + 1), w), connectivity=8, ltype=cv2.CV_32S
    )
    stats, cents = stats[1:], cents[1:]
    k = stats[:, cv2.CC_STAT_TOP] // (h + 1)
    crow = cents[:, 1] - k * (h + 1)
    ccol = cents[:, 0]
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    pred = np.asarray(predicted, dtype=np.float64)
    d2 = (crow - pred[k, 0]) ** 2 + (ccol - pred[k, 1]) ** 2
    d2[area < min_area] = np.inf
    centroid = np.full((n, 2), np.nan)
    out_area = np.full(n, np.nan)
    status = np.full(n, NO_BLOB, np.int8)
    if len(k):
        order = np.lexsort((d2, k))
        ks, first = np.unique(k[order], return_index=True)
        best = order[first]
        good = np.isfinite(d2[best])
        ks, best = ks[good], best[good]
        centroid[ks, 0] = crow[best]
        centroid[ks, 1] = ccol[best]
        out_area[ks] = area[best]
        status[ks] = OK
    return centroid, out_area, status


# --- ZNCC at integer shifts and the bi-quadratic peak -------------------------------
