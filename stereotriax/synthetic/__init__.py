"""The synthetic laboratory: specimen, deformations, triaxial stages, ground truth.

Real test photographs are not available, so this subpackage is the laboratory in
which every later part of stereotriax is measured (see issue 3).

* :mod:`.specimen` - :class:`Specimen`, the dotted membrane on a 75 x 150 mm cylinder.
* :mod:`.deform` - deformations ``deformation(xyz, t) -> xyz``.
* :mod:`.stages` - the paper's test stages from a stiffness-degradation law, with the
  matching test log, and :func:`ground_truth` (3D points over (time, face, target)).
* :mod:`.rig`, :mod:`.noise` and ``render`` - the cameras and cell, camera noise, and
  the ray-traced photos (:func:`render`, :func:`render_series`).
* :mod:`.laboratory` - :class:`Laboratory`, the actual laboratory apart from the
  nominal one its user types (the cell re-seated, warmer water, distorting lenses,
  uneven light, clocks, the log's bedding); :meth:`Laboratory.ideal` and
  :meth:`Laboratory.typical`.

Every public name of these modules (their ``__all__``) is importable from here.

This package must not import matplotlib or cv2 at import time.
"""

from . import deform, laboratory, noise, specimen, stages
from . import render as _render
from . import rig as _rig
from .deform import *  # noqa: F403
from .laboratory import *  # noqa: F403
from .noise import *  # noqa: F403
from .render import *  # noqa: F403  (binds ``render``, the function, over the module)
from .rig import *  # noqa: F403
from .specimen import *  # noqa: F403
from .stages import *  # noqa: F403

__all__ = [
    *deform.__all__,
    *laboratory.__all__,
    *specimen.__all__,
    *stages.__all__,
    *noise.__all__,
    *_render.__all__,
    *_rig.__all__,
]
