"""The tracker's PTV step: each target's blob found against its own look in frame 0.

The hybrid tracker (:mod:`stereotriax.tracking`, paper Fig. 6) binarises a window
around each target's predicted position and takes the centroid of the blob nearest
the prediction (:func:`stereotriax.subpixel.ptv_centroids`, threshold at the window's
mid level). A window holds the target's neighbours too, and on a grid with coloured
reference dots they differ in contrast: a red dot has about a third of a white dot's
grey-level contrast, a green one about a half. Judged against the window's extremes
such a dot is lost: taken for a dark dot when a white neighbour sets the mid level
(and then the background is its blob), or below the mid level that a brighter
neighbour sets (and then the neighbour's blob is the one nearest the prediction, the
correlation starts there and matches it with a ZNCC near 1, since ZNCC ignores
contrast). Measured on rendered series through the cell (``benchmarks/large_strain.py``,
issue 20.3): the green column beside white dots, and the red row beside the green
intersection once the windows reach it, were matched on a neighbour or lost.

Here each target is judged against itself: its polarity against the window's median
(the background, a dot covering well under half of its window), its PTV window
clipped to its own dot level of frame 0 (so the mid level lies halfway between the
background and the target, and a brighter neighbour stays a blob of its own), and a
blob whose area is not within 1/1.5 to 1.5 times the target's own blob of frame 0
(two dots merged across a blurred gap, a dot cut by the window's edge) is no estimate.
See the Algorithms page ("Tracking to large strain").
"""

from __future__ import annotations

import math

import numpy as np

from stereotriax import subpixel as sp

#: Largest ratio between a PTV blob's area and the target's own blob in frame 0
#: (either way) for its centroid to be an estimate of the target: a homogeneous strain
#: of 15 % axial with er = -ea/2 changes a dot's area by 9 %, two merged dots double it.
AREA_RATIO = 1.5


def polarity(win: np.ndarray) -> np.ndarray:
    """``(n, h, w) -> (n,)``: +1 where the window's centre is bright, -1 where dark.

    Bright or dark against the window's median, its background: against the mid level
    of the window's extremes a coloured dot beside a white one was taken for a dark dot.
    """
    c = win[:, win.shape[1] // 2, win.shape[2] // 2]
    return np.where(c >= np.median(win.reshape(len(win), -1), axis=1), 1.0, -1.0)


def own_level(img, pos, pol, r_dot: float) -> np.ndarray:
    """Each target's own dot level ``(n,)``: the extreme grey level of its core.

    ``img (H, W), pos (n, 2) (row, col), pol (n,) -> (n,)``: the brightest pixel (the
    darkest, for dark dots) within half a dot radius of each centre.
    """
    h = max(1, int(0.5 * r_dot))
    core, _, _ = sp.extract_windows(img, np.rint(pos).astype(np.int64), h)
    return pol * (pol[:, None, None] * core).max(axis=(1, 2))


def estimates(img, pred, half: int, sel, run):
    """PTV estimates of targets ``sel`` near ``pred``, each window clipped to its level.

    Parameters
    ----------
    img : (H, W) array
    pred : (m, 2) array
        Predicted positions (row, col) of targets ``sel``, pixel.
    half : int
        Half side of the windows.
    sel : (m,) int array
        The targets, indices into the tracker's per-target state.
    run
        The tracker's state: ``polarity`` (:func:`polarity`), ``level_t0``
        (:func:`own_level`; None: no clipping), ``area_t0`` (each target's own blob
        area in frame 0, pixel2, NaN unknown; None: no check) and ``r_dot`` (the
        dots' radius, pixel: blobs under a tenth of a dot's area are noise).

    Returns
    -------
    est : (m, 2) float64
        Centroid (row, col) of the blob nearest each prediction, pixel.
    found : (m,) bool
        Whether ``est`` is an estimate of the target (a blob of the target's size).
    area : (m,) float64
        The blob's area (pixel2), NaN where none.
    """
    win, org, _ = sp.extract_windows(img, np.rint(pred).astype(np.int64), half)
    pol = run.polarity[sel]
    if run.level_t0 is not None:
        p = pol[:, None, None]
        win = p * np.minimum(p * win, (pol * run.level_t0[sel])[:, None, None])
    min_area = 0.1 * math.pi * run.r_dot**2
    cent, area, st = sp.ptv_centroids(win, pred - org, pol, min_area=min_area)
    found = st == sp.OK
    if run.area_t0 is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            found &= ~(np.abs(np.log(area / run.area_t0[sel])) > math.log(AREA_RATIO))
    return cent + org, found, area
