"""Parameters of the systematic part: cameras, cell, tolerances, and their generators."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from stereotriax.camera import PinholeCamera
from stereotriax.refraction import _local_basis

log = logging.getLogger(__name__)

#: The camera parameters a covariance may name: intrinsics, OpenCV's distortion, the
#: rotation vector and the translation (those of :meth:`PinholeCamera.refine`).
CAMERA_PARAMETERS = (
    "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "rx", "ry", "rz", "tx", "ty", "tz",
)  # fmt: skip
#: The cell parameters a covariance may name: the radii (mm), the indices, and the axis:
#: its point's ``x``, ``z`` (mm) and its direction's ``x``, ``z`` components (tilt, rad).
CELL_PARAMETERS = (
    "outer_radius", "inner_radius", "n_air", "n_wall", "n_water",
    "axis_x", "axis_z", "tilt_x", "tilt_z",
)  # fmt: skip
_DIST = ("k1", "k2", "p1", "p2", "k3")


# --- parameters -------------------------------------------------------------------------


def _check_names(names, valid, what) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    bad = [n for n in names if n not in valid]
    if bad or len(set(names)) != len(names):
        raise ValueError(
            f"{what} parameter names must be distinct names from {list(valid)}; got {list(names)}"
        )
    return names


def camera_vector(camera: PinholeCamera, names: Sequence[str]) -> np.ndarray:
    """The values of a camera's parameters ``names`` (:data:`CAMERA_PARAMETERS`), ``(p,)``."""
    names = _check_names(names, CAMERA_PARAMETERS, "camera")
    dist = np.zeros(5)
    if camera.dist is not None:
        dist[: camera.dist.size] = camera.dist
    rv = Rotation.from_matrix(camera.R).as_rotvec()
    table = {
        "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
        **dict(zip(_DIST, dist, strict=True)),
        "rx": rv[0], "ry": rv[1], "rz": rv[2], "tx": camera.t[0], "ty": camera.t[1],
        "tz": camera.t[2],
    }  # fmt: skip
    return np.array([table[n] for n in names], dtype=np.float64)


def camera_from_vector(camera: PinholeCamera, names: Sequence[str], x) -> PinholeCamera:
    """``camera`` with its parameters ``names`` set to ``x`` (the others kept)."""
    names = _check_names(names, CAMERA_PARAMETERS, "camera")
    x = np.asarray(x, dtype=np.float64).reshape(len(names))
    vals = dict(zip(CAMERA_PARAMETERS, camera_vector(camera, CAMERA_PARAMETERS), strict=True))
    vals.update(zip(names, x, strict=True))
    dist = np.array([vals[k] for k in _DIST])
    if camera.dist is None and not dist.any():
        dist = None
    rot = Rotation.from_rotvec([vals["rx"], vals["ry"], vals["rz"]]).as_matrix()
    return dataclasses.replace(
        camera, fx=vals["fx"], fy=vals["fy"], cx=vals["cx"], cy=vals["cy"], R=rot,
        t=[vals["tx"], vals["ty"], vals["tz"]], dist=dist,
    )  # fmt: skip


