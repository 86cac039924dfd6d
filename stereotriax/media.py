"""The optical and elastic media of the triaxial cell: water, acrylic, air, the wall.

The measurement needs what the cell's media do when the laboratory changes: the
refractive index of the cell water at its temperature, that of the acrylic wall and
of the air, and the wall's radii under the cell pressure. Each function here is a
published formulation, vectorised over its array arguments (they broadcast), with
its range of validity checked:

* :func:`water_density`: pure, air-free water at 101.325 kPa from its temperature
  (Tanaka et al., 2001, the CIPM formula), 0-40 degC;
* :func:`water_index`: the IAPWS formulation of the refractive index of water
  (IAPWS R9-97; Harvey, Gallagher and Levelt Sengers, 1998) from temperature,
  density and wavelength;
* :func:`air_index`: dry air (Edlen's formula as revised by Birch and Downs, 1993);
* :func:`acrylic_index`: PMMA by the Sellmeier formula of Sultanova et al. (2009);
* :func:`lame_radii` and :func:`lame_radial_displacement`: the thick-walled
  cylinder under internal pressure (Lame; Timoshenko and Goodier, 1970).

Indices are given relative to the laboratory's air by default (``relative_to="air"``):
the cell model (:class:`~stereotriax.refraction.RefractiveCell`) takes the index of
air as 1.00, handbook indices of liquids and plastics are measured against air, and
only ratios of indices enter Snell's law. ``relative_to="vacuum"`` gives absolute
indices (what IAPWS tabulates).

This module imports nothing of the package but its foundations: the measurement
(the cell's temperature and pressure corrections) and the synthetic laboratory
(:mod:`stereotriax.synthetic`) both use it. See :doc:`/algorithms`, "Refraction".

Examples
--------
>>> round(float(water_index(20.0)), 5)
1.33299
>>> round(float(acrylic_index()), 4)
1.4905
>>> radii = lame_radii(133.0, 115.0, 400.0)
>>> round(float(radii.outer - 133.0), 4), round(float(radii.inner - 115.0), 4)
(0.1051, 0.1119)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._validation import check_choice

__all__ = [
    "ACRYLIC_POISSON",
    "ACRYLIC_YOUNGS_MODULUS_MPA",
    "WallRadii",
    "acrylic_index",
    "air_index",
    "lame_radial_displacement",
    "lame_radii",
    "water_density",
    "water_index",
]

#: Young's modulus of cast acrylic (PMMA), MPa: 2.4-3.3 GPa in data sheets; 3.0 GPa here.
ACRYLIC_YOUNGS_MODULUS_MPA: float = 3000.0
#: Poisson's ratio of acrylic (0.35-0.40 in data sheets).
ACRYLIC_POISSON: float = 0.37

_REFERENCES = ("air", "vacuum")

# IAPWS R9-97, Table 1: the Lorentz-Lorenz function's coefficients and its reference
# constants (T* = 273.15 K, rho* = 1000 kg/m3, lambda* = 0.589 um).
_IAPWS_A = (
    0.244257733,
    9.74634476e-3,
    -3.73234996e-3,
    2.68678472e-4,
    1.58920570e-3,
    2.45934259e-3,
    0.900704920,
    -1.66626219e-2,
)
_IAPWS_UV = 0.2292020
_IAPWS_IR = 5.432937

# Tanaka et al. (2001), Metrologia 38, 301, Eq. (1): SMOW, air-free, 101.325 kPa.
_TANAKA = (-3.983035, 301.797, 522528.9, 69.34881, 999.974950)

# Sultanova, Kasarova and Nikolov (2009), Acta Physica Polonica A 116, 585:
# n^2 - 1 = B lambda^2 / (lambda^2 - C), lambda in um, 436.8-1052 nm.
_SULTANOVA_PMMA = (1.1819, 0.011313)


def _array(name: str, value) -> np.ndarray:
    """``value`` as a float64 array, finite, or a ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number or an array of numbers; got {value!r}") from exc
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite; got {value!r}")
    return arr


def _in_range(name: str, arr: np.ndarray, lo: float, hi: float, what: str) -> None:
    if arr.size and (arr.min() < lo or arr.max() > hi):
        bad = arr.min() if arr.min() < lo else arr.max()
        raise ValueError(
            f"{name} must be within {lo:g}..{hi:g} ({what}); got {bad:g}. "
            "Outside that range the published formula is not valid."
        )


def _out(arr: np.ndarray):
    """A 0-d result as a NumPy float, anything else as an array."""
    return arr[()] if arr.ndim == 0 else arr


