"""stereotriax: DIC-aided stereophotogrammetry of soil specimens in the triaxial cell.

The public objects compose along the measurement chain::

    PinholeCamera -> RefractiveCell / FlatWindow -> triangulate
        -> TargetGrid -> HybridTracker -> StrainMesh -> triaxial

Importing the package is light (NumPy, SciPy, xarray): heavier modules load on
first use of their names, and matplotlib or dask only where a plot or a cluster is
asked for.
"""

import importlib as _importlib
import typing as _typing

from stereotriax._version import __version__
from stereotriax.errors import (
    CalibrationError,
    ConfigurationError,
    DetectionError,
    GeometryError,
    ImageReadError,
    StereoConsistencyError,
    StereotriaxError,
    TrackingError,
)

# public name -> module that defines it; loaded on first access (PEP 562)
_LAZY = {
    "PinholeCamera": "stereotriax.camera",
    "CalibrationReport": "stereotriax.camera",
    "RefractiveCell": "stereotriax.refraction",
    "FlatWindow": "stereotriax.refraction",
    "triangulate": "stereotriax.triangulate",
    "Triangulation": "stereotriax.triangulate",
    "HybridTracker": "stereotriax.tracking",
    "TrackingSession": "stereotriax.tracking",
    "TargetGrid": "stereotriax.targets",
    "StrainMesh": "stereotriax.strain",
    "Face": "stereotriax.rig",
    "Test": "stereotriax.rig",
    "Measurement": "stereotriax.rig",
}

__all__ = [
    "CalibrationError",
    "CalibrationReport",
    "ConfigurationError",
    "DetectionError",
    "Face",
    "FlatWindow",
    "GeometryError",
    "HybridTracker",
    "ImageReadError",
    "Measurement",
    "PinholeCamera",
    "RefractiveCell",
    "StereoConsistencyError",
    "StereotriaxError",
    "StrainMesh",
    "TargetGrid",
    "Test",
    "TrackingError",
    "TrackingSession",
    "Triangulation",
    "__version__",
    "triangulate",
]

if _typing.TYPE_CHECKING:  # pragma: no cover
    from stereotriax.camera import CalibrationReport, PinholeCamera
    from stereotriax.refraction import FlatWindow, RefractiveCell
    from stereotriax.rig import Face, Measurement, Test
    from stereotriax.strain import StrainMesh
    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker, TrackingSession
    from stereotriax.triangulate import Triangulation, triangulate


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(_importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'stereotriax' has no attribute {name!r}")


def __dir__():
    """The public names only (``__all__``); submodules import as usual."""
    return sorted(__all__)


# the import machinery binds each imported submodule as an attribute: the private ones
# are no part of the interface
del _version  # noqa: F821
