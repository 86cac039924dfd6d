"""Blobs: connected components, their shapes and centroids, noise rejection (step 2).

Step 2 of :mod:`stereotriax.targets`, whose docstring describes the method.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import cv2
import numpy as np
import xarray as xr

from stereotriax import vocabulary
from stereotriax._validation import check_choice
from stereotriax.targets._threshold import (
    _METHODS,
    POLARITIES,
    _as_grey,
    _auto_polarity,
    _binarise,
    _check_block,
    _estimate_diameter,
)

log = logging.getLogger("stereotriax.targets")

_CENTROIDS = ("binary", "weighted")


class _Blobs(NamedTuple):
    u: np.ndarray
    v: np.ndarray
    area: np.ndarray  # pixel count of the blob
    filled: np.ndarray  # area with holes filled
    circularity: np.ndarray
    hole_fraction: np.ndarray  # hole area / filled area
    bbox: np.ndarray  # (n, 4) x, y, w, h
    label: np.ndarray  # component label in the label image


def _weighted_centroid(labels, grey, lab, x, y, bw, bh, polarity):
    """Grey-level centroid of one blob above its local membrane level, or None.

    The region is the blob's own extent at a quarter of its contrast (a threshold
    relative to the dot itself, so a bright strip or a neighbour raising the
    adaptive threshold on one side does not erode it), grown by 1 px for the
    anti-aliased rim; pixels of other blobs are excluded. Weights are the excess
    over the background, the median of the surrounding unlabelled pixels.
    """
    H, W = labels.shape
    m2 = max(3, int(0.25 * max(bw, bh)))
    xa, ya = max(0, x - m2), max(0, y - m2)
    xb, yb = min(W, x + bw + m2), min(H, y + bh + m2)
    lab_c = labels[ya:yb, xa:xb]
    own = lab_c == lab
    g = grey[ya:yb, xa:xb].astype(np.float32)
    if polarity == "dark":
        g = 255.0 - g
    others = (lab_c != 0) & ~own
    bgmask = ~(cv2.dilate(own.view(np.uint8), _DISK5) > 0) & ~others
    nb = int(np.count_nonzero(bgmask))
    if nb < 4:
        return None
    bgv = g[bgmask]
    bg = float(np.partition(bgv, nb // 2)[nb // 2])
    ov = g[own]
    k90 = int(0.9 * (ov.size - 1))
    peak = float(np.partition(ov, k90)[k90])
    if not peak > bg:
        return None
    level = ((g > bg + 0.25 * (peak - bg)) & ~others).view(np.uint8)
    n, cc = cv2.connectedComponents(level, connectivity=8)
    if n > 2:
        hits = np.bincount(cc[own], minlength=n)
        hits[0] = 0
        level = (cc == int(np.argmax(hits))).view(np.uint8)
    region = (cv2.dilate(level, _CROSS3) > 0) & ~others
    wgt = np.where(region, np.maximum(g - bg, 0), 0).astype(np.float64)
    sw = wgt.sum()
    if not sw > 0:
        return None
    cx = (wgt.sum(axis=0) * np.arange(xa, xb)).sum() / sw
    cy = (wgt.sum(axis=1) * np.arange(ya, yb)).sum() / sw
    # how far a gain gradient k (1/px) would pull the centroid: M k (_gain_corrected)
    lit_img = 255.0 - g if polarity == "dark" else g
    sign = -1.0 if polarity == "dark" else 1.0
    jj, ii = np.nonzero(region)
    dx, dy = ii + xa - cx, jj + ya - cy
    li = lit_img[jj, ii]
    moments = sign * np.array([(dx * dx * li).sum(), (dx * dy * li).sum(), (dy * dy * li).sum()])
    lit = 255.0 - bg if polarity == "dark" else peak
    return cx, cy, moments / sw, lit


def _gain_corrected(u, v, moments, lit, shape):
    """Weighted centroids freed of the pull of a smooth gain gradient, ``(u, v)``.

    Vignetting and uneven light multiply a dot and its surround alike: a gain
    ``1 + k.(x - c)`` across a dot tilts its weights and moves its grey-level centroid
    by ``M k``, ``M`` the weights' second moments in the lit intensity (toward the
    brighter side, a bias that grows toward the frame's corners: 0.02 px at a quarter
    of the paper's resolution for 30 % vignetting). The gain's logarithm is fitted as
    a quadratic over the image to the lit level of every blob (the dots' for light
    dots, the membrane's round them for dark ones; blobs off the fit by more than
    three robust sigmas, such as coloured dots, are left out of it), and ``M k``
    subtracted. Fewer than 12 blobs: unchanged.
    """
    ok = np.isfinite(u) & np.isfinite(lit) & (lit > 0)
    if ok.sum() < 12:
        return u, v
    h, w = shape
    su, sv = 0.5 * w, 0.5 * h
    x, y = (u - su) / su, (v - sv) / sv

    def basis(x, y):
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)

    A = basis(x[ok], y[ok])
    b = np.log(lit[ok])
    keep = np.ones(b.size, dtype=bool)
    for _ in range(3):
        coef = np.linalg.lstsq(A[keep], b[keep], rcond=None)[0]
        res = b - A @ coef
        keep = np.abs(res) <= max(3.0 * 1.4826 * _mad(res[keep]), 0.01)
    gx = (coef[1] + 2 * coef[3] * x + coef[4] * y) / su  # d ln(gain) / du, 1/px
    gy = (coef[2] + coef[4] * x + 2 * coef[5] * y) / sv
    du = moments[:, 0] * gx + moments[:, 1] * gy
    dv = moments[:, 1] * gx + moments[:, 2] * gy
    fix = ok & np.isfinite(du) & np.isfinite(dv)
    return np.where(fix, u - du, u), np.where(fix, v - dv, v)


_DISK5 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
_CROSS3 = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _blob_shapes(labels, stats, cand, grey, thr, polarity, weighted):
    """Perimeter, holes and (optionally) weighted centroid of candidate components.

    A loop over candidate blobs only (a few hundred), each on its bounding box.
    """
    n = cand.size
    per = np.zeros(n)
    outer = np.zeros(n)
    holes = np.zeros(n)
    wu = np.full(n, np.nan)
    wv = np.full(n, np.nan)
    moments = np.full((n, 3), np.nan)
    lit = np.full(n, np.nan)
    for k, lab in enumerate(cand):
        x, y, bw, bh = stats[lab, :4]
        crop = (labels[y : y + bh, x : x + bw] == lab).astype(np.uint8)
        pad = cv2.copyMakeBorder(crop, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        contours, hier = cv2.findContours(pad, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if not contours:
            continue
        top = [i for i in range(len(contours)) if hier[0, i, 3] < 0]
        big = max(top, key=lambda i: len(contours[i]))
        per[k] = cv2.arcLength(contours[big], True)
        outer[k] = cv2.contourArea(contours[big])
        holes[k] = sum(
            cv2.contourArea(contours[i]) for i in range(len(contours)) if hier[0, i, 3] >= 0
        )
        if weighted:
            c = _weighted_centroid(labels, grey, lab, x, y, bw, bh, polarity)
            if c is not None:
                wu[k], wv[k], moments[k], lit[k] = c
    if weighted:
        wu, wv = _gain_corrected(wu, wv, moments, lit, grey.shape)
    return per, outer, holes, wu, wv


def _robust_keep(values: np.ndarray, k: float, floor: float) -> np.ndarray:
    """Within ``max(k * 1.4826 * MAD, floor)`` of the median."""
    med = np.median(values)
    mad = 1.4826 * np.median(np.abs(values - med))
    return np.abs(values - med) <= max(k * mad, floor)


def _find_blobs(
    grey,
    *,
    dot_diameter,
    block,
    offset,
    polarity,
    method,
    centroid,
    min_circularity,
    area_factor,
    border,
    filter_noise=True,
    colour=None,
):
    """Binarise, label and measure; return (_Blobs, polarity, diameter, threshold image).

    With ``colour`` (RGB, the image ``grey`` is the luminance of), the polarity is
    found on the luminance and the dots are then binarised on the channel maximum
    (light dots) or minimum (dark dots): coloured reference dots then have the
    contrast of plain ones, and are not eroded where a bright strip raises the
    local mean.
    """
    if polarity == "auto":
        if block is not None:
            blk = block
        elif dot_diameter is not None:
            blk = round(5 * dot_diameter) | 1
        else:  # a coarse block, a fraction of the frame
            blk = (min(grey.shape) // 8) | 1
        polarity = _auto_polarity(grey, max(blk, 3), offset)
    if colour is not None:
        op = np.maximum if polarity == "light" else np.minimum
        grey = op(op(colour[..., 0], colour[..., 1]), colour[..., 2])
    if dot_diameter is None and block is None:
        dot_diameter = _estimate_diameter(grey, offset, polarity)
    if block is None:
        block = round(5.0 * dot_diameter) | 1
    block = _check_block(max(block, 3))
    mask, thr = _binarise(grey, block, offset, polarity, method, None)
    nlab, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    ids = np.arange(1, nlab)
    if dot_diameter is not None:
        expected = math.pi * dot_diameter**2 / 4
        pre = (area >= expected / (area_factor**2 * 2)) & (area <= expected * area_factor**2 * 2)
    else:
        pre = area >= 9
    x, y, bw, bh = (stats[1:, i] for i in range(4))
    h, w = grey.shape
    if border:
        pre &= (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
    fill = area / np.maximum(bw * bh, 1)
    pre &= fill > 0.2
    cand = ids[pre]
    per, outer, holes, wu, wv = _blob_shapes(
        labels, stats, cand, grey, thr, polarity, centroid == "weighted"
    )
    a = stats[cand, cv2.CC_STAT_AREA].astype(np.float64)
    filled = a + np.maximum(holes, 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        circ = np.where(per > 0, 4 * np.pi * np.maximum(outer, 0) / per**2, 0.0)
        hole_fraction = np.where(filled > 0, holes / filled, 0.0)
    u = cents[cand, 0].copy()
    v = cents[cand, 1].copy()
    if centroid == "weighted":
        ok = np.isfinite(wu)
        u[ok] = wu[ok]
        v[ok] = wv[ok]
    blobs = _Blobs(u, v, a, filled, circ, hole_fraction, stats[cand, :4].copy(), cand)
    if filter_noise and cand.size:
        keep = circ >= min_circularity
        if keep.sum() >= 3:
            la = np.log(filled)
            inner = _robust_keep(la[keep], 5.0, math.log(1.6))
            med = np.median(la[keep][inner])
            keep &= np.abs(la - med) <= min(
                math.log(area_factor), max(math.log(1.6), 5 * 1.4826 * _mad(la[keep][inner]))
            )
        blobs = _Blobs(*(f[keep] for f in blobs))
    if dot_diameter is None:
        dot_diameter = 2 * math.sqrt(np.median(blobs.filled) / math.pi) if blobs.u.size else 0.0
    return blobs, polarity, float(dot_diameter), thr


def _mad(x):
    return float(np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def find_blobs(
    image,
    *,
    dot_diameter: float | None = None,
    block: int | None = None,
    offset: float = 15.0,
    polarity: str = "auto",
    method: str = "fast",
    centroid: str = "binary",
    min_circularity: float = 0.7,
    area_factor: float = 3.0,
    border: bool = True,
    filter_noise: bool = True,
) -> xr.Dataset:
    """Find dot-like blobs: binarise, label, measure, reject noise.

    Parameters
    ----------
    image : array (h, w) or (h, w, 3)
        uint8 greyscale or RGB image (RGB: binarised on the channel maximum for
        light dots, minimum for dark dots).
    dot_diameter : float, optional
        Expected dot diameter, pixels; estimated from the image when None.
    block : int, optional
        Odd block of the Gaussian local mean; default ``5 * dot_diameter`` (paper: 4-6x).
    offset : float
        Threshold offset, grey levels (paper: 10-20).
    polarity : {"auto", "dark", "light"}
        Dark dots on a light membrane, light dots on a dark one, or guessed.
    method : {"fast", "opencv"}
        Local mean on a coarse grid (default) or ``cv2.adaptiveThreshold``.
    centroid : {"binary", "weighted"}
        Centroid of the binary blob (the paper), or grey-level centroid weighted
        by the excess over the local membrane level, over the dot's extent at a
        quarter of its own contrast (see ``_weighted_centroid``).
    min_circularity : float
        Blobs less circular than this are noise (0.7 also drops dots seen at more
        than ~65 degrees obliquity, which centroid poorly and number unreliably at
        a curved surface's silhouette).
    area_factor : float
        Blobs whose filled area is more than this factor from the robust median
        are noise (the window shrinks to 5 robust sigmas when the areas agree).
    border : bool
        Drop blobs touching the image border (their centroids are cut).
    filter_noise : bool
        Apply the size and shape rejection (False: every candidate blob).

    Returns
    -------
    xarray.Dataset
        Over ``target``: ``u``, ``v`` (pixel), ``area`` (pixel2, blob pixel count),
        ``circularity`` (1), ``ring`` (bool, the blob has a hole: a ring marker).
        Attributes ``polarity``, ``dot_diameter`` (pixel), ``block``.

    Notes
    -----
    Paper, Fig. 4 and first half of Fig. 6; see the module docstring for the fast
    local mean.
    """
    grey, colour = _as_grey("image", image)
    _check_options(polarity, method, centroid)
    blobs, pol, d, _ = _find_blobs(
        grey,
        dot_diameter=dot_diameter,
        block=block,
        offset=offset,
        polarity=polarity,
        method=method,
        centroid=centroid,
        min_circularity=min_circularity,
        area_factor=area_factor,
        border=border,
        filter_noise=filter_noise,
        colour=colour,
    )
    ds = xr.Dataset(
        {
            "u": ("target", blobs.u),
            "v": ("target", blobs.v),
            "area": ("target", blobs.area),
            "circularity": ("target", blobs.circularity),
            "ring": ("target", blobs.hole_fraction > _RING_HOLE),
        },
        coords={"target": np.arange(blobs.u.size)},
        attrs={"polarity": pol, "dot_diameter": d},
    )
    return vocabulary.annotate(ds)


_RING_HOLE = 0.03  # hole / filled area above which a blob is a ring marker


def _check_options(polarity, method, centroid):
    check_choice("polarity", polarity, POLARITIES)
    check_choice("method", method, _METHODS)
    check_choice("centroid", centroid, _CENTROIDS)
