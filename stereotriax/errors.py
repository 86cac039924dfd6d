"""The exception tree of stereotriax.

Every exception raised on purpose by the library derives from
:class:`StereotriaxError`, and also from the built-in it refines
(``ValueError`` or ``RuntimeError``), so a plain ``except ValueError`` still works.
Messages say what was expected, what arrived and how to fix it.

Per-item failures (one target lost, one ray missing the cell) are *data*, not
exceptions: NaN plus a status flag (see :mod:`stereotriax.vocabulary`).
"""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "CellFitError",
    "CheckpointError",
    "ConfigurationError",
    "CorruptImageError",
    "DetectionError",
    "GeometryError",
    "ImageReadError",
    "ResultsReadError",
    "SeriesError",
    "StereoConsistencyError",
    "StereotriaxError",
    "TrackingError",
]


class StereotriaxError(Exception):
    """Base class of every error raised by stereotriax."""


class CalibrationError(StereotriaxError, ValueError):
    """Calibration cannot proceed: too few, degenerate or coplanar points, or divergence."""


class GeometryError(StereotriaxError, ValueError):
    """Inconsistent geometry: a point behind a camera, a cell that does not enclose it."""


class DetectionError(StereotriaxError, ValueError):
    """Targets cannot be found or numbered in an image."""


class TrackingError(StereotriaxError, RuntimeError):
    """Tracking cannot continue (no target left, frames of inconsistent shape)."""


class ConfigurationError(StereotriaxError, ValueError):
    """A configuration file or option is invalid."""


class ImageReadError(StereotriaxError, OSError):
    """An image file is missing, truncated or cannot be decoded."""


class StereoConsistencyError(StereotriaxError, ValueError):
    """The rays of a face's cameras do not meet where the calibration says they should.

    Likely causes: cameras swapped, a wrong calibration file, a wrong cell (see
    docs/reliability.md, "Stereo consistency").
    """


class CellFitError(StereoConsistencyError):
    """The cell's pose cannot be refined from the first frame.

    The fit did not converge, or moved the cell farther than a re-seated cell can sit
    (:func:`stereotriax.cellfit.fit_cell`); the likely causes are those of a
    :class:`StereoConsistencyError`.
    """


class CorruptImageError(ImageReadError):
    """An image file was read but its content is empty, truncated or cannot be decoded.

    Unlike a plain :class:`ImageReadError` (the file could not be read at all: a
    transient fault such as a disk that went away, which stops the run), a corrupt
    photo in the middle of a series is flagged ``unreadable`` and the series goes on.
    """


class ResultsReadError(StereotriaxError, OSError):
    """A results or checkpoint file is corrupt or was not written by stereotriax."""


class SeriesError(StereotriaxError, ValueError):
    """A photo series cannot be measured as it is (order, times, its first frame)."""


class CheckpointError(StereotriaxError, ValueError):
    """A checkpoint folder holds the work of another run (other inputs or settings)."""
