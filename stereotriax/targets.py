"""Dot targets: find, filter and number them (paper: stereo-matching and Figs. 4 and 6).

The measurement chain starts here. :class:`TargetGrid` describes the dot pattern on the
membrane (square or staggered, reference row and column colours or ring markers) and
:meth:`TargetGrid.detect` turns one image into a Dataset of numbered targets: the same
``(row, col)`` in two cameras of a pair *is* the stereo match (paper, Fig. 2-3).

Steps
-----
1. **Binarisation** (paper, Fig. 4b): adaptive Gaussian thresholding, block 4-6 times
   the dot diameter, offset 10-20 grey levels. OpenCV's ``adaptiveThreshold`` with a
   Gaussian of a 251 px block costs about a second on an 18 MP frame; the local mean
   is a smooth field (sigma = 38 px for that block), so :func:`adaptive_threshold`
   computes it on an image downsampled by area averaging (factor ``sigma // 3``),
   blurs it there with the matching sigma, and interpolates the threshold back
   bicubically in 1/16 grey-level fixed point: the same binary image to within a
   few edge pixels per frame, the same blobs, centroids equal to ~0.02 px. Colour
   images are binarised on the channel maximum (light dots) or minimum (dark dots).
2. **Blobs** (:func:`find_blobs`): ``cv2.connectedComponentsWithStats`` gives area,
   bounding box and binary centroid; perimeter (``cv2.arcLength``), holes (ring
   markers) and the grey-level weighted centroid are computed on the few hundred
   candidate blobs only. Noise is rejected automatically by size (robust statistics
   of the log filled-area distribution) and shape (circularity ``4 pi A / P**2``).
3. **Colour references**: each blob's mean colour is divided channel by channel by
   the colour of the membrane around it (a local von Kries white balance, so casts
   and white balance cancel); its log-chromaticity direction is compared with the
   reference colours'. Reference blobs are grouped into chains; the chain nearest
   the image centre is this face's (a view may show other faces' reference columns
   at its edges), and the reference intersection is the reference blob closest to
   both the fitted reference-row and reference-column curves.
4. **Numbering**: region growing on the lattice. From the origin and its first ring
   of neighbours (lattice vectors confirmed by a repeat, so a spurious blob next to
   the origin cannot become one), every unlabelled blob near the labelled set gets
   fractional lattice coordinates from a weighted local quadratic fit of its
   labelled neighbours (``(lattice x, row) -> (u, v)``, ridge-regularised towards
   affine) and is accepted when they are within ``tolerance`` of a free site next to
   a labelled one, with an area close to its neighbours'. The fit is local, so
   perspective, the cylinder's foreshortening and refraction are absorbed. Gaps
   (hidden strips, the drainage tube) are crossed by jumps of up to ``max_gap``
   sites, one at a time, only over sites with no blob on them. Every label is then
   checked by leave-one-out prediction from its neighbours (a blob more than 0.12
   lattice steps off its site, or with no labelled neighbour, is rejected and the
   growth resumed): spurious blobs are those that never fit a site.

Labels
------
``row`` counts from the reference row, positive *upward* in the image (decreasing
``v``, increasing world ``y``); ``col`` counts from the reference column, positive to
the right (increasing ``u``), as :mod:`stereotriax.synthetic.specimen` numbers the
faces. In a ``"staggered"`` grid ``col`` is the integer index within the row and rows
of odd index (``row % 2 == 1``, also for negative rows) sit half a column further to
the right: lattice abscissa ``col + 0.5 * (row % 2)``.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from stereotriax import vocabulary
from stereotriax._validation import check_choice
from stereotriax.errors import ConfigurationError, DetectionError
from stereotriax.vocabulary import STATUS, TARGET_KINDS

__all__ = [
    "LAYOUTS",
    "NAMED_COLOURS",
    "POLARITIES",
    "TargetGrid",
    "adaptive_threshold",
    "find_blobs",
    "opencv_gaussian_sigma",
]

log = logging.getLogger(__name__)

LAYOUTS = ("square", "staggered")
POLARITIES = ("auto", "dark", "light")
_CENTROIDS = ("binary", "weighted")
_METHODS = ("fast", "opencv")

#: Named reference colours (RGB in [0, 1]).
NAMED_COLOURS = {
    "red": (0.85, 0.12, 0.10),
    "green": (0.10, 0.75, 0.20),
    "blue": (0.10, 0.20, 0.85),
    "yellow": (0.85, 0.80, 0.10),
    "cyan": (0.10, 0.75, 0.80),
    "magenta": (0.80, 0.10, 0.75),
    "orange": (0.90, 0.50, 0.10),
}

_NO_LABEL = np.iinfo(np.int64).min
#: leave-one-out lattice residual (lattice units) above which a label is rejected
_FINAL_TOL = 0.12


# --- binarisation ---------------------------------------------------------------------


def opencv_gaussian_sigma(block: int) -> float:
    """The Gaussian sigma OpenCV uses for a kernel of ``block`` pixels (sigma <= 0).

    ``0.3 * ((block - 1) * 0.5 - 1) + 0.8``, as in ``cv::getGaussianKernel``, which is
    what ``cv2.adaptiveThreshold(..., ADAPTIVE_THRESH_GAUSSIAN_C, ...)`` blurs with.
    """
    return 0.3 * ((block - 1) * 0.5 - 1) + 0.8


def _check_block(block) -> int:
    block = int(block)
    if block < 3 or block % 2 == 0:
        raise ValueError(f"block must be an odd integer >= 3 (pixels); got {block}")
    return block


def _as_grey(name: str, image) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate ``image``; return (grey uint8 (h, w), colour RGB (h, w, 3) or None)."""
    if not isinstance(image, np.ndarray):
        image = np.asarray(image)
    if image.dtype == np.bool_ or not (
        np.issubdtype(image.dtype, np.integer) or np.issubdtype(image.dtype, np.floating)
    ):
        raise TypeError(f"{name} must be a numeric image array; got dtype {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(
            f"{name} must be greyscale (h, w) or RGB(A) (h, w, 3|4); got shape {image.shape}"
        )
    if min(image.shape[:2]) < 8:
        raise ValueError(f"{name} is too small ({image.shape[:2]}); need at least 8x8 pixels")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating):
            finite = np.isfinite(image)
            if not finite.all():
                raise ValueError(f"{name} contains NaN or inf; replace them first")
            hi = float(image.max()) if image.size else 0.0
            scale = 255.0 if hi <= 1.0 else 1.0
            if hi > 255.0 * (1.0 if scale == 1.0 else 1 / 255):
                raise ValueError(
                    f"float {name} must hold values in [0, 1] or [0, 255]; max is {hi:g}"
                )
            image = np.clip(np.rint(image * scale), 0, 255).astype(np.uint8)
        elif image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise TypeError(
                f"{name} must be uint8, uint16 or float; got {image.dtype} "
                "(convert with image.astype(np.uint8))"
            )
    if image.ndim == 3:
        colour = np.ascontiguousarray(image[..., :3])
        grey = cv2.cvtColor(colour, cv2.COLOR_RGB2GRAY)
        return grey, colour
    return np.ascontiguousarray(image), None


