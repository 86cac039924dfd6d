"""Standard uncertainties: from each photo's pixels to every point, strain and stiffness.

Two parts, kept apart because they behave differently (:doc:`/uncertainty`):

random
    The photos' noise. Each tracked position carries the 2x2 covariance of ``(u, v)``
    its correlation match gives (``HybridTracker(covariance=True)``,
    :mod:`stereotriax.subpixel`); :func:`point_jacobian` (the derivative of the
    triangulated point with respect to every camera's pixels, through the cell's
    refraction) turns the views' covariances into a 3x3 covariance per point and
    frame (:func:`point_covariance`). Targets are independent of each other; the frames
    of one target share the reference photo's noise (half of it,
    :data:`~stereotriax.subpixel._covariance.REFERENCE_SHARE`). Derived quantities
    (element strains, face averages, regression strains) get theirs by their linear
    dependence on the points, computed by finite differences of the library's own
    strain code (:func:`strain_jacobian`): elements that share a target are
    correlated through it, and that correlation is in every average.

systematic
    What the calibration, the cell and the stated tolerances leave: one error shared by
    every target and frame, not a per-point noise. It is carried as *generators*
    (:class:`Generator`), independent unit-variance directions in the space of the
    cameras' parameters (:class:`CalibrationCovariance`, from the refinement's Jacobian
    and residuals), the cell's (:class:`ParameterCovariance`, stated by the user, its
    pose's from the refinement of the first frame, :func:`cell_fit_covariance`), the
    sheet's print scale and dot diameter (stated tolerances) and the membrane's dot
    diameter; every quantity's systematic error is the vector of its derivatives along
    them (its *loadings*, by finite differences of the whole chain: triangulation,
    strains, regression). Most of it cancels in
    displacements and strains; :func:`cancellation` says how much.

Nothing here knows the synthetic truth: the inputs are what a user has (photos,
calibration files, stated tolerances).
"""

from stereotriax.uncertainty._parameters import (
    CAMERA_PARAMETERS,
    CELL_PARAMETERS,
    POSE_PARAMETERS,
    CalibrationCovariance,
    Generator,
    ParameterCovariance,
    SystematicInputs,
    calibration_covariance,
    camera_from_vector,
    camera_vector,
    cell_fit_covariance,
    cell_from_vector,
    generators,
    sheet_scale_derivative,
)
from stereotriax.uncertainty._points import (
    FaceViews,
    Propagation,
    matched_covariance,
    point_covariance,
    point_jacobian,
    point_random_covariance,
    points_uncertainty,
)
from stereotriax.uncertainty._stiffness import (
    LOG_CHANNELS,
    LogUncertainty,
    analysis_uncertainty,
    from_tables,
    increment_covariance,
    increment_variance,
)
from stereotriax.uncertainty._strains import (
    STRAIN_VARIABLES,
    regression_uncertainty,
    strain_jacobian,
    strains_uncertainty,
)

__all__ = [
    "CAMERA_PARAMETERS",
    "CELL_PARAMETERS",
    "LOG_CHANNELS",
    "POSE_PARAMETERS",
    "STRAIN_VARIABLES",
    "CalibrationCovariance",
    "FaceViews",
    "Generator",
    "LogUncertainty",
    "ParameterCovariance",
    "Propagation",
    "SystematicInputs",
    "analysis_uncertainty",
    "calibration_covariance",
    "camera_from_vector",
    "camera_vector",
    "cell_fit_covariance",
    "cell_from_vector",
    "from_tables",
    "generators",
    "increment_covariance",
    "increment_variance",
    "matched_covariance",
    "point_covariance",
    "point_jacobian",
    "point_random_covariance",
    "points_uncertainty",
    "regression_uncertainty",
    "sheet_scale_derivative",
    "strain_jacobian",
    "strains_uncertainty",
]

for _name in __all__:  # documented and shown where users import them
    if callable(globals()[_name]):
        globals()[_name].__module__ = __name__
del _name