def water_density(temperature_c):
    """Density of pure water at atmospheric pressure from its temperature, kg/m3.

    Parameters
    ----------
    temperature_c : float or array_like
        Temperature, degC, within 0..40.

    Returns
    -------
    float or numpy.ndarray
        Density, kg/m3, the shape of ``temperature_c``.

    Notes
    -----
    Tanaka, Girard, Davis, Peuto and Bignell (2001), "Recommended table for the
    density of water between 0 C and 40 C based on recent experimental reports",
    Metrologia 38, 301-309, Eq. (1): air-free standard mean ocean water at
    101.325 kPa, ``rho = a5 [1 - (t + a1)^2 (t + a2) / (a3 (t + a4))]``, within
    1e-3 kg/m3 of the measurements. Tap or de-aired cell water differs by less
    than its effect on the index matters here.

    Examples
    --------
    >>> round(float(water_density(4.0)), 3)
    999.975
    """
    t = _array("temperature_c", temperature_c)
    _in_range("temperature_c", t, 0.0, 40.0, "degC, the range of Tanaka et al. 2001")
    a1, a2, a3, a4, a5 = _TANAKA
    return _out(a5 * (1.0 - (t + a1) ** 2 * (t + a2) / (a3 * (t + a4))))


def air_index(*, temperature_c=20.0, pressure_kpa=101.325, wavelength_nm=589.3):
    """Refractive index of dry air (absolute), Edlen's formula revised by Birch and Downs.

    Parameters
    ----------
    temperature_c : float or array_like
        Air temperature, degC (-40..100).
    pressure_kpa : float or array_like
        Air pressure, kPa (60..140).
    wavelength_nm : float or array_like
        Vacuum wavelength, nm (350..650 in the original fit; 300..1100 accepted).

    Returns
    -------
    float or numpy.ndarray
        ``n`` (about 1.000272 in a laboratory at 20 degC).

    Notes
    -----
    Birch and Downs (1993), "An updated Edlen equation for the refractive index of
    air", Metrologia 30, 155-162: standard air (15 degC, 101 325 Pa, 0.04 % CO2)
    ``(n - 1)_s 1e8 = 8342.54 + 2406147 / (130 - s^2) + 15998 / (38.9 - s^2)`` with
    ``s`` the vacuum wavenumber in 1/um, then
    ``(n - 1)_tp = p (n - 1)_s / 96095.43 [1 + 1e-8 (0.601 - 0.00972 t) p] /
    (1 + 0.0036610 t)`` with ``p`` in Pa and ``t`` in degC. Humidity lowers
    ``n - 1`` by about 4e-7 at 50 % relative humidity and 20 degC, neglected.
    """
    t = _array("temperature_c", temperature_c)
    p = _array("pressure_kpa", pressure_kpa) * 1000.0
    lam = _array("wavelength_nm", wavelength_nm)
    _in_range("temperature_c", t, -40.0, 100.0, "degC")
    _in_range("pressure_kpa", p / 1000.0, 60.0, 140.0, "kPa")
    _in_range("wavelength_nm", lam, 300.0, 1100.0, "nm")
    s2 = (1000.0 / lam) ** 2
    ns = 1e-8 * (8342.54 + 2406147.0 / (130.0 - s2) + 15998.0 / (38.9 - s2))
    ntp = p * ns / 96095.43 * (1.0 + 1e-8 * (0.601 - 0.00972 * t) * p) / (1.0 + 0.0036610 * t)
    return _out(1.0 + ntp)


