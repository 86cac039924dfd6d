"""Deformations of the specimen: callables from reference to current points.

Every deformation is a callable ``deformation(xyz, t) -> xyz`` mapping reference
points (..., 3) in the world frame (mm) to their current positions at time or stage
parameter ``t`` (a scalar). Parameters given as numbers are constant; parameters
given as callables are evaluated at ``t`` (see :class:`TimeSeries` for tabulated
histories). Deformations compose with :meth:`Deformation.then` or :func:`compose`.

Strains follow the project's convention: nominal, fraction, compression positive.
Where a deformation has an analytic strain field, :meth:`Deformation.strain` returns
the axial and radial (= circumferential, the fields being axisymmetric) nominal
strain at reference heights ``Y``; where it has an analytic inverse,
:meth:`Deformation.inverse` maps current points back (the renderer uses it to look up
the membrane texture).

All fields act about the reference specimen axis, the world ``y`` axis (or the
vertical line through ``axis=(x0, z0)``), with the plane ``y = y_fixed`` (default the
bottom platen, 0) not moving vertically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import as_points, check_choice

__all__ = [
    "Barrelling",
    "Composed",
    "Deformation",
    "HomogeneousStrain",
    "Identity",
    "Lubricated",
    "RigidMotion",
    "SliceBarrelling",
    "TimeSeries",
    "compose",
    "rotation_matrix",
    "undrained_radial_strain",
]

#: Direction (theta = atan2(x, z), rad) toward the Front-Right face, where the paper's
#: specimens tended to move.
FRONT_RIGHT = -3 * math.pi / 4


def _at(param, t) -> float:
    """Evaluate a scalar parameter (number or callable of t) at ``t``."""
    return float(param(t)) if callable(param) else float(param)


def _vec_at(param, t) -> np.ndarray:
    """Evaluate a 3-vector parameter (array or callable of t) at ``t``."""
    v = np.asarray(param(t) if callable(param) else param, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"vector parameter must have shape (3,); got {v.shape}")
    return v


def undrained_radial_strain(eps_a):
    """Nominal radial strain of a uniform constant-volume cylinder.

    ``(1 - eps_a)(1 - eps_r)^2 = 1  ->  eps_r = 1 - 1/sqrt(1 - eps_a)`` (negative in
    compression: the specimen bulges). Notes: :doc:`/algorithms`, global strains with
    ``eps_v = 0``.
    """
    return 1.0 - 1.0 / np.sqrt(1.0 - np.asarray(eps_a, dtype=np.float64))


def rotation_matrix(rotvec) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle, rad), (3,) -> (3, 3).

    Notes
    -----
    Rodrigues' formula ``R = I + sin(a) K + (1 - cos(a)) K^2`` with ``K`` the cross
    product matrix of the unit axis.
    """
    w = np.asarray(rotvec, dtype=np.float64)
    a = float(np.linalg.norm(w))
    if a < 1e-300:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * (K @ K)


@dataclass(frozen=True, eq=False)
class TimeSeries:
    """A tabulated scalar history, linearly interpolated: ``f(t) = interp(t, times, values)``.

    Outside the table the end values are held.
    """

    times: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.times, dtype=np.float64)
        v = np.asarray(self.values, dtype=np.float64)
        if t.ndim != 1 or t.shape != v.shape or t.size < 1:
            raise ValueError(
                f"times and values must be 1-D of equal length; got {t.shape}, {v.shape}"
            )
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise ValueError("times and values must be finite (no NaN or inf)")
        if np.any(np.diff(t) < 0):
            raise ValueError("times must be non-decreasing")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    def __call__(self, t):
        """Interpolated value(s) at ``t``."""
        return np.interp(t, self.times, self.values)


