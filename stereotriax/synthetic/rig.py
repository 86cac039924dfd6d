"""The paper's laboratory rig: camera pairs, the cell, calibration sheet, stages.

Cameras
-------
The paper used Panasonic Lumix TX1 compact cameras: a 1-inch sensor (13.2 x 8.8 mm,
5472 x 3648 px native, so a pixel pitch of 13.2 mm / 5472 = 2.412 um), photos of
3648 x 4864 px (the 4:3 mode, 17.7 MP, using the full sensor height), f = 9 mm
(the widest zoom setting). The focal length in pixels is therefore
``9 / 0.002412 = 3731 px``. (Dividing the sensor width by 4864 instead would give
2.71 um and 3317 px; that is wrong for the 4:3 mode, which crops the 3:2 sensor.)

The cameras are mounted in **portrait** orientation, images 3648 px wide and 4864 px
tall, so that the specimen's height lies along the long side. At the default
distance (225 mm from the lens to the specimen surface on the face's centre line,
262.5 mm from the axis) the 150 mm specimen spans 58 % of the image height
through the water-filled cell (51 % in air: the water cylinder magnifies) and its
75 mm width 40 % of the image width (30 % in air); 2.5 mm dots are about 47 px
across at the face centre. The issue's numbers therefore fill a good part, not
all, of the frame: room for the platens, bulging, sideways drift and the
calibration sheet on the cell surface (which fills the frame). ``distance=200``
gives 66 % of the height and 53 px dots; ``distance=250`` 51 % and 42 px.

Each face has a stereo pair 45 degrees apart: the cameras sit on a horizontal circle
about the cell axis at azimuths ``FACE_THETA[face] +/- 22.5 deg``, at mid-height,
each looking at the axis point at mid-height; ``<face>_right`` is the one at the
larger azimuth (to the viewer's right: ``theta`` increases to the right in a face's
images, see :mod:`.specimen`).

Cell
----
The paper's acrylic cell: outer diameter 266 mm, wall 18 mm, filled with water
(:class:`~stereotriax.refraction.RefractiveCell` defaults). Under cell pressure the
wall expands as a thick-walled (Lame) cylinder: :func:`cell_under_pressure`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import xarray as xr

from .. import media
from .._validation import check_choice
from ..camera import PinholeCamera
from ..refraction import RefractiveCell
from .deform import RigidMotion
from .specimen import FACE_THETA, FACES, Specimen

__all__ = [
    "ACRYLIC_E_MPA",
    "ACRYLIC_NU",
    "FOCAL_LENGTH_MM",
    "IMAGE_SIZE",
    "PIXEL_PITCH_MM",
    "Face",
    "Rig",
    "SheetSurface",
    "StagePath",
    "calibration_sheet",
    "cell_under_pressure",
    "dummy_cylinder",
    "lame_radial_displacement",
    "paper_rig",
    "scale_camera",
    "sheet_surface",
    "stage_path",
]

#: Lumix TX1: 1-inch sensor 13.2 mm wide over 5472 native pixels.
PIXEL_PITCH_MM: float = 13.2 / 5472
#: Focal length used in the paper (mm).
FOCAL_LENGTH_MM: float = 9.0
#: Portrait image size (width, height) in pixels: the paper's 3648 x 4864 photos.
IMAGE_SIZE: tuple[int, int] = (3648, 4864)
#: Young's modulus of cast acrylic (PMMA), MPa (``media.ACRYLIC_YOUNGS_MODULUS_MPA``).
ACRYLIC_E_MPA: float = media.ACRYLIC_YOUNGS_MODULUS_MPA
#: Poisson's ratio of acrylic (``media.ACRYLIC_POISSON``).
ACRYLIC_NU: float = media.ACRYLIC_POISSON


def scale_camera(camera: PinholeCamera, scale: float) -> PinholeCamera:
    """The same camera rendering ``scale`` times as many pixels along each axis.

    Same field of view and pose; ``size`` is rounded to whole pixels and the focal
    lengths follow the actual size ratio. With pixel centres at integers a pixel
    coordinate maps as ``u' = k (u + 0.5) - 0.5`` (``k`` the actual ratio), which is
    applied to the principal point.
    """
    if not (isinstance(scale, (int, float)) and 0 < scale <= 4):
        raise ValueError(f"scale must be in (0, 4]; got {scale!r}")
    if camera.size is None:
        raise ValueError("camera.size is None; scale_camera needs the image size")
    w, h = camera.size
    w2, h2 = max(1, round(w * scale)), max(1, round(h * scale))
    ku, kv = w2 / w, h2 / h
    return dataclasses.replace(
        camera,
        fx=camera.fx * ku,
        fy=camera.fy * kv,
        skew=camera.skew * ku,
        cx=ku * (camera.cx + 0.5) - 0.5,
        cy=kv * (camera.cy + 0.5) - 0.5,
        size=(w2, h2),
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class Face:
    """One face of the rig: named cameras (a stereo pair) looking through one cell.

    Parameters
    ----------
    name : str
        Face name ("front", "right", "rear", "left").
    cameras : mapping of str to PinholeCamera
        E.g. ``{"front_left": ..., "front_right": ...}``; stored read-only.
    """

    name: str
    cameras: Mapping[str, PinholeCamera]

    def __post_init__(self):
        if not self.cameras:
            raise ValueError(f"face {self.name!r} has no cameras")
        for k, c in self.cameras.items():
            if not isinstance(c, PinholeCamera):
                raise TypeError(f"camera {k!r} must be a PinholeCamera; got {type(c).__name__}")
        object.__setattr__(self, "cameras", MappingProxyType(dict(self.cameras)))

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names in order."""
        return tuple(self.cameras)

    @property
    def stereo_angle(self) -> float:
        """Angle between the optical axes of the first two cameras, degrees."""
        a, b = list(self.cameras.values())[:2]
        c = float(np.clip(a.optical_axis @ b.optical_axis, -1.0, 1.0))
        return math.degrees(math.acos(c))