def cell_from_vector(cell, names: Sequence[str], dx):
    """``cell`` (a RefractiveCell) with its parameters ``names`` moved by ``dx``."""
    names = _check_names(names, CELL_PARAMETERS, "cell")
    dx = np.asarray(dx, dtype=np.float64).reshape(len(names))
    change = {}
    point = np.array(cell.axis_point, dtype=np.float64)
    direction = np.array(cell.axis_direction, dtype=np.float64)
    for name, d in zip(names, dx, strict=True):
        if name in ("axis_x", "axis_z"):
            point["xyz".index(name[-1])] += d
        elif name in ("tilt_x", "tilt_z"):
            direction["xyz".index(name[-1])] += d
        else:
            change[name] = getattr(cell, name) + d
    return dataclasses.replace(
        cell, axis_point=tuple(point), axis_direction=tuple(direction), **change
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class ParameterCovariance:
    """The covariance of named parameters, a systematic input.

    Parameters
    ----------
    names : tuple of str
        The parameters (e.g. :data:`CELL_PARAMETERS`).
    covariance : (p, p) array_like
        Their covariance, in their units squared; symmetric, positive semi-definite.

    Examples
    --------
    >>> c = ParameterCovariance.from_standard_errors({"outer_radius": 0.2, "n_water": 0.002})
    >>> c.names, np.sqrt(np.diag(c.covariance)).tolist()
    (('outer_radius', 'n_water'), [0.2, 0.002])
    """

    names: tuple[str, ...]
    covariance: np.ndarray

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        cov = np.array(self.covariance, dtype=np.float64)
        if cov.shape != (len(names), len(names)):
            raise ValueError(
                f"covariance must be ({len(names)}, {len(names)}) for names {list(names)}; "
                f"got {cov.shape}"
            )
        if not np.isfinite(cov).all() or not np.allclose(cov, cov.T, rtol=1e-9, atol=0):
            raise ValueError("covariance must be finite and symmetric")
        if len(names) and np.linalg.eigvalsh(cov).min() < -1e-9 * max(np.abs(cov).max(), 1e-300):
            raise ValueError("covariance must be positive semi-definite")
        cov.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "covariance", cov)

    @classmethod
    def from_standard_errors(cls, errors: Mapping[str, float]) -> ParameterCovariance:
        """Independent parameters of the given standard uncertainties."""
        se = [float(v) for v in errors.values()]
        if not all(math.isfinite(v) and v >= 0 for v in se):
            raise ValueError(f"standard uncertainties must be finite and >= 0; got {dict(errors)}")
        return cls(names=tuple(errors), covariance=np.diag(np.square(se)))

    def generators(self) -> np.ndarray:
        """``(g, p)`` independent unit-variance directions ``v`` with ``sum v v^T = cov``."""
        if not self.names:
            return np.zeros((0, 0))
        w, v = np.linalg.eigh(self.covariance)
        keep = w > 1e-12 * max(w.max(), 1e-300)
        return (v[:, keep] * np.sqrt(w[keep])).T

    def to_dict(self) -> dict:
        """JSON-ready ``{"names": [...], "covariance": [[...]]}``."""
        return {"names": list(self.names), "covariance": self.covariance.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping) -> ParameterCovariance:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(names=tuple(d["names"]), covariance=np.asarray(d["covariance"], float))
        except KeyError as exc:
            raise ValueError(
                f"a parameter covariance needs 'names' and 'covariance'; got {d}"
            ) from exc


