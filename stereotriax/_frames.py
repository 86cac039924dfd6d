"""Frame sources of the tracker: random access to arrays, image paths or a dask array.

The private half of :mod:`stereotriax.tracking` that turns what a user passes as
``frames`` into 2D greyscale arrays, one at a time (photos are decoded on access, never
held as a list), and a missing or skipped photo into a
:class:`~stereotriax.io.FrameFlag`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from stereotriax.errors import ImageReadError

__all__: list[str] = []


class _Frames:
    """Random access to frames given as arrays, image paths or a dask array.

    An :class:`~stereotriax.io.ImageSeries` is a sequence of paths decoded on access.
    An item that is None (no photo) or an :class:`~stereotriax.io.FrameFlag` (a photo
    a checked series skips) is returned as a FrameFlag: the frame is flagged, not
    tracked.
    """

    def __init__(self, frames):
        self._dask = type(frames).__module__.split(".")[0] == "dask"
        if self._dask or isinstance(frames, np.ndarray):
            if frames.ndim != 3:
                raise ValueError(
                    f"frames as an array must have shape (time, height, width); got {frames.shape}"
                )
        elif isinstance(frames, (str, os.PathLike)) or not isinstance(frames, Sequence):
            raise TypeError(
                "frames must be a sequence of 2D arrays or image paths, a (time, height, "
                f"width) array or a dask array; got {type(frames).__name__}"
            )
        self._frames = frames

    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, i: int):
        """Frame ``i``: a 2D array, or the FrameFlag of a photo to skip (io.check_series)."""
        item = self._frames[i]
        if self._dask:
            item = item.compute()
        if item is None or type(item).__name__ == "FrameFlag":
            from stereotriax.io import FrameFlag

            if item is None:
                return FrameFlag(status="missing", reason=f"frame {i} is None (no photo)")
            return item
        if isinstance(item, (str, os.PathLike)):
            # io.read_image refuses truncated JPEGs, which OpenCV fills with grey
            from stereotriax.io import read_image

            try:
                return read_image(item, grey=True)
            except ImageReadError as exc:
                raise ImageReadError(f"frame {i}: {exc}") from exc
        arr = np.asarray(item)
        if arr.ndim != 2:
            raise ValueError(
                f"frame {i} has shape {arr.shape}; frames must be 2D greyscale images "
                "(convert colour images first, e.g. cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))"
            )
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            raise TypeError(f"frame {i} has dtype {arr.dtype}; expected a real numeric image")
        return arr