class Deformation:
    """Base class: a map from reference points (..., 3) to current points at ``t``.

    Subclasses implement ``_apply(xyz, t)`` on a float array (..., 3), and where
    possible ``_invert`` and ``strain``.
    """

    def __call__(self, xyz, t=0.0) -> np.ndarray:
        """Current positions (..., 3) of reference points ``xyz`` (..., 3) at ``t``."""
        return self._apply(as_points("xyz", xyz, 3, allow_nan=True), t)

    def inverse(self, xyz, t=0.0) -> np.ndarray:
        """Reference positions (..., 3) of current points ``xyz`` (..., 3) at ``t``."""
        return self._invert(as_points("xyz", xyz, 3, allow_nan=True), t)

    def _apply(self, xyz, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def _invert(self, xyz, t):
        raise NotImplementedError(f"{type(self).__name__} has no analytic inverse")

    def strain(self, Y, t=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,).

        ``eps_r`` is also the circumferential strain (axisymmetric fields).
        """
        raise NotImplementedError(f"{type(self).__name__} has no analytic strain field")

    def then(self, other: Deformation) -> Composed:
        """Return this deformation followed by ``other`` (a :class:`Composed`)."""
        return compose(self, other)


def compose(*deformations: Deformation) -> Composed:
    """Apply ``deformations`` in order (the first acts on the reference points)."""
    flat: list[Deformation] = []
    for d in deformations:
        if not isinstance(d, Deformation):
            raise TypeError(f"compose expects Deformation objects; got {type(d).__name__}")
        flat.extend(d.parts if isinstance(d, Composed) else (d,))
    return Composed(parts=tuple(flat))


@dataclass(frozen=True, kw_only=True)
class Composed(Deformation):
    """Deformations applied in sequence (``parts[0]`` first).

    ``strain`` is the exact composition of nominal stretches when every part has an
    analytic strain field that does not depend on the others' height mapping (true
    for the presets here when at most one part varies with height and it comes first).
    """

    parts: tuple[Deformation, ...]

    def _apply(self, xyz, t):
        for p in self.parts:
            xyz = p._apply(xyz, t)
        return xyz

    def _invert(self, xyz, t):
        for p in reversed(self.parts):
            xyz = p._invert(xyz, t)
        return xyz

    def strain(self, Y, t=0.0):
        """Composed nominal ``(eps_a, eps_r)``: products of the parts' stretches."""
        Y = np.asarray(Y, dtype=np.float64)
        sa = np.ones(Y.shape)
        sr = np.ones(Y.shape)
        for k, p in enumerate(self.parts):
            ea, er = p.strain(Y, t)
            if k > 0 and (np.ptp(ea) > 0 or np.ptp(er) > 0):
                raise NotImplementedError(
                    "Composed.strain: only the first part may vary with height"
                )
            sa = sa * (1 - ea)
            sr = sr * (1 - er)
        return 1 - sa, 1 - sr


@dataclass(frozen=True, kw_only=True)
class Identity(Deformation):
    """No deformation."""

    def _apply(self, xyz, t):
        return xyz.copy()

    def _invert(self, xyz, t):
        return xyz.copy()

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        z = np.zeros(np.shape(Y))
        return z, z.copy()


@dataclass(frozen=True, kw_only=True)
class RigidMotion(Deformation):
    """Rigid translation and rotation: ``x' = R(t) (x - centre) + centre + T(t)``.

    Parameters
    ----------
    translation : (3,) array_like or callable t -> (3,)
        Translation, mm.
    rotation : (3,) array_like or callable t -> (3,)
        Rotation vector (unit axis times angle, rad), about ``centre``.
    centre : (3,) array_like
        Fixed point of the rotation, mm.
    """

    translation: object = (0.0, 0.0, 0.0)
    rotation: object = (0.0, 0.0, 0.0)
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("translation", "rotation"):
            v = getattr(self, name)
            if not callable(v):
                object.__setattr__(self, name, tuple(_vec_at(v, 0.0)))
        object.__setattr__(self, "centre", tuple(_vec_at(self.centre, 0.0)))

    def matrix(self, t=0.0) -> np.ndarray:
        """Rotation matrix (3, 3) at ``t``."""
        return rotation_matrix(_vec_at(self.rotation, t))

    def _apply(self, xyz, t):
        c = np.asarray(self.centre)
        return (xyz - c) @ self.matrix(t).T + c + _vec_at(self.translation, t)

    def _invert(self, xyz, t):
        c = np.asarray(self.centre)
        return (xyz - c - _vec_at(self.translation, t)) @ self.matrix(t) + c

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        z = np.zeros(np.shape(Y))
        return z, z.copy()


@dataclass(frozen=True, kw_only=True)
class _Axisymmetric(Deformation):
    """Shared frame of the axisymmetric presets: axis ``(x0, z0)``, fixed height."""

    y_fixed: float = 0.0
    axis: tuple[float, float] = (0.0, 0.0)

    def _split(self, xyz):
        x0, z0 = self.axis
        return xyz[..., 0] - x0, xyz[..., 1], xyz[..., 2] - z0

    def _join(self, dx, y, dz):
        x0, z0 = self.axis
        return np.stack([dx + x0, y, dz + z0], axis=-1)


