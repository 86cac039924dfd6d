"""The per-target status flags of the sub-pixel estimators (``STATUS["subpixel"]``)."""

from __future__ import annotations

from stereotriax.vocabulary import STATUS

_S = STATUS["subpixel"]
OK = _S.ok
NOT_CONVERGED = _S.not_converged
NO_MAXIMUM = _S.no_maximum
PEAK_OUTSIDE = _S.peak_outside
OUT_OF_WINDOW = _S.out_of_window
FLAT = _S.flat
NO_BLOB = _S.no_blob