def _local_mean_fast(grey: np.ndarray, block: int, scale: int | None) -> np.ndarray:
    """OpenCV's Gaussian local mean at reduced resolution, float32 ``(hs, ws)``.

    Returns the mean at the downsampled grid and the factor used. Area averaging
    over ``s x s`` pixels adds a variance ``(s**2 - 1) / 12``; the blur in the small
    image makes up the rest of ``sigma**2``.
    """
    sigma = opencv_gaussian_sigma(block)
    h, w = grey.shape
    s = max(1, int(sigma // 3)) if scale is None else int(scale)
    s = max(1, min(s, h // 4, w // 4))
    small = (
        grey
        if s == 1
        else cv2.resize(
            grey, (max(1, round(w / s)), max(1, round(h / s))), interpolation=cv2.INTER_AREA
        )
    )
    sig_small = math.sqrt(max(sigma**2 - (s**2 - 1) / 12.0, 0.25)) / s
    ks = 2 * math.ceil(3.3 * sig_small) + 1
    mean = cv2.GaussianBlur(
        small.astype(np.float32), (ks, ks), sig_small, borderType=cv2.BORDER_REPLICATE
    )
    return mean, small, s


def adaptive_threshold(
    image,
    block: int,
    offset: float = 15.0,
    *,
    polarity: str = "dark",
    method: str = "fast",
    scale: int | None = None,
) -> np.ndarray:
    """Binarise with a Gaussian-weighted local mean, as OpenCV's adaptive threshold.

    Parameters
    ----------
    image : array (h, w) or (h, w, 3)
        uint8 (or uint16 / float in [0, 1]) image; colour is converted to luminance.
    block : int
        Odd block size of the Gaussian local mean, pixels (paper: 4-6 dot diameters).
    offset : float
        Threshold offset ``C`` in grey levels (paper: 10-20).
    polarity : {"dark", "light"}
        ``"dark"``: foreground where ``I <= mean - C`` (``THRESH_BINARY_INV``);
        ``"light"``: foreground where ``I > mean + C`` (``THRESH_BINARY`` with ``-C``).
    method : {"fast", "opencv"}
        ``"fast"`` computes the local mean on an image downsampled by ``scale``
        (default ``sigma // 3``) and interpolates it back; ``"opencv"`` calls
        ``cv2.adaptiveThreshold`` (the reference, ~1 s on 18 MP for a 251 px block).
    scale : int, optional
        Downsampling factor of the ``"fast"`` method.

    Returns
    -------
    numpy.ndarray
        uint8 (h, w), 255 on the foreground (targets), 0 elsewhere.

    Notes
    -----
    OpenCV rounds the mean to an integer and thresholds integers:
    ``I - round(mean) <= -floor(C)`` (dark) or ``> floor(C)`` (light). The fast path
    evaluates the same test in 1/16 grey-level fixed point
    (``16 I < 16 mean - 16 C + 8`` or ``16 I > 16 mean + 16 C + 8``) with the
    threshold interpolated bicubically (uint16) from the coarse grid, so the binary
    images differ only in the few pixels whose value is within the interpolated
    mean's error (~0.1 grey level) of the threshold.
    """
    grey, _ = _as_grey("image", image)
    block = _check_block(block)
    check_choice("polarity", polarity, ("dark", "light"))
    check_choice("method", method, _METHODS)
    return _binarise(grey, block, float(offset), polarity, method, scale)[0]


def _binarise(grey, block, offset, polarity, method, scale):
    """Binary foreground (uint8 0/255) and the threshold image (uint8, or None)."""
    if method == "opencv":
        if polarity == "dark":
            mask = cv2.adaptiveThreshold(
                grey, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY_INV, block, offset
            )
        else:
            mask = cv2.adaptiveThreshold(
                grey, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY, block, -offset
            )
        return mask, None
    mean, _, _ = _local_mean_fast(grey, block, scale)
    h, w = grey.shape
    c = math.floor(offset)
    # fixed point, 1/16 grey level: OpenCV's integer test on round(mean),
    # I - round(mean) > c (light) or <= -c (dark), is (ties aside)
    # 16 I > 16 mean + 16 c + 8, or 16 I < 16 mean - 16 c + 8
    if polarity == "dark":
        t16 = mean * 16.0 - (16 * c - 8)
        cmp = cv2.CMP_LT
    else:
        t16 = mean * 16.0 + (16 * c + 8)
        cmp = cv2.CMP_GT
    t16 = np.clip(np.rint(t16), 0, 65535).astype(np.uint16)
    big = cv2.resize(t16, (w, h), interpolation=cv2.INTER_CUBIC)  # smooth field: cubic
    g16 = cv2.multiply(grey, 16, dtype=cv2.CV_16U)
    mask = cv2.compare(g16, big, cmp)
    return mask, big


def _auto_polarity(grey: np.ndarray, block: int, offset: float) -> str:
    """Guess whether targets are darker or lighter than their surroundings.

    On the coarse grid of the local mean, compare the extreme tails (0.2 % each) of
    the deviation from the local mean: the targets make the stronger one (dense
    light dots pull the mean up, so the background only dips moderately below it).
    """
    mean, small, _ = _local_mean_fast(grey, block, None)
    d = small.astype(np.float32) - mean
    lo, hi = np.percentile(d, [0.2, 99.8])
    return "light" if hi > -lo else "dark"


def _estimate_diameter(grey: np.ndarray, offset: float, polarity: str) -> float:
    """Rough dot diameter (px) from a coarse pass with a large block."""
    h, w = grey.shape
    s = max(1, math.ceil(max(h, w) / 1200))
    small = cv2.resize(grey, (round(w / s), round(h / s)), interpolation=cv2.INTER_AREA)
    block = (min(small.shape) // 8) | 1
    pol = polarity if polarity != "auto" else _auto_polarity(grey, max(3, block * s | 1), offset)
    mask, _ = _binarise(small, max(block, 3), offset, pol, "fast", None)
    _n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    bw = stats[1:, cv2.CC_STAT_WIDTH]
    bh = stats[1:, cv2.CC_STAT_HEIGHT]
    fill = area / np.maximum(bw * bh, 1)
    keep = (area >= 12) & (fill > 0.5) & (np.maximum(bw, bh) < 3 * np.minimum(bw, bh) + 2)
    if keep.sum() < 3:
        raise DetectionError(
            "could not estimate the dot diameter: no dot-like blob found in a coarse pass; "
            "pass dot_diameter=... (pixels) to TargetGrid"
        )
    a = np.sort(area[keep])
    # area-weighted median: robust to many small specks
    cw = np.cumsum(a)
    med = a[np.searchsorted(cw, 0.5 * cw[-1])]
    return 2.0 * math.sqrt(med / math.pi) * s


# --- blobs ----------------------------------------------------------------------------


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
    return cx, cy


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
                wu[k], wv[k] = c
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


# --- colour ---------------------------------------------------------------------------


def _rgb01(name: str, value) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, str):
        if value not in NAMED_COLOURS:
            raise ValueError(
                f"{name} must be an RGB triple or one of {sorted(NAMED_COLOURS)}; got {value!r}"
            )
        return np.array(NAMED_COLOURS[value])
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all() or arr.min() < 0:
        raise ValueError(f"{name} must be an RGB triple (0-1 or 0-255); got {value!r}")
    return arr / 255.0 if arr.max() > 1.0 else arr


def _chroma(ratio: np.ndarray) -> np.ndarray:
    """Zero-sum log-chromaticity of channel ratios (..., 3) -> (..., 3)."""
    lr = np.log(np.clip(ratio, 1e-3, None))
    return lr - lr.mean(axis=-1, keepdims=True)


def _blob_colours(colour: np.ndarray, blobs: _Blobs, diameter: float) -> np.ndarray:
    """Per blob, mean colour ratio blob / surrounding membrane, (n, 3).

    The surround is an annulus between 0.75 and 1.25 diameters from the centre,
    which on any plausible grid is membrane; its median is the local neutral.
    """
    h, w = colour.shape[:2]
    n = blobs.u.size
    out = np.full((n, 3), np.nan)
    r_out = 1.25 * diameter
    for k in range(n):
        _x0, _y0, _bw, _bh = blobs.bbox[k]
        cx, cy = blobs.u[k], blobs.v[k]
        xa, xb = max(0, int(cx - r_out)), min(w, int(cx + r_out) + 2)
        ya, yb = max(0, int(cy - r_out)), min(h, int(cy + r_out) + 2)
        st = max(1, int(diameter // 16))  # ~16 samples per diameter suffice
        patch = colour[ya:yb:st, xa:xb:st].reshape(-1, 3).astype(np.float64)
        yy, xx = np.mgrid[ya:yb:st, xa:xb:st]
        rr = np.hypot(xx - cx, yy - cy).ravel()
        r_dot = 0.5 * math.sqrt(blobs.filled[k] / math.pi) * 2
        core = rr <= 0.6 * r_dot
        ring = (rr >= 0.75 * diameter) & (rr <= r_out)
        if core.sum() == 0 or ring.sum() == 0:
            continue
        dot = patch[core].mean(axis=0) + 1.0
        bg = np.median(patch[ring], axis=0) + 1.0
        out[k] = dot / bg
    return out


def _classify_colours(ratios, row_ref, col_ref, origin_ref, polarity, membrane):
    """Kinds (int8) from colour ratios, by log-chromaticity direction."""
    n = ratios.shape[0]
    kinds = np.full(n, TARGET_KINDS.plain, dtype=np.int8)
    ok = np.isfinite(ratios).all(axis=1)
    if not ok.any():
        return kinds
    ch = _chroma(ratios[ok])
    sat = np.linalg.norm(ch, axis=1)
    med = np.median(sat)
    thr = max(med + 6 * 1.4826 * _mad(sat), 0.15)
    refs = []
    names = []
    for kind, ref in (
        (TARGET_KINDS.row_reference, row_ref),
        (TARGET_KINDS.column_reference, col_ref),
        (TARGET_KINDS.origin, origin_ref),
    ):
        if ref is None:
            continue
        # the expected ratio of that dot to the membrane, if the membrane is neutral
        refs.append(_chroma((ref + 1 / 255) / (membrane + 1 / 255)))
        names.append(kind)
    if not refs:
        return kinds
    refs = np.array(refs)
    refs /= np.linalg.norm(refs, axis=1, keepdims=True)
    cosines = (ch / np.maximum(sat[:, None], 1e-12)) @ refs.T
    best = np.argmax(cosines, axis=1)
    coloured = (sat > thr) & (cosines[np.arange(ch.shape[0]), best] > 0.8)
    sub = np.full(ch.shape[0], TARGET_KINDS.plain, dtype=np.int8)
    sub[coloured] = np.array(names, dtype=np.int8)[best[coloured]]
    kinds[ok] = sub
    return kinds


def _fit_curve(a: np.ndarray, b: np.ndarray, deg: int):
    """Robust polynomial b(a) (two passes, 3-sigma rejection); returns coefficients."""
    deg = min(deg, max(a.size - 2, 0))
    if a.size < 2:
        return None
    c = np.polyfit(a, b, deg)
    for _ in range(2):
        r = b - np.polyval(c, a)
        s = max(1.4826 * _mad(r), 1e-6)
        keep = np.abs(r) <= 3 * s + 1.0
        if keep.sum() < deg + 2:
            break
        c = np.polyfit(a[keep], b[keep], deg)
    return c


def _nearest_chain(P, idx, radius, centre, axis):
    """The chain (connected within ``radius``) of points ``idx`` nearest ``centre``.

    ``axis`` 0 measures the distance along u (columns), 1 along v (rows).
    """
    if idx.size <= 1:
        return idx
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(P[idx]).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(idx.size, idx.size))
    n, lab = connected_components(g, directed=False)
    if n == 1:
        return idx
    sizes = np.bincount(lab, minlength=n)
    dist = np.array([np.median(np.abs(P[idx[lab == k], axis] - centre[axis])) for k in range(n)])
    dist[sizes < 2] = np.inf  # isolated misclassified blobs are not a chain
    return idx[lab == int(np.argmin(dist))]


# --- numbering ------------------------------------------------------------------------


def _lattice_xy(rows, cols, staggered: bool) -> np.ndarray:
    """Lattice coordinates (x = col [+ 0.5 on odd rows], y = row), (n, 2)."""
    x = cols.astype(np.float64)
    if staggered:
        x = x + 0.5 * (rows % 2)
    return np.stack([x, rows.astype(np.float64)], axis=-1)


def _nearest_site(q: np.ndarray, staggered: bool):
    """Nearest lattice site to fractional lattice coordinates (m, 2)."""
    r = np.rint(q[:, 1]).astype(np.int64)
    shift = 0.5 * (r % 2) if staggered else 0.0
    c = np.rint(q[:, 0] - shift).astype(np.int64)
    site = _lattice_xy(r, c, staggered)
    return r, c, np.linalg.norm(q - site, axis=1)


def _local_fit(P_lab, Q_lab, P_query, idx, dist, scale, *, sites=None, ridge=1e-2, newton=6):
    """Local weighted quadratic fits (lattice -> pixel) of neighbour sets, inverted.

    Parameters
    ----------
    P_lab, Q_lab : (L, 2)
        Pixel positions and lattice coordinates of the labelled points.
    P_query : (m, 2)
        Pixels whose fractional lattice coordinates are wanted.
    idx, dist : (m, k)
        Neighbour indices into the labelled set (``L`` for none) and distances.
    scale : (m,)
        Distance scale of the weights (local lattice step, pixels).

    sites : (m, 2), optional
        Lattice coordinates at which to also evaluate the fitted pixel position.

    Returns
    -------
    (m, 2)
        Fractional lattice coordinates; NaN where the neighbours are degenerate.
        With ``sites``, a second (m, 2) array: the fitted pixels at those sites.

    Notes
    -----
    ``p = a + M dq + N z(dq)``, ``dq = q - q_ref`` (the nearest neighbour's site),
    ``z = (dqx^2, dqx dqy, dqy^2)``; weights ``1 / (1 + (d/scale)^2)``. A ridge on
    ``N`` makes the fit fall back to affine where the neighbours do not span three
    sites along an axis, so extrapolating one step past the frontier follows the
    foreshortening of a curved surface. Inverted by Newton's method from the affine
    solution.
    """
    m, _k = idx.shape
    valid = idx < P_lab.shape[0]
    safe = np.where(valid, idx, 0)
    qref = Q_lab[safe[:, 0]]  # (m, 2)
    dq = Q_lab[safe] - qref[:, None, :]  # (m, k, 2)
    P = P_lab[safe]
    w = np.where(valid, 1.0 / (1.0 + (np.where(valid, dist, 0) / scale[:, None]) ** 2), 0.0)
    x, y = dq[..., 0], dq[..., 1]
    X = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=2)  # (m, k, 6)
    XtW = X.transpose(0, 2, 1) * w[:, None, :]
    A = XtW @ X  # (m, 6, 6)
    B = XtW @ P  # (m, 6, 2)
    wsum = w.sum(axis=1)
    reg = np.zeros((6, 6))
    reg[3:, 3:] = np.eye(3)
    A = A + ridge * wsum[:, None, None] * reg
    # the affine part must be determined: three non-collinear sites
    A3 = A[:, :3, :3]
    good = (valid.sum(axis=1) >= 3) & (np.abs(np.linalg.det(A3)) > 1e-6 * wsum**3)
    out = np.full((m, 2), np.nan)
    fwd = np.full((m, 2), np.nan)
    if not good.any():
        return out if sites is None else (out, fwd)
    coef = np.linalg.solve(A[good], B[good])  # (g, 6, 2)
    if sites is not None:
        ds_ = sites[good] - qref[good]
        zs = np.stack([ds_[:, 0] ** 2, ds_[:, 0] * ds_[:, 1], ds_[:, 1] ** 2], axis=1)
        Xs = np.concatenate([np.ones((ds_.shape[0], 1)), ds_, zs], axis=1)  # (g, 6)
        fwd[good] = np.einsum("gi,gij->gj", Xs, coef)
    a0 = coef[:, 0, :]
    M = coef[:, 1:3, :].transpose(0, 2, 1)  # (g, 2, 2)
    N = coef[:, 3:, :].transpose(0, 2, 1)  # (g, 2, 3)
    ok = np.abs(np.linalg.det(M)) > 1e-9
    rhs = P_query[good] - a0
    q = np.zeros((good.sum(), 2))
    q[ok] = np.linalg.solve(M[ok], rhs[ok][..., None])[..., 0]
    for _ in range(newton):
        qx, qy = q[:, 0], q[:, 1]
        z = np.stack([qx * qx, qx * qy, qy * qy], axis=1)
        F = (M @ q[..., None])[..., 0] + (N @ z[..., None])[..., 0] - rhs
        dz = np.zeros((q.shape[0], 3, 2))
        dz[:, 0, 0] = 2 * qx
        dz[:, 1, 0] = qy
        dz[:, 1, 1] = qx
        dz[:, 2, 1] = 2 * qy
        J = M + N @ dz
        okj = ok & (np.abs(np.linalg.det(J)) > 1e-9)
        q[okj] -= np.linalg.solve(J[okj], F[okj][..., None])[..., 0]
    q[~ok] = np.nan
    out[good] = q + qref[good]
    return out if sites is None else (out, fwd)


def _gap_is_empty(Pl, Ql, P, free, cand, q, idx, dist, step_l, staggered):
    """For jump candidates: no free blob sits on a site between them and the labels."""
    ok = np.isfinite(q).all(axis=1)
    out = ok.copy()
    if not ok.any():
        return out
    r, c, _ = _nearest_site(np.where(ok[:, None], q, 0.0), staggered)
    s1 = _lattice_xy(r, c, staggered)
    s0 = Ql[idx[:, 0]]
    delta = s1 - s0
    n = np.maximum(np.rint(np.abs(delta).max(axis=1) * (2 if staggered else 1)), 1)
    free_tree = cKDTree(P[free]) if free.any() else None
    if free_tree is None:
        return out
    nmax = int(n[ok].max())
    for kstep in range(1, nmax):
        frac = kstep / n
        mid = s0 + frac[:, None] * delta
        r2, c2, e2 = _nearest_site(mid, staggered)
        site = _lattice_xy(r2, c2, staggered)
        active = ok & (kstep < n) & (e2 < 0.26)
        if not active.any():
            continue
        _, pix = _local_fit(Pl, Ql, P[cand], idx, dist, step_l[idx[:, 0]], sites=site)
        dd, _ = free_tree.query(np.where(np.isfinite(pix), pix, 1e12), k=1)
        blocked = active & (dd < 0.35 * step_l[idx[:, 0]])
        out &= ~blocked
    return out


def _grow(
    P: np.ndarray,
    seeds: dict[int, tuple[int, int]],
    *,
    staggered: bool,
    tolerance: float,
    max_gap: int,
    area: np.ndarray | None = None,
    area_jump: float = 2.0,
    excluded: np.ndarray | None = None,
    k: int = 12,
    max_iter: int = 10000,
):
    """Region-growing lattice labelling. Returns rows, cols (int64, _NO_LABEL), residual.

    ``seeds`` maps point indices (into ``P`` (n, 2)) to (row, col). A candidate is
    accepted when its fractional lattice coordinates are within ``tolerance`` of a
    free site next to a labelled one (or, one at a time, up to ``max_gap`` empty
    sites further: a jump) and, given ``area`` (n,), its
    area is within a factor ``area_jump`` of its labelled neighbours' median (dot
    size changes slowly over the surface; spurious blobs rarely match it). See the
    module docstring.
    """
    n = P.shape[0]
    rows = np.full(n, _NO_LABEL, dtype=np.int64)
    cols = np.full(n, _NO_LABEL, dtype=np.int64)
    resid = np.full(n, np.inf)
    for i, (r, c) in seeds.items():
        rows[i], cols[i], resid[i] = r, c, 0.0
    fixed = np.zeros(n, dtype=bool)
    fixed[list(seeds)] = True
    site_owner: dict[tuple[int, int], int] = {(r, c): i for i, (r, c) in seeds.items()}
    reach_steps = 1.6
    for _ in range(max_iter):
        lab = np.flatnonzero(rows != _NO_LABEL)
        free = rows == _NO_LABEL
        if excluded is not None:
            free &= ~excluded
        unl = np.flatnonzero(free)
        if unl.size == 0:
            break
        Ql = _lattice_xy(rows[lab], cols[lab], staggered)
        Pl = P[lab]
        tree = cKDTree(Pl)
        # local step: distance from each labelled point to its nearest labelled neighbour
        # and the reach scale: distance to its 3rd nearest (a step in both lattice
        # directions, also where foreshortening squeezes one of them)
        if lab.size >= 2:
            kq = min(4, lab.size)
            dd, _ = tree.query(Pl, k=kq)
            step_l = dd[:, 1]
            reach_l = dd[:, kq - 1]
        else:
            step_l = reach_l = np.full(1, np.inf)
        d1, i1 = tree.query(P[unl], k=1)
        ratio = d1 / reach_l[i1]
        cand = unl[ratio <= reach_steps]
        if cand.size == 0:
            if reach_steps < max_gap + 1.6 and np.isfinite(ratio).any():
                reach_steps = max_gap + 1.6
                continue
            break
        kk = min(k, lab.size)
        dist, idx = tree.query(P[cand], k=kk)
        if kk == 1:
            dist, idx = dist[:, None], idx[:, None]
        q = _local_fit(Pl, Ql, P[cand], idx, dist, step_l[idx[:, 0]])
        fin = np.isfinite(q).all(axis=1)
        if area is not None:
            nb = np.where(idx[:, : min(3, kk)] < lab.size, idx[:, : min(3, kk)], 0)
            ref_area = np.median(area[lab][nb], axis=1)
            fin &= np.abs(np.log(area[cand] / ref_area)) <= math.log(area_jump)
        jumping = reach_steps > 1.6
        tol = tolerance
        if jumping and fin.any():
            # a jump may only cross empty sites: a blob on an intermediate site is a
            # dot that failed to fit, and jumping over it would miscount
            fin &= _gap_is_empty(Pl, Ql, P, free, cand, q, idx, dist, step_l, staggered)
        accepted = 0
        if fin.any():
            # normal growth: the site must neighbour a labelled site (lattice distance
            # <= 1.5); a jump may reach max_gap sites further
            r_all, c_all, _ = _nearest_site(np.where(fin[:, None], q, 0.0), staggered)
            s1 = _lattice_xy(r_all, c_all, staggered)
            valid_nb = idx < lab.size
            sl = Ql[np.where(valid_nb, idx, 0)]
            lat = np.where(valid_nb, np.linalg.norm(sl - s1[:, None, :], axis=2), np.inf)
            near = lat.min(axis=1)
            fin &= near <= (max_gap + 1.5 if jumping else 1.5)
        if fin.any():
            cf = cand[fin]
            r, c, e = _nearest_site(q[fin], staggered)
            # gap crossing: accept only one lattice-consistent jump at a time (best first)
            order = np.argsort(e)
            for j in order:
                if e[j] > tol:
                    break
                site = (int(r[j]), int(c[j]))
                i = int(cf[j])
                owner = site_owner.get(site)
                if owner is not None:
                    if fixed[owner] or resid[owner] <= e[j] * 2:
                        continue
                    rows[owner] = cols[owner] = _NO_LABEL
                    resid[owner] = np.inf
                rows[i], cols[i], resid[i] = site[0], site[1], e[j]
                site_owner[site] = i
                accepted += 1
                if jumping:
                    break
        if accepted:
            reach_steps = 1.6
        elif reach_steps < max_gap + 1.6:
            reach_steps = max_gap + 1.6
        else:
            break
    return rows, cols, resid


def _loo_residual(P, rows, cols, staggered, k=12):
    """Leave-one-out residual of every labelled point, (n,) (inf unlabelled).

    Each labelled point's own site is mapped to pixels by the local fit of its ``k``
    nearest labelled neighbours (itself excluded); the residual is the pixel
    distance to the blob divided by the local lattice step (the smaller of its own
    and its neighbours' nearest-neighbour distances; isotropic, so a blob pulled
    off its site along the longer lattice step counts
    as much as along the shorter one).
    """
    n = P.shape[0]
    out = np.full(n, np.inf)
    lab = np.flatnonzero(rows != _NO_LABEL)
    if lab.size < 4:
        return out
    Ql = _lattice_xy(rows[lab], cols[lab], staggered)
    tree = cKDTree(P[lab])
    kk = min(k + 1, lab.size)
    dist, idx = tree.query(P[lab], k=kk)
    dist, idx = dist[:, 1:], idx[:, 1:]
    _, pred = _local_fit(P[lab], Ql, P[lab], idx, dist, dist[:, 0], sites=Ql)
    own = dist[:, 0]
    scale = np.minimum(own, np.median(own[idx[:, : min(4, idx.shape[1])]], axis=1))
    out[lab] = np.linalg.norm(pred - P[lab], axis=1) / scale
    out[lab[~np.isfinite(out[lab])]] = np.inf
    return out


def _seed_from_basis(P, i0, A, B, staggered, tolerance):
    """Origin and its first ring of neighbours labelled with the basis (A, B)."""
    M = np.stack([A, B], axis=1)  # p - p0 = M q
    q = np.linalg.solve(M, (P - P[i0]).T).T
    r, c, e = _nearest_site(q, staggered)
    near = (np.abs(q[:, 0]) <= 1.6) & (np.abs(q[:, 1]) <= 1.6) & (e <= tolerance)
    seeds = {int(i0): (0, 0)}
    taken = {(0, 0)}
    for i in np.flatnonzero(near)[np.argsort(e[near])]:
        s = (int(r[i]), int(c[i]))
        if s in taken:
            continue
        seeds[int(i)] = s
        taken.add(s)
    return seeds


def _basis_at(P, i0, hint_a, hint_b, staggered):
    """Lattice vectors (A: next column, B: next row) at point i0 from its neighbours.

    ``hint_a``/``hint_b`` are unit directions in the image (u, v) the vectors should
    roughly follow. A neighbour vector ``w`` counts only if the lattice confirms it
    (a blob at ``p0 - w`` or ``p0 + 2 w``), so a spurious blob next to the origin
    cannot become a lattice vector. For a staggered grid B is the mean of the two
    next-row neighbours (at ``+-A/2 + B``).
    """
    tree = cKDTree(P)
    k = min(17, P.shape[0])
    d, idx = tree.query(P[i0], k=k)
    d, idx = d[1:], idx[1:]
    if d.size < 2:
        raise DetectionError("too few dots around the reference intersection to number the grid")
    vec = P[idx] - P[i0]
    norm = np.linalg.norm(vec, axis=1)
    dirs = vec / norm[:, None]

    def confirmed(w):
        dd, _ = tree.query(np.stack([P[i0] - w, P[i0] + 2 * w]), k=1)
        return bool((dd <= 0.2 * np.linalg.norm(w)).any())

    conf = np.array([confirmed(w) for w in vec])
    if not conf.any():
        raise DetectionError(
            "no regular lattice around the reference intersection (no neighbour "
            "repeats); check the origin seed and that the dots form a grid"
        )
    dmin = norm[conf].min()
    near = conf & (norm <= 2.2 * dmin)

    def pick(hint, max_angle, exclude=None):
        c = dirs @ hint
        ok = near & (c >= math.cos(math.radians(max_angle)))
        if exclude is not None:
            ok &= np.abs(dirs @ exclude) < math.cos(math.radians(30))
        if not ok.any():
            return None
        # the shortest confirmed vector within the cone, ties by alignment
        j = np.flatnonzero(ok)
        return vec[j[np.argmin(norm[j] * (2.0 - c[j]))]]

    A = pick(hint_a, 35)
    if A is None:
        raise DetectionError(
            "no neighbour of the reference intersection along the column direction "
            f"{tuple(np.round(hint_a, 2))}; check the seed directions"
        )
    if not staggered:
        Bv = pick(hint_b, 40, exclude=A / np.linalg.norm(A))
        if Bv is None:
            raise DetectionError(
                "no neighbour of the reference intersection along the row direction"
            )
        return A, Bv
    best, Bv = -np.inf, None
    cand = np.flatnonzero(norm <= 2.2 * dmin)
    for i in cand:
        for j in cand:
            if i == j or np.linalg.norm(vec[i] - vec[j] - A) > 0.2 * np.linalg.norm(A):
                continue
            mid = 0.5 * (vec[i] + vec[j])
            s = mid @ hint_b / (np.linalg.norm(mid) + 1e-12)
            if s > best:
                best, Bv = s, mid
    if Bv is None or best < math.cos(math.radians(40)):
        raise DetectionError(
            "could not find the two next-row neighbours of the reference intersection "
            "(staggered grid); check layout='staggered'"
        )
    return A, Bv


_D4_ROTATIONS = (
    np.array([[1, 0], [0, 1]]),
    np.array([[0, -1], [1, 0]]),
    np.array([[-1, 0], [0, -1]]),
    np.array([[0, 1], [-1, 0]]),
)


# --- the public object ----------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class TargetGrid:
    """The dot pattern on the membrane, and how to find and number it.

    Parameters
    ----------
    layout : {"square", "staggered"}
        Grid layout; in a staggered grid odd rows sit half a column to the right
        (module docstring).
    dot_diameter : float, optional
        Dot diameter in pixels; estimated from each image when None.
    pitch : (float, float), optional
        Expected range ``(min, max)`` of the nearest-neighbour spacing, pixels; the
        detection fails clearly outside it. None: automatic.
    polarity : {"auto", "dark", "light"}
        Dots darker or lighter than the membrane, or guessed from the image.
    block_factor : float
        Block of the adaptive threshold in dot diameters (paper: 4-6).
    offset : float
        Threshold offset in grey levels (paper: 10-20).
    row_colour, column_colour : str or RGB, optional
        Colours of the reference row and column (names from ``NAMED_COLOURS`` or RGB
        in [0, 1] / [0, 255]); None disables that reference.
    origin_colour : str or RGB, optional
        Colour of the intersection dot if it has its own (None: it carries the row or
        column colour).
    membrane_colour : str or RGB
        Nominal membrane colour the reference colours are defined against (the
        actual image neutral is measured around each dot).
    markers : tuple of (col, row), optional
        Ring ("donut") marker dots, as grid labels relative to the origin, the first
        being the origin itself, e.g. DICe's plate ``((0, 0), (5, 0), (0, 3))``.
        With markers, the grid is numbered from the rings and colours are not used.
    min_circularity, area_factor : float
        Noise rejection (see :func:`find_blobs`).
    tolerance : float
        Largest distance, in lattice units, from a blob's fractional lattice
        coordinates to its site for it to be labelled.
    max_gap : int
        Largest number of missing sites crossed when growing the labels.
    centroid : {"weighted", "binary"}
        Blob centroid (see :func:`find_blobs`); "weighted" (default) is about twice
        as accurate as the paper's binary centroid on anti-aliased dots.
    method : {"fast", "opencv"}
        Adaptive threshold implementation.

    Notes
    -----
    Paper: "Stereo-matching and 3D reconstruction" (patterned targets, reference
    row and column by colour) and "Precision" (binarisation, Fig. 4 and 6).
    """

    layout: str = "square"
    dot_diameter: float | None = None
    pitch: tuple[float, float] | None = None
    polarity: str = "auto"
    block_factor: float = 5.0
    offset: float = 15.0
    row_colour: object = "red"
    column_colour: object = "green"
    origin_colour: object = None
    membrane_colour: object = (0.5, 0.5, 0.5)
    markers: tuple[tuple[int, int], ...] | None = None
    min_circularity: float = 0.7
    area_factor: float = 3.0
    tolerance: float = 0.3
    max_gap: int = 3
    centroid: str = "weighted"
    method: str = "fast"

    def __post_init__(self):
        check_choice("layout", self.layout, LAYOUTS)
        _check_options(self.polarity, self.method, self.centroid)
        if self.dot_diameter is not None and not (
            np.isfinite(self.dot_diameter) and self.dot_diameter > 1
        ):
            raise ValueError(f"dot_diameter must be > 1 pixel; got {self.dot_diameter!r}")
        if self.pitch is not None:
            lo, hi = (float(p) for p in self.pitch)
            if not 0 < lo < hi:
                raise ValueError(
                    f"pitch must be (min, max) pixels with 0 < min < max; got {self.pitch}"
                )
            object.__setattr__(self, "pitch", (lo, hi))
        if not 1.0 <= self.block_factor <= 20.0:
            raise ValueError(
                f"block_factor must be in [1, 20] (paper: 4-6); got {self.block_factor}"
            )
        if not 0 < self.tolerance < 0.5:
            raise ValueError(f"tolerance must be in (0, 0.5) lattice units; got {self.tolerance}")
        if int(self.max_gap) != self.max_gap or self.max_gap < 0:
            raise ValueError(f"max_gap must be a non-negative integer; got {self.max_gap!r}")
        if not 0 <= self.min_circularity < 1:
            raise ValueError(f"min_circularity must be in [0, 1); got {self.min_circularity}")
        if self.area_factor <= 1:
            raise ValueError(f"area_factor must be > 1; got {self.area_factor}")
        for name in ("row_colour", "column_colour", "origin_colour", "membrane_colour"):
            v = _rgb01(name, getattr(self, name))
            object.__setattr__(self, name, None if v is None else tuple(float(x) for x in v))
        if self.membrane_colour is None:
            raise ValueError("membrane_colour must be a colour")
        if self.markers is not None:
            m = tuple((int(c), int(r)) for c, r in self.markers)
            if len(m) < 2 or m[0] != (0, 0) or len(set(m)) != len(m):
                raise ConfigurationError(
                    "markers must list >= 2 distinct (col, row) labels, the first (0, 0) "
                    f"(the origin); got {self.markers!r}"
                )
            if self.layout != "square":
                raise ConfigurationError("ring markers are supported on square grids only")
            object.__setattr__(self, "markers", m)

    @property
    def staggered(self) -> bool:
        """Whether alternate rows are offset by half a column."""
        return self.layout == "staggered"

    # --- detection --------------------------------------------------------------

    def _find(self, grey, colour=None):
        block = None
        if self.dot_diameter is not None:
            block = round(self.block_factor * self.dot_diameter) | 1
        return _find_blobs(
            grey,
            dot_diameter=self.dot_diameter,
            block=block,
            offset=self.offset,
            polarity=self.polarity,
            method=self.method,
            centroid=self.centroid,
            min_circularity=self.min_circularity,
            area_factor=self.area_factor,
            border=True,
            colour=colour,
        )

    def detect(
        self,
        image,
        *,
        origin: tuple[float, float] | None = None,
        directions: tuple[tuple[float, float], tuple[float, float]] | None = None,
        keep_unlabelled: bool = False,
    ) -> xr.Dataset:
        """Find, classify and number the targets of one image.

        Parameters
        ----------
        image : array (h, w) or (h, w, 3)
            uint8 greyscale or RGB (as :func:`stereotriax.io.read_image` gives).
        origin : (u, v), optional
            Seed: pixel position of the reference intersection (its nearest blob). Needed
            for greyscale images without ``markers``; overrides colours.
        directions : ((du, dv), (du, dv)), optional
            Image directions of increasing ``col`` and increasing ``row`` at the origin.
            Default: from the reference colours, else ``((1, 0), (0, -1))``.
        keep_unlabelled : bool
            Also return blobs that fit no lattice site (``status`` "unlabelled",
            ``row``/``col`` the int64 minimum).

        Returns
        -------
        xarray.Dataset
            Over ``target`` (integer index, sorted by row then col): ``u``, ``v``
            (pixel), ``area`` (pixel2), ``circularity`` (1), ``kind`` (int8,
            :data:`stereotriax.vocabulary.TARGET_KINDS`), ``status`` (int8,
            ``STATUS["detection"]``); coordinates ``row``, ``col`` (int64, (0, 0) at
            the reference intersection). Attributes ``layout``, ``polarity``,
            ``dot_diameter`` (pixel), ``width``, ``height`` (image size, pixel).

        Raises
        ------
        DetectionError
            A greyscale image without ``origin`` or ``markers``; no reference colours,
            or markers not found; too few dots to start numbering.

        Warns
        -----
        UserWarning
            No dot found (an empty Dataset is returned), or reference dots that
            disagree with the numbering.
        """
        grey, colour = _as_grey("image", image)
        ds = self._detect(grey, colour, origin, directions, keep_unlabelled)
        ds.attrs.update(width=int(grey.shape[1]), height=int(grey.shape[0]))
        return ds

    def _detect(self, grey, colour, origin, directions, keep_unlabelled):
        if origin is not None:
            origin = tuple(float(x) for x in origin)
            if len(origin) != 2 or not all(map(math.isfinite, origin)):
                raise ValueError(f"origin must be a finite pixel position (u, v); got {origin!r}")
        if directions is not None:
            d = np.asarray(directions, dtype=np.float64)
            if d.shape != (2, 2) or not np.isfinite(d).all() or abs(np.linalg.det(d)) < 1e-9:
                raise ValueError(
                    "directions must be two non-parallel image vectors ((du, dv), (du, dv)) "
                    f"for increasing col and row; got {directions!r}"
                )
        if origin is None and self.markers is None and colour is None:
            raise DetectionError(
                "a greyscale image has no colour references: pass origin=(u, v) (and "
                "optionally directions=...) to detect(), or give the grid ring markers"
            )
        blobs, polarity, diameter, _ = self._find(grey, colour)
        n = blobs.u.size
        if n == 0:
            warnings.warn("no dot target found in the image", UserWarning, stacklevel=3)
            return self._dataset(blobs, np.zeros(0, np.int8), None, None, polarity, diameter)
        P = np.stack([blobs.u, blobs.v], axis=1)
        self._check_pitch(P)
        kinds = np.full(n, TARGET_KINDS.plain, dtype=np.int8)
        hint_a = np.array([1.0, 0.0])
        hint_b = np.array([0.0, -1.0])
        if directions is not None:
            d = np.asarray(directions, dtype=np.float64)
            hint_a, hint_b = d[0] / np.linalg.norm(d[0]), d[1] / np.linalg.norm(d[1])
        if self.markers is not None and origin is None:
            return self._detect_markers(
                blobs, P, polarity, diameter, hint_a, hint_b, keep_unlabelled
            )
        if colour is not None and origin is None:
            kinds = self._classify(colour, blobs, diameter, polarity)
            centre = 0.5 * np.array([grey.shape[1] - 1, grey.shape[0] - 1])
            i0, ta, tb = self._intersection(P, kinds, centre)
            kinds[i0] = TARGET_KINDS.origin
            if directions is None:
                hint_a, hint_b = ta, tb
        else:
            if colour is not None:
                kinds = self._classify(colour, blobs, diameter, polarity)
            i0 = int(np.argmin(np.hypot(P[:, 0] - origin[0], P[:, 1] - origin[1])))
            kinds[i0] = TARGET_KINDS.origin
        rows, cols = self._number(P, i0, hint_a, hint_b, blobs.filled)
        self._check_references(rows, cols, kinds)
        return self._assemble(blobs, kinds, rows, cols, polarity, diameter, keep_unlabelled)

    # --- pieces -------------------------------------------------------------------

    def _check_pitch(self, P):
        if self.pitch is None or P.shape[0] < 2:
            return
        d, _ = cKDTree(P).query(P, k=2)
        med = float(np.median(d[:, 1]))
        lo, hi = self.pitch
        if not lo <= med <= hi:
            raise DetectionError(
                f"median dot spacing {med:.1f} px is outside the expected pitch range "
                f"{self.pitch}; check the image scale or TargetGrid(pitch=...)"
            )

    def _classify(self, colour, blobs, diameter, polarity):
        ratios = _blob_colours(colour, blobs, diameter)
        return _classify_colours(
            ratios,
            None if self.row_colour is None else np.array(self.row_colour),
            None if self.column_colour is None else np.array(self.column_colour),
            None if self.origin_colour is None else np.array(self.origin_colour),
            polarity,
            np.array(self.membrane_colour),
        )

    def _intersection(self, P, kinds, centre):
        """Index of the reference intersection; unit directions of +col and +row.

        Reference blobs of each kind are grouped into chains (neighbours within 3.5
        dot spacings); a view may show other faces' reference columns near its
        edges, so the chain nearest the image ``centre`` is this face's.
        """
        is_row = kinds == TARGET_KINDS.row_reference
        is_col = kinds == TARGET_KINDS.column_reference
        is_org = kinds == TARGET_KINDS.origin
        if is_org.sum() != 1 and (is_row.sum() < 2 or is_col.sum() < 2):
            raise DetectionError(
                f"found {int(is_row.sum())} row-reference and {int(is_col.sum())} "
                "column-reference dots by colour; need at least 2 of each. Check "
                "TargetGrid(row_colour=..., column_colour=...) or pass origin=(u, v)"
            )
        nn = float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))
        rr = _nearest_chain(P, np.flatnonzero(is_row | is_org), 3.5 * nn, centre, axis=1)
        cc = _nearest_chain(P, np.flatnonzero(is_col | is_org), 3.5 * nn, centre, axis=0)
        crow = _fit_curve(P[rr, 0], P[rr, 1], 2) if rr.size >= 2 else None  # v(u)
        ccol = _fit_curve(P[cc, 1], P[cc, 0], 2) if cc.size >= 2 else None  # u(v)
        org = np.flatnonzero(is_org)
        if org.size == 1:
            i0 = int(org[0])
        elif crow is None or ccol is None:
            raise DetectionError(
                "could not fit the reference row and column through the coloured dots; "
                "pass origin=(u, v)"
            )
        else:
            cand = np.union1d(rr, cc)
            dr = np.abs(P[cand, 1] - np.polyval(crow, P[cand, 0]))
            dc = np.abs(P[cand, 0] - np.polyval(ccol, P[cand, 1]))
            i0 = int(cand[np.argmin(dr + dc)])
        u0, v0 = P[i0]
        ta = np.array([1.0, np.polyval(np.polyder(crow), u0) if crow is not None else 0.0])
        tb = np.array([np.polyval(np.polyder(ccol), v0) if ccol is not None else 0.0, 1.0])
        ta /= np.linalg.norm(ta)
        tb = -tb / np.linalg.norm(tb)  # rows increase upward (decreasing v)
        return i0, ta, tb

    def _number(self, P, i0, hint_a, hint_b, area=None):
        A, B = _basis_at(P, i0, hint_a, hint_b, self.staggered)
        seeds = _seed_from_basis(P, i0, A, B, self.staggered, self.tolerance)
        if len(seeds) < 3:
            raise DetectionError(
                "fewer than two lattice neighbours around the reference intersection; "
                "check layout, origin and directions"
            )
        excluded = np.zeros(P.shape[0], dtype=bool)
        for _ in range(4):
            rows, cols, _ = _grow(
                P,
                seeds,
                staggered=self.staggered,
                tolerance=self.tolerance,
                max_gap=self.max_gap,
                area=area,
                excluded=excluded,
            )
            # consistency: every label must be predicted by its labelled neighbours
            loo = _loo_residual(P, rows, cols, self.staggered)
            bad = (rows != _NO_LABEL) & (loo > _FINAL_TOL)
            # a label with no labelled lattice neighbour came from a jump into the void
            # (a spurious blob beyond the grid's edge): the real grid continues
            lab = np.flatnonzero(rows != _NO_LABEL)
            if lab.size > 1:
                Q = _lattice_xy(rows[lab], cols[lab], self.staggered)
                cnt = cKDTree(Q).query_ball_point(Q, r=1.5, return_length=True)
                bad[lab[cnt <= 1]] = True
            bad[list(seeds)] = False
            if not bad.any():
                break
            log.debug("rejecting %d blobs that do not fit the lattice", int(bad.sum()))
            excluded |= bad
            ok = (rows != _NO_LABEL) & ~bad
            seeds = {int(i): (int(rows[i]), int(cols[i])) for i in np.flatnonzero(ok)}
        return rows, cols

    def _check_references(self, rows, cols, kinds):
        lab = rows != _NO_LABEL
        # (other faces' reference columns may be in view, far from col 0)
        near_c = lab & (np.abs(cols) <= 3)
        bad_r = lab & (kinds == TARGET_KINDS.row_reference) & (rows != 0)
        bad_c = near_c & (kinds == TARGET_KINDS.column_reference) & (cols != 0)
        nr = int((lab & (kinds == TARGET_KINDS.row_reference)).sum())
        nc = int((near_c & (kinds == TARGET_KINDS.column_reference)).sum())
        if bad_r.sum() > max(1, 0.1 * nr) or bad_c.sum() > max(1, 0.1 * nc):
            warnings.warn(
                f"{int(bad_r.sum())} of {nr} row-reference dots are not on row 0 and "
                f"{int(bad_c.sum())} of {nc} column-reference dots not on col 0: the "
                "numbering or the colour classification is suspect",
                UserWarning,
                stacklevel=4,
            )

    def _detect_markers(self, blobs, P, polarity, diameter, hint_a, hint_b, keep_unlabelled):
        spec = np.array(self.markers)  # (m, 2) (col, row)
        m = spec.shape[0]
        ring_idx = np.flatnonzero(blobs.hole_fraction > _RING_HOLE)
        if ring_idx.size < m:
            raise DetectionError(
                f"found {ring_idx.size} ring marker dots, the grid has {m}; check the "
                "threshold (offset, dot_diameter) or the markers"
            )
        ring_idx = ring_idx[np.argsort(-blobs.hole_fraction[ring_idx])]
        rows, cols = self._number(P, int(ring_idx[0]), hint_a, hint_b, blobs.filled)
        known = ring_idx[rows[ring_idx] != _NO_LABEL]
        lab = np.stack([cols[known], rows[known]], axis=1)  # (k, 2) (col, row)
        want = {tuple(x) for x in spec}
        for o in range(known.size):
            for Rm in _D4_ROTATIONS:
                t = (Rm @ (lab - lab[o]).T).T
                hit = np.array([tuple(x) in want for x in t])
                if hit.sum() != m or {tuple(x) for x in t[hit]} != want:
                    continue
                ok = rows != _NO_LABEL
                cr = np.stack([cols[ok], rows[ok]], axis=1) - lab[o]
                new = (Rm @ cr.T).T
                cols2 = np.full_like(cols, _NO_LABEL)
                rows2 = np.full_like(rows, _NO_LABEL)
                cols2[ok], rows2[ok] = new[:, 0], new[:, 1]
                kinds = np.full(P.shape[0], TARGET_KINDS.plain, dtype=np.int8)
                kinds[known[hit]] = TARGET_KINDS.marker
                kinds[known[o]] = TARGET_KINDS.origin
                return self._assemble(
                    blobs, kinds, rows2, cols2, polarity, diameter, keep_unlabelled
                )
        raise DetectionError(
            f"the ring markers found at labels {lab.tolist()} (relative to one of "
            f"them) do not match the expected layout {spec.tolist()} under any rotation"
        )

    def _assemble(self, blobs, kinds, rows, cols, polarity, diameter, keep_unlabelled):
        labelled = rows != _NO_LABEL
        status = np.where(labelled, STATUS["detection"].ok, STATUS["detection"].unlabelled)
        status = status.astype(np.int8)
        sel = np.ones(rows.size, bool) if keep_unlabelled else labelled
        order = np.flatnonzero(sel)
        order = order[np.lexsort((cols[order], rows[order], ~labelled[order]))]
        sub = _Blobs(*(f[order] for f in blobs))
        return self._dataset(
            sub, kinds[order], rows[order], cols[order], polarity, diameter, status[order]
        )

    def _dataset(self, blobs, kinds, rows, cols, polarity, diameter, status=None):
        n = blobs.u.size
        if rows is None:
            rows = np.zeros(0, np.int64)
            cols = np.zeros(0, np.int64)
        if status is None:
            status = np.zeros(n, np.int8)
        ds = xr.Dataset(
            {
                "u": ("target", blobs.u.astype(np.float64)),
                "v": ("target", blobs.v.astype(np.float64)),
                "area": ("target", blobs.area.astype(np.float64)),
                "circularity": ("target", blobs.circularity.astype(np.float64)),
                "kind": ("target", kinds.astype(np.int8)),
                "status": ("target", status.astype(np.int8)),
            },
            coords={
                "target": np.arange(n),
                "row": ("target", rows.astype(np.int64)),
                "col": ("target", cols.astype(np.int64)),
            },
            attrs={"layout": self.layout, "polarity": polarity, "dot_diameter": diameter},
        )
        return vocabulary.annotate(ds, status=STATUS["detection"], kind=TARGET_KINDS)