@dataclass(frozen=True, kw_only=True)
class HomogeneousStrain(_Axisymmetric):
    """Uniform axial and radial strain about the axis.

    ``y' = y_fixed + (y - y_fixed)(1 - eps_a)``, ``r' = r (1 - eps_r)``.

    Parameters
    ----------
    eps_a : float or callable t -> float
        Nominal axial strain, compression positive.
    eps_r : float, callable or None
        Nominal radial strain, compression positive; None: constant volume,
        ``eps_r = 1 - 1/sqrt(1 - eps_a)``.
    y_fixed : float
        Height that does not move (bottom platen 0).
    axis : (x0, z0)
        Position of the axis, mm.
    """

    eps_a: object = 0.0
    eps_r: object = None

    def strains_at(self, t=0.0) -> tuple[float, float]:
        """``(eps_a, eps_r)`` at ``t``."""
        ea = _at(self.eps_a, t)
        er = float(undrained_radial_strain(ea)) if self.eps_r is None else _at(self.eps_r, t)
        return ea, er

    def volumetric_strain(self, t=0.0) -> float:
        """``eps_v = 1 - (1 - eps_a)(1 - eps_r)^2`` at ``t``."""
        ea, er = self.strains_at(t)
        return 1 - (1 - ea) * (1 - er) ** 2

    def _apply(self, xyz, t):
        ea, er = self.strains_at(t)
        dx, y, dz = self._split(xyz)
        yf = self.y_fixed
        return self._join(dx * (1 - er), yf + (y - yf) * (1 - ea), dz * (1 - er))

    def _invert(self, xyz, t):
        ea, er = self.strains_at(t)
        dx, y, dz = self._split(xyz)
        yf = self.y_fixed
        return self._join(dx / (1 - er), yf + (y - yf) / (1 - ea), dz / (1 - er))

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        ea, er = self.strains_at(t)
        shape = np.shape(Y)
        return np.full(shape, ea), np.full(shape, er)


#: Shape functions of the barrelling profile: f(xi), mean of f, mean of f^2 on [0, 1],
#: and the integral F(xi) = int_0^xi f.
_SHAPES = {
    "sine": (lambda xi: np.sin(np.pi * xi), 2 / math.pi, 0.5),
    "parabolic": (lambda xi: 4 * xi * (1 - xi), 2 / 3, 8 / 15),
}
_INTEGRALS = {
    "sine": lambda xi: (1 - np.cos(np.pi * xi)) / np.pi,
    "parabolic": lambda xi: 2 * xi**2 - 4 * xi**3 / 3,
}


@dataclass(frozen=True, kw_only=True)
class _EndRestrained(_Axisymmetric):
    """Shared fields and checks of the end-restrained presets (see :class:`Barrelling`)."""

    eps_a: object = 0.0
    eps_v: object = 0.0
    height: float = 150.0
    end_ratio: float = 0.0
    shape: str = "sine"

    def __post_init__(self):
        check_choice("shape", self.shape, _SHAPES)
        if not (0 <= self.end_ratio < 1):
            raise ValueError(f"end_ratio must be in [0, 1); got {self.end_ratio!r}")
        if self.height <= 0:
            raise ValueError(f"height must be positive (mm); got {self.height!r}")


