"""stereotriax.media against published tables and independent formulations."""

import doctest

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereotriax import media


def test_docstring_examples_run():
    assert doctest.testmod(media, raise_on_error=False).failed == 0


def test_water_density_against_the_tanaka_table():
    # Tanaka et al. (2001), Table 1 (and the CIPM's table): kg/m3 at 101.325 kPa
    t = [0.0, 4.0, 20.0, 25.0, 40.0]
    table = [999.8428, 999.9750, 998.2067, 997.0470, 992.2152]
    assert_allclose(media.water_density(t), table, rtol=0, atol=2e-4)


def test_water_index_reproduces_the_iapws_verification_values():
    # IAPWS R9-97, Table 3 (values for checking programs), absolute indices
    n = media.water_index(
        [25.0, 500.0],
        wavelength_nm=[226.5, 589.3],
        density_kg_m3=[997.047435, 30.4758534],
        relative_to="vacuum",
    )
    assert_allclose(n, [1.39277824, 1.00949307], rtol=0, atol=1e-8)


def test_water_index_against_the_handbook_at_the_sodium_line():
    # CRC Handbook of Chemistry and Physics, "Index of refraction of water": n_D
    # relative to air at 101.325 kPa; IAPWS's stated uncertainty is ~1.5e-5
    t = [10.0, 20.0, 25.0, 30.0]
    handbook = [1.33369, 1.33299, 1.33250, 1.33192]
    assert_allclose(media.water_index(t), handbook, rtol=0, atol=3e-5)
    # the temperature coefficient near 20 degC: about -1e-4 per K
    slope = (media.water_index(21.0) - media.water_index(19.0)) / 2.0
    assert -1.2e-4 < slope < -0.8e-4


def test_water_index_vacuum_and_air_differ_by_the_air_index():
    nv = media.water_index(20.0, relative_to="vacuum")
    na = media.water_index(20.0, relative_to="air")
    assert_allclose(nv / na, media.air_index(), rtol=0, atol=1e-12)
    assert 1.0e-4 < media.water_index(20.0, wavelength_nm=550.0) - na < 2.0e-3  # dispersion


def test_air_index_against_published_values():
    # CRC: air at 0 degC, 101.325 kPa, 589 nm, n = 1.000293; Birch and Downs: dry air
    # at 20 degC, 101.325 kPa, 633 nm, n - 1 = 2.7180e-4
    assert_allclose(media.air_index(temperature_c=0.0), 1.000293, rtol=0, atol=1.5e-6)
    got = media.air_index(temperature_c=20.0, wavelength_nm=633.0)
    assert_allclose(got, 1.0002718, rtol=0, atol=3e-7)


def test_acrylic_index_against_handbook_and_an_independent_fit():
    lam = np.array([486.1, 587.6, 656.3])  # F, d, C lines
    n = media.acrylic_index(wavelength_nm=lam)
    # Handbook of Optics (PMMA): n_F 1.497, n_d 1.491, n_C 1.489 (sheets vary ~1e-3)
    assert_allclose(n, [1.497, 1.491, 1.489], rtol=0, atol=1.5e-3)
    # the dispersion n_F - n_C: 0.008 in data sheets (Abbe number 57-58); this
    # single-term fit's is 0.0092 (Abbe number 53)
    assert_allclose(n[0] - n[2], 0.008, rtol=0, atol=1.5e-3)
    # Szczurowski (2013), an independent three-term Sellmeier fit of other samples
    L2 = (lam / 1000.0) ** 2
    terms = [(0.99654, 0.00787), (0.18964, 0.02191), (0.00411, 3.85727)]
    other = np.sqrt(1.0 + sum(b * L2 / (L2 - c) for b, c in terms))
    assert_allclose(n, other, rtol=0, atol=1e-3)
    # Beadie et al. (2015), Appl. Opt. 54, F139: a third sample, 1.5e-3 to 2e-3 higher
    L = lam / 1000.0
    beadie = np.sqrt(
        2.1778 + 6.1209e-3 * L**2 - 1.5004e-3 * L**4 + 2.3678e-2 / L**2
        - 4.2137e-3 / L**4 + 7.3417e-4 / L**6 - 4.5042e-5 / L**8
    )  # fmt: skip
    assert_allclose(n, beadie, rtol=0, atol=2.5e-3)


def test_lame_radii_against_the_closed_forms_of_the_surfaces():
    # Roark's Formulas for Stress and Strain, thick cylinder, internal pressure q:
    # open ends: dR_b = 2 q a^2 b / (E (b^2 - a^2)),
    #            dR_a = q a / E ((a^2 + b^2) / (b^2 - a^2) + nu)
    a, b, E, nu = 115.0, 133.0, 3000.0, 0.37
    p = np.array([0.0, 100.0, 400.0, 800.0])
    q = p / 1000.0
    radii = media.lame_radii(b, a, p, youngs_modulus_mpa=E, poisson=nu)
    assert_allclose(radii.outer - b, 2 * q * a * a * b / (E * (b * b - a * a)), rtol=1e-12)
    assert_allclose(radii.inner - a, q * a / E * ((a * a + b * b) / (b * b - a * a) + nu))
    # closed ends add the axial stress s_z = q a^2 / (b^2 - a^2): -nu s_z r / E
    closed = media.lame_radii(b, a, p, youngs_modulus_mpa=E, poisson=nu, ends="closed")
    s_z = q * a * a / (b * b - a * a)
    assert_allclose(closed.outer - radii.outer, -nu * s_z * b / E, rtol=0, atol=1e-12)
    # the paper's cell at 400 kPa: 0.105 mm on the outer radius (the paper: 0.1 mm)
    assert_allclose(radii.outer[2] - b, 0.1051, rtol=0, atol=1e-4)


def test_lame_displacement_is_the_radii_change():
    kw = {"inner_radius": 115.0, "outer_radius": 133.0, "pressure_kpa": 250.0}
    u = media.lame_radial_displacement([115.0, 133.0], **kw)
    radii = media.lame_radii(133.0, 115.0, 250.0)
    assert_allclose(u, [radii.inner - 115.0, radii.outer - 133.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: media.water_index(55.0), r"temperature_c must be within 0\.\.40"),
        (lambda: media.water_index(20.0, wavelength_nm=1500.0), "wavelength_nm"),
        (lambda: media.water_index(20.0, relative_to="water"), "relative_to must be one of"),
        (lambda: media.acrylic_index(wavelength_nm=400.0), r"436\.8\.\.1052"),
        (lambda: media.water_density(np.nan), "temperature_c must be finite"),
        (lambda: media.lame_radii(115.0, 133.0, 100.0), "inner_radius < outer_radius"),
        (lambda: media.lame_radii(133.0, 115.0, 100.0, poisson=0.6), "poisson"),
        (lambda: media.lame_radii(133.0, 115.0, 100.0, ends="half"), "ends must be one of"),
    ],
)
def test_bad_input_is_named(call, words):
    with pytest.raises(ValueError, match=words):
        call()


def test_vectorised_over_frames():
    t = np.linspace(18.0, 24.0, 7)
    n = media.water_index(t)
    assert n.shape == (7,) and np.all(np.diff(n) < 0)
    assert isinstance(media.water_index(20.0), float)
