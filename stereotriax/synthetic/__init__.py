"""The synthetic laboratory: specimen, deformations, triaxial stages, ground truth.

Real test photographs are not available, so this subpackage is the laboratory in
which every later part of stereotriax is measured (see issue 3).

* :mod:`.specimen` - :class:`Specimen`, the dotted membrane on a 75 x 150 mm cylinder.
* :mod:`.deform` - deformations ``deformation(xyz, t) -> xyz``.
* :mod:`.stages` - the paper's test stages from a stiffness-degradation law, with the
  matching test log, and :func:`ground_truth` (3D points over (time, face, target)).

This package must not import matplotlib or cv2 at import time.
"""

from .deform import (
    Barrelling,
    Composed,
    Deformation,
    HomogeneousStrain,
    Identity,
    Lubricated,
    RigidMotion,
    SliceBarrelling,
    TimeSeries,
    compose,
    rotation_matrix,
    undrained_radial_strain,
)
from .specimen import FACE_THETA, FACES, GRIDS, Specimen

__all__ = [
    "FACES",
    "FACE_THETA",
    "GRIDS",
    "Barrelling",
    "Composed",
    "Deformation",
    "HomogeneousStrain",
    "Identity",
    "Lubricated",
    "RigidMotion",
    "SliceBarrelling",
    "Specimen",
    "TimeSeries",
    "compose",
    "rotation_matrix",
    "undrained_radial_strain",
]

# --- stages (geometry/mechanics engineer) -------------------------------------------
from .stages import (
    CASES,
    Apparatus,
    Frozen,
    ModifiedHyperbola,
    Stage,
    creep,
    ground_truth,
    isotropic,
    masing_response,
    monotonic_undrained,
    paper_programme,
    small_strain_cycles,
)

__all__ += [
    "CASES",
    "Apparatus",
    "Frozen",
    "ModifiedHyperbola",
    "Stage",
    "creep",
    "ground_truth",
    "isotropic",
    "masing_response",
    "monotonic_undrained",
    "paper_programme",
    "small_strain_cycles",
]

# --- rig / render / noise (rendering engineer) --------------------------------------
from .noise import CameraNoise, jpeg_round_trip  # noqa: E402
from .render import (  # noqa: E402
    RenderedSeries,
    RenderOptions,
    calibration_truth,
    image_truth,
    render,
    render_calibration,
    render_series,
    surface_hits,
)
from .rig import (  # noqa: E402
    Face,
    Rig,
    SheetSurface,
    StagePath,
    calibration_sheet,
    cell_under_pressure,
    dummy_cylinder,
    lame_radial_displacement,
    paper_rig,
    scale_camera,
    stage_path,
)

__all__ += [
    "CameraNoise",
    "Face",
    "RenderOptions",
    "RenderedSeries",
    "Rig",
    "SheetSurface",
    "StagePath",
    "calibration_sheet",
    "calibration_truth",
    "cell_under_pressure",
    "dummy_cylinder",
    "image_truth",
    "jpeg_round_trip",
    "lame_radial_displacement",
    "paper_rig",
    "render",
    "render_calibration",
    "render_series",
    "scale_camera",
    "stage_path",
    "surface_hits",
]