@dataclass(frozen=True, kw_only=True)
class Barrelling(_EndRestrained):
    """End-restrained (non-lubricated) barrelling.

    Uniform axial strain, ``y' = y_fixed + (y - y_fixed)(1 - eps_a)``, and a radial
    expansion that dies away toward the platens::

        r' = r (1 + w(Y)),   w(Y) = w_mid * (end_ratio + (1 - end_ratio) * f(xi)),
        xi = clip((Y - y_fixed) / height, 0, 1),

    with ``f(xi) = sin(pi xi)`` (``shape="sine"``) or ``4 xi (1 - xi)``
    (``"parabolic"``), so ``w = end_ratio * w_mid`` at the platens and ``w_mid`` at
    mid-height. ``w_mid`` is fixed by the volume: with
    ``g = end_ratio + (1 - end_ratio) f``, ``M1 = mean(g)``, ``M2 = mean(g^2)`` over
    the height and ``k = (1 - eps_v) / (1 - eps_a)``,
    ``(1 - eps_a) mean((1 + w)^2) = 1 - eps_v`` gives
    ``M2 w_mid^2 + 2 M1 w_mid + 1 - k = 0``, solved as
    ``w_mid = (k - 1) / (M1 + sqrt(M1^2 + M2 (k - 1)))``.
    The nominal radial (and circumferential) strain is ``eps_r(Y) = -w(Y)``.

    Parameters
    ----------
    eps_a : float or callable
        Nominal axial strain, compression positive.
    eps_v : float or callable
        Volumetric strain, compression positive (0: undrained).
    height : float
        Reference height of the specimen, mm.
    end_ratio : float
        ``w(platen) / w(mid-height)`` in [0, 1): 0 is full end restraint.
    shape : {"sine", "parabolic"}
    """

    def _moments(self):
        _, m1, m2 = _SHAPES[self.shape]
        rho = self.end_ratio
        M1 = rho + (1 - rho) * m1
        M2 = rho**2 + 2 * rho * (1 - rho) * m1 + (1 - rho) ** 2 * m2
        return M1, M2

    def mid_height_expansion(self, t=0.0) -> float:
        """``w_mid`` at ``t`` (radial expansion at mid-height, fraction)."""
        ea = _at(self.eps_a, t)
        ev = _at(self.eps_v, t)
        M1, M2 = self._moments()
        km1 = (1 - ev) / (1 - ea) - 1
        disc = M1**2 + M2 * km1
        if disc < 0:
            raise ValueError(f"Barrelling: no real profile for eps_a={ea}, eps_v={ev}")
        return km1 / (M1 + math.sqrt(disc))

    def radial_profile(self, Y, t=0.0) -> np.ndarray:
        """Radial expansion ``w(Y) = r'/r - 1`` at reference heights ``Y`` (...,)."""
        f = _SHAPES[self.shape][0]
        xi = np.clip((np.asarray(Y, dtype=np.float64) - self.y_fixed) / self.height, 0, 1)
        rho = self.end_ratio
        return self.mid_height_expansion(t) * (rho + (1 - rho) * f(xi))

    def _apply(self, xyz, t):
        ea = _at(self.eps_a, t)
        dx, y, dz = self._split(xyz)
        s = 1 + self.radial_profile(y, t)
        yf = self.y_fixed
        return self._join(dx * s, yf + (y - yf) * (1 - ea), dz * s)

    def _invert(self, xyz, t):
        ea = _at(self.eps_a, t)
        dx, y, dz = self._split(xyz)
        yf = self.y_fixed
        Y = yf + (y - yf) / (1 - ea)
        s = 1 + self.radial_profile(Y, t)
        return self._join(dx / s, Y, dz / s)

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        er = -self.radial_profile(Y, t)
        return np.full(er.shape, _at(self.eps_a, t)), er


