"""Square windows around the targets: their origins, their pixels, their statistics."""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from stereotriax.subpixel._kernels import _compiled, _use_numba


def extract_windows(image: np.ndarray, centers: np.ndarray, half: int):
    """Cut square windows of side ``2 * half + 1`` centred on integer pixels.

    Parameters
    ----------
    image : (H, W) array
        Greyscale image.
    centers : (n, 2) int array
        Window centres ``(row, col)``.
    half : int
        Half side of the windows.

    Returns
    -------
    windows : (n, 2 * half + 1, 2 * half + 1) float64
        The windows; windows reaching outside the image are clamped inside it.
    origin : (n, 2) int
        ``(row, col)`` of each window's first pixel in the image.
    inside : (n,) bool
        False where the requested window left the image (then ``origin`` was moved).
    """
    side = 2 * half + 1
    origin, inside = window_origins(image.shape, centers, half)
    view = sliding_window_view(image, (side, side))
    windows = view[origin[:, 0], origin[:, 1]].astype(np.float64)
    return windows, origin, inside


def window_origins(shape, centers: np.ndarray, half: int):
    """Origins of the windows :func:`extract_windows` would cut, without cutting them.

    ``(n, 2) int -> origin (n, 2) int, inside (n,) bool``, as :func:`extract_windows`.
    """
    h, w = shape
    side = 2 * half + 1
    if side > h or side > w:
        raise ValueError(f"window side {side} is larger than the image {tuple(shape)}")
    centers = np.asarray(centers, dtype=np.int64).reshape(-1, 2)
    origin = centers - half
    inside = (
        (origin[:, 0] >= 0)
        & (origin[:, 1] >= 0)
        & (origin[:, 0] + side <= h)
        & (origin[:, 1] + side <= w)
    )
    origin = np.stack(
        [np.clip(origin[:, 0], 0, h - side), np.clip(origin[:, 1], 0, w - side)], axis=1
    )
    return origin, inside


def window_stats(image: np.ndarray, origin: np.ndarray, half: int, *, backend: str = "auto"):
    """Smallest, largest and mean value of each window, without a stack of windows.

    ``image (H, W), origin (n, 2) int -> lo (n,), hi (n,), mean (n,)`` float64 over the
    windows of side ``2 half + 1`` at ``origin`` (:func:`window_origins`).
    """
    side = 2 * int(half) + 1
    origin = np.asarray(origin, dtype=np.int64).reshape(-1, 2)
    if not _use_numba(backend):
        win = sliding_window_view(image, (side, side))[origin[:, 0], origin[:, 1]]
        win = win.astype(np.float64)
        return win.min((1, 2)), win.max((1, 2)), win.mean((1, 2))
    img = image if image.flags.c_contiguous else np.ascontiguousarray(image)
    return _compiled().window_stats(img, origin, side)