# --- the calibration's covariance ---------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class CalibrationCovariance:
    """What a camera's calibration leaves uncertain (:func:`calibration_covariance`).

    Attributes
    ----------
    parameters : ParameterCovariance
        The fitted parameters' covariance from the refinement's Jacobian and residuals.
    print_scale : (p,) ndarray
        Their change per unit relative error of the sheet's print scale (the sheet
        printed ``1 + s`` times its nominal size): a sensitivity, multiplied by the
        stated tolerance at run time.
    dot_diameter : (p,) ndarray
        Their change per mm of error in the sheet's dot diameter (the eccentricity
        model's input); zeros without the eccentricity correction.
    """

    parameters: ParameterCovariance
    print_scale: np.ndarray
    dot_diameter: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready form (stored in the cameras file's calibration facts)."""
        return {
            **self.parameters.to_dict(),
            "print_scale_sensitivity": [float(v) for v in self.print_scale],
            "dot_diameter_sensitivity": [float(v) for v in self.dot_diameter],
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> CalibrationCovariance:
        """Inverse of :meth:`to_dict`."""
        par = ParameterCovariance.from_dict(d)
        p = len(par.names)
        out = {}
        for key in ("print_scale_sensitivity", "dot_diameter_sensitivity"):
            v = np.asarray(d.get(key, np.zeros(p)), dtype=np.float64)
            if v.shape != (p,):
                raise ValueError(f"{key} must have {p} values (one per parameter); got {v.shape}")
            out[key.removesuffix("_sensitivity")] = v
        return cls(parameters=par, **out)


def sheet_scale_derivative(xyz, rc) -> np.ndarray:
    """``d xyz / d s`` (n, 3) of a wrapped sheet's dots printed ``1 + s`` times too large.

    The dots lie on a cylinder about the world ``y`` axis at angle
    ``theta = theta0 + col a`` and height ``y = y0 + row b`` (``rc (n, 2)`` their
    ``(row, col)``); a print scale error stretches the arcs and heights about the
    reference dot (row 0, col 0): ``d theta / d s = col a``, ``d y / d s = row b``.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    rc = np.asarray(rc, dtype=np.float64)
    radius = np.hypot(xyz[:, 0], xyz[:, 2])
    ux, uz = xyz[:, 0] / radius, xyz[:, 2] / radius
    mx, mz = ux.mean(), uz.mean()
    rel = np.arctan2(ux * mz - uz * mx, ux * mx + uz * mz)  # from the mean direction: no wrap
    a = np.polyfit(rc[:, 1], rel, 1)[0] if np.ptp(rc[:, 1]) > 0 else 0.0
    b = np.polyfit(rc[:, 0], xyz[:, 1], 1)[0] if np.ptp(rc[:, 0]) > 0 else 0.0
    dth = rc[:, 1] * a
    return np.stack([radius * uz * dth, rc[:, 0] * b, -radius * ux * dth], axis=1)


def calibration_covariance(
    camera: PinholeCamera,
    uv,
    xyz,
    *,
    names: Sequence[str],
    bias=None,
    scale_derivative=None,
    bias_diameter_derivative=None,
) -> CalibrationCovariance:
    """The covariance of a calibrated camera's parameters, and its sensitivities.

    Parameters
    ----------
    camera : PinholeCamera
        The fitted camera.
    uv, xyz : (n, 2), (n, 3)
        The points of the fit: measured pixels and the sheet's coordinates (mm).
    names : sequence of str
        The fitted parameters (:data:`CAMERA_PARAMETERS`), e.g. ``("fx", "fy", "cx",
        "cy", "rx", "ry", "rz", "tx", "ty", "tz")``.
    bias : (n, 2), optional
        The model's predicted offset of each measured centroid (the eccentricity), so
        that the residual is ``project(xyz) + bias - uv``.
    scale_derivative : (n, 3), optional
        ``d xyz / d s`` of the print scale (:func:`sheet_scale_derivative`).
    bias_diameter_derivative : (n, 2), optional
        ``d bias / d D`` (pixel per mm of dot diameter).

    Returns
    -------
    CalibrationCovariance

    Notes
    -----
    Gauss-Newton at the solution: ``Cov = s^2 (J^T J)^-1`` with ``J`` the Jacobian of
    the reprojection residuals (central differences) and ``s^2 = sum r^2 / (2 n - p)``
    (the residuals' own scatter: the dots' centroid errors as the fit saw them); a
    change ``dr`` of the residuals (print scale, dot diameter) moves the solution by
    ``-(J^T J)^-1 J^T dr``. :doc:`/uncertainty`, "The calibration".
    """
    names = _check_names(names, CAMERA_PARAMETERS, "camera")
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    bias = np.zeros_like(uv) if bias is None else np.asarray(bias, dtype=np.float64)
    x0 = camera_vector(camera, names)

    def resid(x, pts=xyz):
        return (camera_from_vector(camera, names, x).project(pts) + bias - uv).ravel()

    r = resid(x0)
    jac = np.empty((r.size, x0.size))
    for j in range(x0.size):
        h = 1e-6 * max(abs(x0[j]), 1e-2)
        e = np.zeros_like(x0)
        e[j] = h
        jac[:, j] = (resid(x0 + e) - resid(x0 - e)) / (2 * h)
    dof = r.size - x0.size
    if dof <= 0:
        raise ValueError(f"{uv.shape[0]} points cannot determine {x0.size} parameters")
    jtj_inv = np.linalg.pinv(jac.T @ jac)
    cov = jtj_inv * float(r @ r) / dof
    cov = 0.5 * (cov + cov.T)

    def move(dr):
        return -jtj_inv @ (jac.T @ dr)

    scale = np.zeros(x0.size)
    if scale_derivative is not None:
        h = 1e-4
        dxyz = np.asarray(scale_derivative, dtype=np.float64)
        scale = move((resid(x0, xyz + h * dxyz) - resid(x0, xyz - h * dxyz)) / (2 * h))
    diam = np.zeros(x0.size)
    if bias_diameter_derivative is not None:
        diam = move(np.asarray(bias_diameter_derivative, dtype=np.float64).ravel())
    return CalibrationCovariance(
        parameters=ParameterCovariance(names=names, covariance=cov),
        print_scale=scale,
        dot_diameter=diam,
    )


# --- the systematic inputs and their generators --------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class SystematicInputs:
    """Everything the systematic part is made of, for one test.

    Parameters
    ----------
    cameras : mapping of str to CalibrationCovariance
        Per camera, from its calibration (the cameras file's facts); a camera without
        one contributes no calibration error (said in the results' attributes).
    print_scale : float
        Standard uncertainty of the calibration sheet's print scale, relative (e.g.
        0.001 for 0.1 %); one error for every camera calibrated on that sheet.
    sheet_dot_diameter : float
        Standard uncertainty of the sheet's printed dot diameter, mm (the eccentricity
        model's input in the calibration).
    cell : ParameterCovariance, optional
        The cell's parameters (:data:`CELL_PARAMETERS`): stated tolerances, or the
        standard errors of a self-calibration.
    dot_diameter : float
        Standard uncertainty of the membrane's dot diameter, mm (the eccentricity
        correction of the first frame, ``Test(dot_diameter=...)``).
    cells : mapping of str to ParameterCovariance
        Per face name, its cell's covariance in place of ``cell`` (the cell's pose
        refined from the first frame, :meth:`with_cell_fits`); faces given the same
        object share one cell error.
    """

    cameras: Mapping[str, CalibrationCovariance] = dataclasses.field(default_factory=dict)
    print_scale: float = 0.0
    sheet_dot_diameter: float = 0.0
    cell: ParameterCovariance | None = None
    dot_diameter: float = 0.0
    cells: Mapping[str, ParameterCovariance] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        for name in ("print_scale", "sheet_dot_diameter", "dot_diameter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v >= 0
            ):
                raise ValueError(f"{name} must be a standard uncertainty >= 0; got {v!r}")
        if self.cell is not None:
            if not isinstance(self.cell, ParameterCovariance):
                raise TypeError(
                    f"cell must be a ParameterCovariance; got {type(self.cell).__name__}"
                )
            _check_names(self.cell.names, CELL_PARAMETERS, "cell")
        for face, c in dict(self.cells).items():
            if not isinstance(c, ParameterCovariance):
                raise TypeError(
                    f"cells[{face!r}] must be a ParameterCovariance; got {type(c).__name__}"
                )
            _check_names(c.names, CELL_PARAMETERS, f"cells[{face!r}]")
        object.__setattr__(self, "cameras", dict(self.cameras))
        object.__setattr__(self, "cells", dict(self.cells))

    def with_cell_fits(self, fits: Mapping) -> SystematicInputs:
        """These inputs with each refined cell's covariance from its fit.

        ``fits``: by face name, a :class:`stereotriax.cellfit.CellFit` (None: the face's
        cell was not refined and keeps ``cell``). Faces sharing one fit share one cell
        error (:func:`cell_fit_covariance`, with ``cell``'s other parameters).
        """
        by_fit, cells = {}, dict(self.cells)
        for face, fit in fits.items():
            if fit is not None:
                if id(fit) not in by_fit:
                    by_fit[id(fit)] = cell_fit_covariance(fit, self.cell)
                cells[face] = by_fit[id(fit)]
        return dataclasses.replace(self, cells=cells)

    @classmethod
    def of(cls, value) -> SystematicInputs | None:
        """``Test(uncertainty=...)``'s value as inputs, or None for False (off).

        True: the random part and no stated systematic input; inputs: as given.
        """
        if value is None or value is False:
            return None
        if value is True:
            return cls()
        if not isinstance(value, cls):
            raise TypeError(
                "uncertainty must be True, False or a stereotriax.uncertainty.SystematicInputs; "
                f"got {type(value).__name__}"
            )
        return value


@dataclass(frozen=True, eq=False)
class Generator:
    """One independent unit-variance direction of the systematic error.

    ``label`` says what it is (``"calibration front_left #3"``, ``"print scale"``...);
    ``cameras`` maps a camera name to its parameter change (``names``, ``dx``) at one
    standard deviation, ``cell`` the cell's (``names``, ``dx``) or None, ``pixels`` the
    membrane dot diameter's change (mm) at one standard deviation (0: none).
    """

    label: str
    cameras: dict
    cell: tuple | None = None
    pixels: float = 0.0
    faces: tuple | None = None  # the faces whose cell it moves; None: every face


def generators(camera_names: Sequence[str], inputs: SystematicInputs, *, cell_faces=()):
    """The generators of the systematic error (:class:`Generator` list).

    ``cell_faces``: the names of the faces that look through a cell.
    """
    out = []
    for name in camera_names:
        cc = inputs.cameras.get(name)
        if cc is None:
            continue
        names = cc.parameters.names
        for k, v in enumerate(cc.parameters.generators()):
            out.append(Generator(f"calibration {name} #{k}", {name: (names, v)}))
    shared = (
        ("print scale", inputs.print_scale, "print_scale"),
        ("sheet dot diameter", inputs.sheet_dot_diameter, "dot_diameter"),
    )
    for label, sd, attr in shared:
        if sd > 0:
            moves = {
                n: (c.parameters.names, sd * getattr(c, attr))
                for n, c in inputs.cameras.items()
                if n in camera_names and np.any(getattr(c, attr))
            }
            if moves:
                out.append(Generator(label, moves))
    cell_faces = tuple(cell_faces)
    typed = tuple(f for f in cell_faces if f not in inputs.cells)
    if inputs.cell is not None and typed:
        for k, v in enumerate(inputs.cell.generators()):
            out.append(Generator(f"cell #{k}", {}, cell=(inputs.cell.names, v), faces=typed))
    groups: dict = {}
    for f in cell_faces:
        if f in inputs.cells:
            groups.setdefault(id(inputs.cells[f]), []).append(f)
    for members in groups.values():
        c = inputs.cells[members[0]]
        for k, v in enumerate(c.generators()):
            label = f"cell fitted by {'+'.join(members)} #{k}"
            out.append(Generator(label, {}, cell=(c.names, v), faces=tuple(members)))
    if inputs.dot_diameter > 0:
        out.append(Generator("membrane dot diameter", {}, pixels=inputs.dot_diameter))
    return out


#: The cell's pose parameters that a self-calibration refines, as named here.
POSE_PARAMETERS = ("axis_x", "axis_z", "tilt_x", "tilt_z")


def cell_fit_covariance(fit, stated: ParameterCovariance | None = None):
    """The covariance of a refined cell's parameters: its pose's from the fit.

    Parameters
    ----------
    fit : stereotriax.cellfit.CellFit
        The cell's pose refined from the first frame: its ``covariance`` over
        ``offset_x, offset_z`` (mm, along the nominal axis's local ``x``, ``z`` at the
        reference height) and ``tilt_x, tilt_z`` (degree), and its
        ``index_sensitivity`` (each refined parameter's move per unit error of the
        typed water index, at the refined pose).
    stated : ParameterCovariance, optional
        The user's tolerances of the typed cell (:data:`CELL_PARAMETERS`); its pose
        parameters give way to the fit's, the others (radii, indices) are kept.

    Returns
    -------
    ParameterCovariance
        Over the stated non-pose parameters and :data:`POSE_PARAMETERS`. The pose's
        error is the fit's, mapped to the axis point's ``x``, ``z`` (mm) and the
        direction's ``x``, ``z`` (rad); a stated water index error also moves the
        refined pose as the fit would have moved it (the fit absorbs part of an index
        error into the pose, and the two errors are correlated).

    Notes
    -----
    With ``p`` the stated non-pose parameters (covariance ``S``), ``C`` the fit's and
    ``M`` the map from the fit's pose to :data:`POSE_PARAMETERS`, the covariance is
    ``A diag(S, C) A^T`` with ``A = [[I, 0], [M b e^T, M]]``, ``b`` the fit's
    ``index_sensitivity`` (zero for a held parameter) and ``e`` the
    indicator of ``n_water`` in ``p`` (:doc:`/uncertainty`, "The cell").
    """
    if stated is None:
        stated = ParameterCovariance(names=(), covariance=np.zeros((0, 0)))
    keep = [i for i, n in enumerate(stated.names) if n not in POSE_PARAMETERS]
    dropped = [n for n in stated.names if n in POSE_PARAMETERS]
    if dropped:
        log.info("the cell's stated %s give way to the fit's standard errors", dropped)
    names = tuple(stated.names[i] for i in keep) + POSE_PARAMETERS
    s_cov = stated.covariance[np.ix_(keep, keep)]
    d0 = np.asarray(fit.nominal.axis_direction, dtype=np.float64)
    basis = _local_basis(d0 / np.linalg.norm(d0), 1)
    e1, e2 = basis[0], basis[2]  # the fit's local x and z
    order = ("offset_x", "offset_z", "tilt_x", "tilt_z")
    theta = np.array([fit.values[p] for p in order])
    k = np.radians(1.0) / np.cos(np.radians(theta[2:])) ** 2  # d tan(t) / d degree
    m = np.zeros((4, 4))
    m[:2, :2] = [[e1[0], e2[0]], [e1[2], e2[2]]]
    m[2:, 2:] = [[k[0] * e1[0], k[1] * e2[0]], [k[0] * e1[2], k[1] * e2[2]]]
    n = len(keep)
    a = np.zeros((n + 4, n + 4))
    a[:n, :n] = np.eye(n)
    a[n:, n:] = m
    b = np.array([0.0 if p in fit.held else fit.index_sensitivity[p] for p in order])
    if "n_water" in names[:n]:
        a[n:, names.index("n_water")] = m @ b
    cov0 = np.zeros((n + 4, n + 4))
    cov0[:n, :n] = s_cov
    cov0[n:, n:] = np.asarray(fit.covariance, dtype=np.float64)
    cov = a @ cov0 @ a.T
    return ParameterCovariance(names=names, covariance=0.5 * (cov + cov.T))