@dataclass(frozen=True, kw_only=True)
class SliceBarrelling(_EndRestrained):
    """End-restrained barrelling with the axial strain concentrated at mid-height.

    The local nominal axial strain varies with the reference height and each
    horizontal slice keeps its own volume share::

        e_a(Y) = eps_a g(xi) / M1,   g = end_ratio + (1 - end_ratio) f(xi),
        y'(Y)  = Y - eps_a H (end_ratio xi + (1 - end_ratio) F(xi)) / M1,
        r'/r   = sqrt((1 - eps_v) / (1 - e_a(Y))),

    with ``xi = (Y - y_fixed) / H``, ``f`` as :class:`Barrelling`, ``F`` its integral
    and ``M1 = mean(g)``, so the specimen shortens by exactly ``eps_a H`` and its
    volume changes by exactly ``eps_v``. With ``end_ratio = 0`` the ends neither
    shorten nor expand (full restraint). This reproduces the paper's observation
    that without lubrication the middle third strains more than the whole height
    (Table 3: ``E_u,sec`` over ``H/3`` below that over ``H``).

    Parameters
    ----------
    eps_a : float or callable
        Mean nominal axial strain over the height, compression positive.
    eps_v : float or callable
        Volumetric strain (0: undrained).
    height : float
        Reference height, mm.
    end_ratio : float
        ``e_a(platen) / e_a(mid-height)`` in [0, 1).
    shape : {"sine", "parabolic"}
    """

    def _m1(self):
        return self.end_ratio + (1 - self.end_ratio) * _SHAPES[self.shape][1]

    def axial_profile(self, Y, t=0.0) -> np.ndarray:
        """Local nominal axial strain ``e_a(Y)`` at reference heights ``Y`` (...,)."""
        f = _SHAPES[self.shape][0]
        xi = np.clip((np.asarray(Y, dtype=np.float64) - self.y_fixed) / self.height, 0, 1)
        g = self.end_ratio + (1 - self.end_ratio) * f(xi)
        return _at(self.eps_a, t) / self._m1() * g

    def radial_profile(self, Y, t=0.0) -> np.ndarray:
        """Radial expansion ``w(Y) = r'/r - 1`` at reference heights ``Y`` (...,)."""
        ev = _at(self.eps_v, t)
        return np.sqrt((1 - ev) / (1 - self.axial_profile(Y, t))) - 1

    def _height_map(self, Y, t):
        """Current height of reference height ``Y`` (inside the specimen)."""
        rel = np.asarray(Y, dtype=np.float64) - self.y_fixed
        xi = np.clip(rel / self.height, 0, 1)
        rho = self.end_ratio
        G = rho * xi + (1 - rho) * _INTEGRALS[self.shape](xi)
        ea = _at(self.eps_a, t)  # outside [0, H]: G is constant, a rigid shift
        return self.y_fixed + rel - ea / self._m1() * self.height * G

    def _apply(self, xyz, t):
        dx, y, dz = self._split(xyz)
        s = 1 + self.radial_profile(y, t)
        return self._join(dx * s, self._height_map(y, t), dz * s)

    def _invert(self, xyz, t):
        dx, y, dz = self._split(xyz)
        ea = _at(self.eps_a, t)
        Y = self.y_fixed + (y - self.y_fixed) / (1 - ea)  # start: uniform strain
        for _ in range(60):  # Newton on y'(Y) = y; dy'/dY = 1 - e_a(Y) > 0
            step = (self._height_map(Y, t) - y) / (1 - self.axial_profile(Y, t))
            Y = Y - step
            if np.all(np.abs(step[np.isfinite(step)]) < 1e-12):
                break
        s = 1 + self.radial_profile(Y, t)
        return self._join(dx / s, Y, dz / s)

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        return self.axial_profile(Y, t), -self.radial_profile(Y, t)


@dataclass(frozen=True, kw_only=True)
class Lubricated(_Axisymmetric):
    """Lubricated ends: uniform strain plus a sideways drift of the whole specimen.

    ``x' = HomogeneousStrain(eps_a, eps_r)(x) + drift * eps_a(t) * (sin a, 0, cos a)``
    with ``a = drift_angle``: the axis translates linearly with axial strain, as the
    paper observed (its specimens moved toward the Front-Right face, the default
    direction ``a = -3 pi / 4``).

    Parameters
    ----------
    eps_a, eps_r : as :class:`HomogeneousStrain` (``eps_r=None``: constant volume).
    drift : float
        Axis translation per unit axial strain, mm (e.g. 10 mm gives 1.5 mm at 15 %).
    drift_angle : float
        Direction of the drift, ``theta = atan2(x, z)``, rad.
    """

    eps_a: object = 0.0
    eps_r: object = None
    drift: float = 10.0
    drift_angle: float = FRONT_RIGHT

    def _uniform(self) -> HomogeneousStrain:
        return HomogeneousStrain(
            eps_a=self.eps_a, eps_r=self.eps_r, y_fixed=self.y_fixed, axis=self.axis
        )

    def drift_vector(self, t=0.0) -> np.ndarray:
        """Axis translation (3,) at ``t``, mm."""
        d = self.drift * _at(self.eps_a, t)
        return d * np.array([math.sin(self.drift_angle), 0.0, math.cos(self.drift_angle)])

    def _apply(self, xyz, t):
        return self._uniform()._apply(xyz, t) + self.drift_vector(t)

    def _invert(self, xyz, t):
        return self._uniform()._invert(xyz - self.drift_vector(t), t)

    def strain(self, Y, t=0.0):
        """Analytic nominal ``(eps_a, eps_r)`` at reference heights ``Y`` (...,)."""
        return self._uniform().strain(Y, t)