def water_index(temperature_c, *, wavelength_nm=589.3, density_kg_m3=None, relative_to="air"):
    """Refractive index of pure water from its temperature, by the IAPWS formulation.

    Parameters
    ----------
    temperature_c : float or array_like
        Water temperature, degC: 0..40 when the density comes from the temperature
        (:func:`water_density`); -12..500 with ``density_kg_m3``.
    wavelength_nm : float or array_like
        Vacuum wavelength of the light, nm (200..1100). The default is the sodium D
        line at which handbooks quote indices; a camera's grey images see about
        550 nm (the photopic peak) under white light.
    density_kg_m3 : float or array_like, optional
        The water's density; default that of pure water at atmospheric pressure at
        ``temperature_c``. The cell pressure (up to 1 MPa) raises the density by
        about 5e-4 and the index by about 1.5e-4 per MPa: give the density to
        include it.
    relative_to : {"air", "vacuum"}
        The index relative to the laboratory's air (20 degC, 101.325 kPa, dry;
        :func:`air_index`), as the cell model and handbooks take it (default), or
        the absolute index.

    Returns
    -------
    float or numpy.ndarray
        The index, the broadcast shape of the arguments.

    Notes
    -----
    IAPWS R9-97, "Release on the Refractive Index of Ordinary Water Substance as a
    Function of Wavelength, Temperature and Pressure" (1997), from Harvey, Gallagher
    and Levelt Sengers (1998), J. Phys. Chem. Ref. Data 27, 761: the Lorentz-Lorenz
    function ``(n^2 - 1) / (n^2 + 2) / rho_r = a0 + a1 rho_r + a2 T_r
    + a3 L^2 T_r + a4 / L^2 + a5 / (L^2 - L_uv^2) + a6 / (L^2 - L_ir^2)
    + a7 rho_r^2`` with ``T_r = T / 273.15 K``, ``rho_r = rho / 1000 kg/m3``,
    ``L = lambda / 0.589 um``; its stated uncertainty for liquid water at ambient
    conditions is about 1.5e-5. Near 20 degC the index falls by about 1e-4 per K.

    Examples
    --------
    >>> round(float(water_index(20.0, relative_to="vacuum")), 5)
    1.33335
    """
    check_choice("relative_to", relative_to, _REFERENCES)
    t = _array("temperature_c", temperature_c)
    lam = _array("wavelength_nm", wavelength_nm)
    _in_range("wavelength_nm", lam, 200.0, 1100.0, "nm, the range of IAPWS R9-97")
    if density_kg_m3 is None:
        rho = np.asarray(water_density(t), dtype=np.float64)
    else:
        rho = _array("density_kg_m3", density_kg_m3)
        _in_range("density_kg_m3", rho, 0.0, 1060.0, "kg/m3, the range of IAPWS R9-97")
        _in_range("temperature_c", t, -12.0, 500.0, "degC, the range of IAPWS R9-97")
    a = _IAPWS_A
    tr = (t + 273.15) / 273.15
    dr = rho / 1000.0
    L2 = (lam / 589.0) ** 2
    ll = dr * (
        a[0]
        + a[1] * dr
        + a[2] * tr
        + a[3] * L2 * tr
        + a[4] / L2
        + a[5] / (L2 - _IAPWS_UV**2)
        + a[6] / (L2 - _IAPWS_IR**2)
        + a[7] * dr * dr
    )
    n = np.sqrt((1.0 + 2.0 * ll) / (1.0 - ll))
    if relative_to == "air":
        n = n / np.asarray(air_index(wavelength_nm=lam))
    return _out(n)


def acrylic_index(*, wavelength_nm=589.3, relative_to="air"):
    """Refractive index of acrylic (PMMA) by its Sellmeier dispersion formula.

    Parameters
    ----------
    wavelength_nm : float or array_like
        Wavelength, nm (436.8..1052, the range of the measurements).
    relative_to : {"air", "vacuum"}
        Relative to the laboratory's air (default; the formula's own reference) or
        absolute (times :func:`air_index`).

    Returns
    -------
    float or numpy.ndarray
        The index (1.4905 at 589.3 nm; cast acrylic sheets differ from one
        another by about 1e-3).

    Notes
    -----
    Sultanova, Kasarova and Nikolov (2009), "Dispersion properties of optical
    polymers", Acta Physica Polonica A 116, 585-587: ``n^2 - 1 = 1.1819 L^2 /
    (L^2 - 0.011313)``, ``L`` in um, measured with a refractometer (in air) at room
    temperature. Its dispersion (``n_F - n_C = 0.0092``, Abbe number 53) is a little
    stronger than data sheets give (0.008, 57-58); cast sheets differ by 1e-3 to
    2e-3 in index (Beadie et al., 2015, Appl. Opt. 54, F139, measured 1.4925 at
    587.6 nm). Acrylic's index falls by about 1.1e-4 per K (not modelled).
    """
    check_choice("relative_to", relative_to, _REFERENCES)
    lam = _array("wavelength_nm", wavelength_nm)
    _in_range("wavelength_nm", lam, 436.8, 1052.0, "nm, the range of Sultanova et al. 2009")
    L2 = (lam / 1000.0) ** 2
    b, c = _SULTANOVA_PMMA
    n = np.sqrt(1.0 + b * L2 / (L2 - c))
    if relative_to == "vacuum":
        n = n * np.asarray(air_index(wavelength_nm=lam))
    return _out(n)


class WallRadii(NamedTuple):
    """The cell wall's radii, mm (from :func:`lame_radii`)."""

    outer: float | np.ndarray
    inner: float | np.ndarray


