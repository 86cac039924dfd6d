"""Binarisation: adaptive Gaussian thresholding, polarity, dot size (step 1).

Step 1 of :mod:`stereotriax.targets`, whose docstring describes the method.
"""

from __future__ import annotations

import logging
import math

import cv2
import numpy as np

from stereotriax._validation import check_choice
from stereotriax.errors import DetectionError

log = logging.getLogger("stereotriax.targets")

POLARITIES = ("auto", "dark", "light")
_METHODS = ("fast", "opencv")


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
