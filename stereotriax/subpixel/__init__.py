"""Pure kernels for sub-pixel target localisation, vectorised over targets.

Every kernel works on a *stack* of small windows, one per target, shaped
``(n, h, w)``, so that one call handles all the targets of a frame; there is no
Python loop over targets. Coordinates inside a window are ``(row, col)`` with pixel
centres at integers (OpenCV's convention), ``row`` = image ``v``, ``col`` = image ``u``.

The three estimators, from the cheapest to the most precise (the paper's PTV and
bi-quadratic sub-pixel DIC, and IC-GN; :doc:`/algorithms`, "Sub-pixel localisation";
``benchmarks/subpixel.py`` and ``benchmarks/subpixel_real.py`` measure them):

* :func:`ptv_centroids`: binarise each window at its local mid level and take the
  centroid of the blob nearest a prediction (the paper's PTV step, +/-0.3 px).
* :func:`biquadratic`: zero-normalised cross-correlation (ZNCC) at integer shifts
  and a 9-point 2D quadratic fit of the correlation peak (the paper's
  "bi-quadratic" sub-pixel DIC); pixel-locking bias of a few 0.01 px.
* :func:`icgn`: inverse compositional Gauss-Newton with a first-order (affine)
  shape function and the ZNSSD criterion on a B-spline interpolant of the current
  image; unbiased to a few 0.001 px and at the noise bound.

Per-target failures are reported in an int8 status array with the flags of
``vocabulary.STATUS["subpixel"]``; positions are NaN where the status is not ``ok``.

The package holds one estimator per private module, its helpers beside it: windows
(``_windows``), PTV (``_ptv``), ZNCC and the bi-quadratic fit (``_biquadratic``),
B-spline prefiltering (``_spline``), IC-GN (``_icgn``) and the optional compiled
kernels (``_kernels``); every public name is imported here.
"""

from __future__ import annotations

from stereotriax.subpixel._biquadratic import biquadratic, fit_quadric_peak, zncc_integer
from stereotriax.subpixel._covariance import (
    IcgnErrorModel,
    NoiseModel,
    biquadratic_covariance,
    estimate_noise,
    icgn_error_model,
    icgn_match_covariance,
    icgn_residuals,
    interpolation_correlation,
    residual_sum_of_squares,
)
from stereotriax.subpixel._icgn import (
    IcgnReference,
    cramer_rao_bound,
    icgn,
    icgn_image,
    icgn_reference,
)
from stereotriax.subpixel._kernels import _use_numba as _use_numba
from stereotriax.subpixel._kernels import has_compiled_kernels
from stereotriax.subpixel._ptv import ptv_centroids
from stereotriax.subpixel._spline import prefilter_windows
from stereotriax.subpixel._status import FLAT as FLAT
from stereotriax.subpixel._status import NO_BLOB as NO_BLOB
from stereotriax.subpixel._status import NO_MAXIMUM as NO_MAXIMUM
from stereotriax.subpixel._status import NOT_CONVERGED as NOT_CONVERGED
from stereotriax.subpixel._status import OK as OK
from stereotriax.subpixel._status import OUT_OF_WINDOW as OUT_OF_WINDOW
from stereotriax.subpixel._status import PEAK_OUTSIDE as PEAK_OUTSIDE
from stereotriax.subpixel._windows import extract_windows, window_origins, window_stats

__all__ = [
    "IcgnErrorModel",
    "IcgnReference",
    "NoiseModel",
    "biquadratic",
    "biquadratic_covariance",
    "cramer_rao_bound",
    "estimate_noise",
    "extract_windows",
    "fit_quadric_peak",
    "has_compiled_kernels",
    "icgn",
    "icgn_error_model",
    "icgn_image",
    "icgn_match_covariance",
    "icgn_reference",
    "icgn_residuals",
    "interpolation_correlation",
    "prefilter_windows",
    "ptv_centroids",
    "residual_sum_of_squares",
    "window_origins",
    "window_stats",
    "zncc_integer",
]

# the public objects belong to this package, whichever file holds them: pickles (the
# tracking checkpoints hold an IcgnReference) and the docs name stereotriax.subpixel
for _name in __all__:
    globals()[_name].__module__ = __name__
del _name