@dataclass(frozen=True, kw_only=True, eq=False)
class Rig:
    """Faces of cameras around the cell.

    Parameters
    ----------
    faces : tuple of Face
    cell : RefractiveCell or None
        The water-filled cell (None: everything in air, as the paper's first dummy
        tests).
    scale : float
        Resolution relative to the paper's cameras (1 = 3648 x 4864 px).
    """

    faces: tuple[Face, ...]
    cell: RefractiveCell | None = None
    scale: float = 1.0
    _index: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "faces", tuple(self.faces))
        names = [n for f in self.faces for n in f.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique over the rig; got {names}")
        self._index.update({n: f.name for f in self.faces for n in f.cameras})

    @property
    def cameras(self) -> dict[str, PinholeCamera]:
        """All cameras by name, faces in order."""
        return {n: c for f in self.faces for n, c in f.cameras.items()}

    @property
    def camera_face(self) -> dict[str, str]:
        """Face name of each camera."""
        return dict(self._index)

    @property
    def face_names(self) -> tuple[str, ...]:
        """Face names in order."""
        return tuple(f.name for f in self.faces)

    def face(self, name: str) -> Face:
        """The face called ``name``."""
        for f in self.faces:
            if f.name == name:
                return f
        raise KeyError(f"no face {name!r}; faces are {self.face_names}")

    def scaled(self, scale: float) -> Rig:
        """The same rig at ``scale`` times this rig's resolution."""
        faces = tuple(
            Face(name=f.name, cameras={n: scale_camera(c, scale) for n, c in f.cameras.items()})
            for f in self.faces
        )
        return Rig(faces=faces, cell=self.cell, scale=self.scale * scale)

    def with_cell(self, cell: RefractiveCell | None) -> Rig:
        """The same cameras with another cell (e.g. :func:`cell_under_pressure`)."""
        return Rig(faces=self.faces, cell=cell, scale=self.scale)


def paper_rig(
    *,
    scale: float = 1.0,
    faces: Sequence[str] = FACES,
    distance: float = 225.0,
    cell: bool | RefractiveCell = True,
    stereo_angle: float = 45.0,
    camera_height: float = 75.0,
    specimen_radius: float = 37.5,
    focal_length: float = FOCAL_LENGTH_MM,
    pixel_pitch: float = PIXEL_PITCH_MM,
    size: tuple[int, int] = IMAGE_SIZE,
) -> Rig:
    """Build the paper's rig: a stereo pair per face around the water-filled cell.

    Parameters
    ----------
    scale : float
        Resolution relative to the paper's (1 = 3648 x 4864 px); the field of view
        is kept (focal length and principal point scale with the pixel count).
    faces : sequence of {"front", "right", "rear", "left"}
    distance : float
        Lens to specimen surface along the face's centre line, mm (paper: 200-250).
    cell : bool or RefractiveCell
        True: the paper's cell (266 mm outer diameter, 18 mm wall, water); False: in
        air; or a given cell.
    stereo_angle : float
        Angle between the two cameras of a face, degrees (paper: about 45).
    camera_height : float
        Height of the cameras and of the point they look at, mm (mid-height).
    specimen_radius : float
        Radius used to place the cameras at ``distance`` from the surface, mm.
    focal_length, pixel_pitch : float
        mm; ``fx = fy = focal_length / pixel_pitch`` at scale 1 (3731 px).
    size : (int, int)
        Image (width, height) at scale 1; portrait by default.

    Returns
    -------
    Rig
        Faces named as given with cameras ``<face>_left``, ``<face>_right``.

    Examples
    --------
    >>> rig = paper_rig(scale=0.125)
    >>> sorted(rig.cameras)[:2], rig.cameras["front_left"].size
    (['front_left', 'front_right'], (456, 608))
    >>> round(rig.face("front").stereo_angle, 6)
    45.0
    """
    for f in faces:
        check_choice("face", f, FACE_THETA)
    if not distance > 0:
        raise ValueError(f"distance must be positive (mm); got {distance!r}")
    if not 0 < stereo_angle < 180:
        raise ValueError(f"stereo_angle must be in (0, 180) degrees; got {stereo_angle!r}")
    if isinstance(cell, RefractiveCell):
        the_cell = cell
    elif cell is True:
        the_cell = RefractiveCell()
    elif cell is False or cell is None:
        the_cell = None
    else:
        raise TypeError(f"cell must be True, False or a RefractiveCell; got {cell!r}")
    f_px = focal_length / pixel_pitch
    D = specimen_radius + distance
    if the_cell is not None and the_cell.outer_radius >= D:
        raise ValueError(
            f"cameras at {D} mm from the axis would be inside the cell (outer radius "
            f"{the_cell.outer_radius} mm); increase distance"
        )
    half = math.radians(stereo_angle) / 2
    target = np.array([0.0, camera_height, 0.0])
    out = []
    for name in faces:
        phi = FACE_THETA[name]
        cams = {}
        for side, a in (("left", phi - half), ("right", phi + half)):
            eye = np.array([D * math.sin(a), camera_height, D * math.cos(a)])
            cam = PinholeCamera.look_at(eye=eye, target=target, f_px=f_px, size=tuple(size))
            cams[f"{name}_{side}"] = cam if scale == 1 else scale_camera(cam, scale)
        out.append(Face(name=name, cameras=cams))
    return Rig(faces=tuple(out), cell=the_cell, scale=float(scale))


# --- calibration sheet, dummies and stages -------------------------------------------


@dataclass(frozen=True, eq=False)
class SheetSurface:
    """A :class:`~stereotriax.sheet.CalibrationSheet` wrapped on the cell, to render.

    The renderer's surface (``radius``, ``height``, ``texture``) for exactly the
    printed sheet: its dots (same centres, diameter and colours as the PDF/SVG) on the
    cylinder of ``sheet.radius``, the paper round them, and beyond the paper's edge
    ``strip_colour`` (the cell seen past the sheet). The label band (name and scale
    bar) is rendered as plain paper. Render it in air: the sheet is outside the cell.

    Parameters
    ----------
    sheet : CalibrationSheet
    outside_colour : RGB in [0, 1]
        What is seen beyond the paper's edge.
    """

    sheet: object
    outside_colour: tuple[float, float, float] = (0.45, 0.45, 0.45)

    def __post_init__(self):
        from ..sheet import CalibrationSheet

        if not isinstance(self.sheet, CalibrationSheet):
            raise TypeError(f"sheet must be a CalibrationSheet; got {type(self.sheet).__name__}")
        low = float(self.sheet.height(self.sheet.rows[0])) - self.sheet.dot_diameter
        if low < 0:
            raise ValueError(
                f"the sheet's lowest dots reach y = {low:.1f} mm < 0: the synthetic renderer "
                "draws the surface for y >= 0 only; raise reference_height"
            )

    @property
    def radius(self) -> float:
        """Radius of the dots' cylinder, mm."""
        return self.sheet.radius

    @property
    def height(self) -> float:
        """World ``y`` of the sheet's top edge, mm (the surface spans ``0 .. height``)."""
        s = self.sheet
        return float(s.height(s.rows[-1]) + s.margin)

    @property
    def membrane_colour(self):
        """The printed background."""
        from ..sheet import _PAPER

        return _PAPER

    @property
    def strip_colour(self):
        """What is seen beyond the paper's edge (a pure colour for the renderer)."""
        return tuple(self.outside_colour)

    def _kind_colours(self) -> np.ndarray:
        from ..sheet import _DOT

        s = self.sheet
        return np.array([_DOT, s.row_rgb, s.column_rgb, s.column_rgb])

    def _lattice(self, theta, Y):
        """Fractional (row, col) of reference surface points."""
        s = self.sheet
        d = (np.asarray(theta, dtype=np.float64) - s.reference_angle + math.pi) % (
            2 * math.pi
        ) - math.pi
        return (np.asarray(Y, dtype=np.float64) - s.reference_height) / s.pitch, d * (
            s.radius / s.pitch
        )

    def texture(self, theta, Y, footprint=0.0) -> np.ndarray:
        """Colour at reference surface points ``(theta, Y)``, ``(..., 3)`` RGB in [0, 1]."""
        from ..sheet import _LABEL_BAND, _PAPER
        from .specimen import _ramp

        s = self.sheet
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        fr, fc = self._lattice(theta, Y)
        r0, r1 = s.rows[0], s.rows[-1]
        c0, c1 = s.cols[0], s.cols[-1]
        p = s.pitch
        # paper: signed distance (mm) to the page's edge, positive inside
        edge = np.minimum.reduce(
            [
                (fc - c0) * p + s.margin,
                (c1 - fc) * p + s.margin,
                (fr - r0) * p + s.margin + _LABEL_BAND,
                (r1 - fr) * p + s.margin,
            ]
        )
        paper = _ramp(edge, footprint)[..., None]
        rgb = np.asarray(self.outside_colour) + paper * (np.asarray(_PAPER) - self.outside_colour)
        i = np.clip(np.rint(fr), r0, r1)
        j = np.clip(np.rint(fc), c0, c1)
        dist = np.hypot(fr - i, fc - j) * p
        cov = _ramp(0.5 * s.dot_diameter - dist, footprint)
        kind = s.kinds(i.astype(np.int64), j.astype(np.int64))
        colour = self._kind_colours()[kind]
        rgb += cov[..., None] * (colour - rgb)
        return rgb

    def targets(self) -> xr.Dataset:
        """The sheet's dots in the form of :meth:`Specimen.targets` (``hidden`` all False).

        Variables ``x, y, z`` (mm), ``kind``, ``hidden``; coordinates ``row``, ``col``
        (the sheet's labels), ``target``, ``theta0``, ``Y0``.
        """
        t = self.sheet.dots()
        return t.assign(hidden=("target", np.zeros(t.sizes["target"], dtype=bool))).assign_coords(
            theta0=("target", np.arctan2(t.x.values, t.z.values)), Y0=("target", t.y.values)
        )

    def labels_for_face(self, face: str | None = None, **_) -> xr.Dataset:
        """Labels as a face's cameras number them: the sheet's own ``row``, ``col``."""
        t = self.sheet.dots()
        return xr.Dataset(
            {
                "face_row": ("target", t.row.values.copy()),
                "face_col": ("target", t.col.values.copy()),
                "visible": ("target", np.ones(t.sizes["target"], dtype=bool)),
            },
            coords={"target": t.target.values},
            attrs={"face": face},
        )


def sheet_surface(sheet) -> SheetSurface:
    """The renderable surface of a :class:`~stereotriax.sheet.CalibrationSheet`."""
    return SheetSurface(sheet)


def calibration_sheet(
    cell: RefractiveCell | float | None = None,
    *,
    pitch: float = 10.0,
    dot_diameter: float = 4.0,
    height: float = 150.0,
    sheet=None,
    **kwargs,
):
    """The calibration sheet wrapped on the cell's outer surface (paper Fig. 3c).

    With ``sheet`` (a :class:`~stereotriax.sheet.CalibrationSheet`, the printable sheet
    ``stereotriax sheet`` writes), returns its :class:`SheetSurface`: the synthetic
    laboratory renders exactly that sheet, and ``sheet.dots()`` / its CSV are the known
    coordinates. ``cell``, ``pitch``, ``dot_diameter`` and ``height`` must then be left
    at their defaults (the sheet has its own).

    Without ``sheet``: an all-round sheet (kept for the multi-face notebooks) as a
    :class:`Specimen` of the cell's outer radius with dots ``pitch`` apart, rows centred
    on ``0 <= y <= height`` and one reference column per face; ``targets()`` gives the
    known coordinates. Either is outside the cell: render it in air
    (``render(camera, sheet)``, no cell) and its targets land at ``camera.project(xyz)``.

    Parameters
    ----------
    cell : RefractiveCell, float or None
        The cell (its ``outer_radius``), a radius in mm, or None for the paper's
        133 mm.
    pitch, dot_diameter, height : float
        mm. Rows are centred on ``0 <= y <= height``.
    sheet : CalibrationSheet, optional
        The printed sheet to render.
    **kwargs
        Other :class:`Specimen` fields (colours, grid, reference columns).
    """
    if sheet is not None:
        if cell is not None or kwargs or (pitch, dot_diameter, height) != (10.0, 4.0, 150.0):
            raise ValueError(
                "calibration_sheet(sheet=...) takes the geometry from the CalibrationSheet; "
                "do not also pass cell, pitch, dot_diameter, height or Specimen options"
            )
        return SheetSurface(sheet)
    if cell is None:
        radius = RefractiveCell().outer_radius
    elif isinstance(cell, RefractiveCell):
        radius = cell.outer_radius
    else:
        radius = float(cell)
    opts = {
        "radius": radius,
        "height": height,
        "vertical_pitch": pitch,
        "dot_diameter": dot_diameter,
        "margin": 2.0,
        "membrane_colour": (0.10, 0.10, 0.10),
        "dot_colour": (0.95, 0.95, 0.95),
    }
    opts.update(kwargs)
    return Specimen.from_pitch(circumferential_pitch=pitch, **opts)


def dummy_cylinder(**kwargs) -> Specimen:
    """A rigid dummy of the specimen's size with dots (the paper's steel/PVC dummies).

    75 mm diameter, 150 mm tall, square grid; any :class:`Specimen` field can be
    overridden. Move it with :func:`stage_path`.
    """
    opts = {"grid": "square"}
    opts.update(kwargs)
    return Specimen(**opts)


@dataclass(frozen=True)
class _Steps:
    """Piecewise-constant translation table: frame ``t`` -> position (3,)."""

    positions: np.ndarray

    def __call__(self, t):
        i = int(np.clip(round(float(t)), 0, len(self.positions) - 1))
        return self.positions[i]


@dataclass(frozen=True, kw_only=True, eq=False)
class StagePath:
    """A micrometer-stage programme: positions per frame and the rigid motion.

    Attributes
    ----------
    positions : (n, 3) ndarray
        Stage position (displacement of the dummy) at frames ``0 .. n - 1``, mm.
    motion : RigidMotion
        ``motion(xyz, t)`` translates by ``positions[round(t)]``.
    dof : int
    """

    positions: np.ndarray
    motion: RigidMotion
    dof: int

    @property
    def times(self) -> np.ndarray:
        """Frame parameters ``0 .. n - 1`` to pass as ``t``."""
        return np.arange(len(self.positions), dtype=np.float64)


def stage_path(
    dof: int = 3, *, steps: Sequence[float] = (0.05, 0.5, 5.0), repeat: int = 1
) -> StagePath:
    """The paper's accuracy exercise: successive moves along X, (Y,) Z at each amplitude.

    For each amplitude ``a`` in ``steps`` the stage starts at the origin and moves by
    ``a`` along X, then Y (3-DOF stage, in air) and Z (paper Fig. 3a, b and 8), then
    returns to the origin; every position is held for ``repeat`` frames. The 2-DOF
    stage (in the cell water) has no Y.

    Returns
    -------
    StagePath
    """
    if dof not in (2, 3):
        raise ValueError(f"dof must be 2 (X-Z stage, in water) or 3 (X-Y-Z, in air); got {dof}")
    axes = [0, 1, 2] if dof == 3 else [0, 2]
    pos = [np.zeros(3)]
    for a in steps:
        p = np.zeros(3)
        for ax in axes:
            p = p.copy()
            p[ax] += float(a)
            pos.append(p)
        pos.append(np.zeros(3))
    pos = np.repeat(np.array(pos), int(repeat), axis=0)
    return StagePath(positions=pos, motion=RigidMotion(translation=_Steps(pos)), dof=dof)


# --- the cell under pressure -------------------------------------------------------


def lame_radial_displacement(
    r,
    *,
    inner_radius: float,
    outer_radius: float,
    pressure_kPa: float,
    E_MPa: float = ACRYLIC_E_MPA,
    nu: float = ACRYLIC_NU,
    ends: str = "open",
) -> np.ndarray:
    """Radial displacement (mm) of a thick-walled cylinder under internal pressure.

    :func:`stereotriax.media.lame_radial_displacement` under this module's names.

    Parameters
    ----------
    r : array_like
        Radii in the wall, mm.
    inner_radius, outer_radius : float
        ``a`` and ``b``, mm.
    pressure_kPa : float
        Internal (cell) pressure over the outside (atmospheric), kPa.
    E_MPa, nu : float
        Young's modulus (MPa) and Poisson's ratio of the wall.
    ends : {"open", "closed"}
        "open": no axial wall stress (the cell top is held by tie rods, the usual
        triaxial cell); "closed": the wall carries the pressure on the end caps,
        ``sigma_z = p a^2 / (b^2 - a^2)``.

    Notes
    -----
    Lame's solution (Timoshenko and Goodier, 1970, the paper's reference):
    ``sigma_r = A - B / r^2``, ``sigma_theta = A + B / r^2`` with
    ``A = p a^2 / (b^2 - a^2)``, ``B = p a^2 b^2 / (b^2 - a^2)``, and
    ``u = r (sigma_theta - nu (sigma_r + sigma_z)) / E``.
    """
    return np.asarray(
        media.lame_radial_displacement(
            r,
            inner_radius=inner_radius,
            outer_radius=outer_radius,
            pressure_kpa=pressure_kPa,
            youngs_modulus_mpa=E_MPa,
            poisson=nu,
            ends=ends,
        )
    )


def cell_under_pressure(
    cell: RefractiveCell,
    pressure_kPa: float,
    E_MPa: float = ACRYLIC_E_MPA,
    nu: float = ACRYLIC_NU,
    *,
    ends: str = "open",
) -> RefractiveCell:
    """The cell with its wall expanded by the cell pressure (thick-walled cylinder).

    Returns a new :class:`RefractiveCell` whose radii have grown by the Lame
    displacements at the inner and outer surfaces
    (:func:`lame_radial_displacement`); indices and axis are unchanged.

    Notes
    -----
    For the paper's cell (266 mm outer diameter, 18 mm wall), acrylic E = 3.0 GPa,
    nu = 0.37 and open ends, 400 kPa gives 0.105 mm on the outer *radius*
    (0.21 mm on the diameter) and 0.112 mm on the inner radius; closed ends give
    0.086 mm on the outer radius. The paper quotes 0.1 mm "on the outer diameter";
    Lame gives that for the radius with E = 3 GPa, or for the diameter only with
    E of about 6 GPa, stiffer than acrylic.

    Examples
    --------
    >>> c = cell_under_pressure(RefractiveCell(), 400.0)
    >>> round(c.outer_radius - 133.0, 4)
    0.1051
    """
    radii = media.lame_radii(
        cell.outer_radius,
        cell.inner_radius,
        pressure_kPa,
        youngs_modulus_mpa=E_MPa,
        poisson=nu,
        ends=ends,
    )
    return dataclasses.replace(
        cell, inner_radius=float(radii.inner), outer_radius=float(radii.outer)
    )