def _lame_args(inner_radius, outer_radius, pressure_kpa, youngs_modulus_mpa, poisson, ends):
    check_choice("ends", ends, ("open", "closed"))
    a = _array("inner_radius", inner_radius)
    b = _array("outer_radius", outer_radius)
    if not (np.all(a > 0) and np.all(a < b)):
        raise ValueError(
            f"need 0 < inner_radius < outer_radius (mm); got {inner_radius!r} and "
            f"{outer_radius!r}: swap them or check the wall thickness"
        )
    p = _array("pressure_kpa", pressure_kpa) / 1000.0  # MPa
    E = _array("youngs_modulus_mpa", youngs_modulus_mpa)
    nu = _array("poisson", poisson)
    if not np.all(E > 0):
        raise ValueError(f"youngs_modulus_mpa must be positive (MPa); got {youngs_modulus_mpa!r}")
    if not np.all((nu > -1.0) & (nu < 0.5)):
        raise ValueError(f"poisson must be within (-1, 0.5); got {poisson!r}")
    return a, b, p, E, nu


def _lame_u(r, a, b, p, E, nu, ends):
    """Lame's radial displacement (mm) at radius ``r``; arguments broadcast."""
    A = p * a * a / (b * b - a * a)
    B = A * b * b
    s_r = A - B / r**2
    s_t = A + B / r**2
    s_z = A if ends == "closed" else 0.0
    return r * (s_t - nu * (s_r + s_z)) / E


def lame_radial_displacement(
    r,
    *,
    inner_radius,
    outer_radius,
    pressure_kpa,
    youngs_modulus_mpa=ACRYLIC_YOUNGS_MODULUS_MPA,
    poisson=ACRYLIC_POISSON,
    ends="open",
):
    """Radial displacement of a thick-walled cylinder under internal pressure, mm.

    Parameters
    ----------
    r : float or array_like
        Radii in the wall, mm.
    inner_radius, outer_radius : float or array_like
        The unloaded radii ``a < b``, mm.
    pressure_kpa : float or array_like
        Internal (cell) pressure over the outside (atmospheric), kPa.
    youngs_modulus_mpa, poisson : float or array_like
        The wall's elastic constants (default cast acrylic, 3.0 GPa and 0.37).
    ends : {"open", "closed"}
        "open": no axial wall stress (the cell top held by tie rods, the usual
        triaxial cell); "closed": the wall carries the pressure on the end caps,
        ``sigma_z = p a^2 / (b^2 - a^2)``.

    Returns
    -------
    float or numpy.ndarray
        Outward displacement, mm, the broadcast shape of the arguments.

    Notes
    -----
    Lame's solution (Timoshenko and Goodier, 1970, "Theory of Elasticity", section
    28): ``sigma_r = A - B / r^2``, ``sigma_theta = A + B / r^2`` with
    ``A = p a^2 / (b^2 - a^2)``, ``B = A b^2``, and
    ``u = r (sigma_theta - nu (sigma_r + sigma_z)) / E`` (plane stress with the
    axial stress of the ends). Linear in the pressure.
    """
    a, b, p, E, nu = _lame_args(
        inner_radius, outer_radius, pressure_kpa, youngs_modulus_mpa, poisson, ends
    )
    rr = _array("r", r)
    return _out(np.asarray(_lame_u(rr, a, b, p, E, nu, ends)))


def lame_radii(
    outer_radius,
    inner_radius,
    pressure_kpa,
    *,
    youngs_modulus_mpa=ACRYLIC_YOUNGS_MODULUS_MPA,
    poisson=ACRYLIC_POISSON,
    ends="open",
) -> WallRadii:
    """The cell wall's outer and inner radii under internal pressure (Lame).

    Parameters
    ----------
    outer_radius, inner_radius : float or array_like
        The wall's radii at zero cell pressure, mm.
    pressure_kpa : float or array_like
        Cell pressure over atmospheric, kPa (e.g. one value per frame of the log).
    youngs_modulus_mpa, poisson, ends
        As :func:`lame_radial_displacement`.

    Returns
    -------
    WallRadii
        ``(outer, inner)`` in mm, each the broadcast shape of the arguments.

    Notes
    -----
    For the paper's cell (266 mm outer diameter, 18 mm wall) with acrylic's
    E = 3.0 GPa, nu = 0.37 and open ends, 400 kPa expands the outer radius by
    0.105 mm and the inner by 0.112 mm (the paper quotes 0.1 mm).
    """
    a, b, p, E, nu = _lame_args(
        inner_radius, outer_radius, pressure_kpa, youngs_modulus_mpa, poisson, ends
    )
    outer = b + _lame_u(b, a, b, p, E, nu, ends)
    inner = a + _lame_u(a, a, b, p, E, nu, ends)
    return WallRadii(outer=_out(np.asarray(outer)), inner=_out(np.asarray(inner)))
