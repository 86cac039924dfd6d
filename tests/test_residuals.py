"""The residual pattern that tells a user to fit distortion (stereotriax.residuals).

Sheet calibrations without images (tests/sheet_points.py): the typical laboratory's
distorting lens fitted without distortion leaves residuals that grow with the image
radius, which the F-test finds and the figure shows; the same camera without
distortion (or the distortion fitted) leaves noise. The end-to-end refusal of
``stereotriax calibrate`` and its report are in tests/test_sheetfit.py's rendered project.
"""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from sheet_points import sheet_calibration

from stereotriax import plot
from stereotriax.calibrate import calibration_problems, write_calibration_report
from stereotriax.residuals import F_THRESHOLD, residual_figure, residual_pattern
from stereotriax.sheet import CalibrationSheet
from stereotriax.synthetic import Laboratory
from stereotriax.synthetic.rig import paper_rig


@pytest.fixture(scope="module")
def cameras():
    """The front-left camera at 1/8 scale: nominal and with the typical lens."""
    nominal = paper_rig(scale=0.125, faces=("front",)).cameras["front_left"]
    return nominal, Laboratory.typical().camera("front_left", nominal)


@pytest.fixture(scope="module")
def known():
    return CalibrationSheet().known_xyz()


def test_distortion_left_out_is_found(cameras, known, rng):
    _, lens = cameras
    r = sheet_calibration(lens, known, rng=rng, distortion="none", name="front_left")
    p = residual_pattern(r)
    # 0.02 px of noise per axis: the richer model leaves the noise, the poorer 15x more
    assert p.richer == "k1k2p1p2" and p.fit_distortion
    assert p.rms_richer < 0.04 < 0.3 < p.rms
    # what the richer model takes off is the residual up to the noise
    res = np.stack([r.points["du"].values, r.points["dv"].values], axis=1)
    assert np.sqrt(np.mean(np.sum((p.taken - res) ** 2, axis=1))) < 0.04
    text = p.verdict("front_left_residuals.png")
    assert "grow with the image radius" in text and "front_left_residuals.png" in text
    assert 'Fit distortion (distortion = "k1k2p1p2")' in text
    # barrel against the focal length: the radial residual (projected minus measured)
    # is outward at the frame's edge and inward in between
    outer = p.radius > 0.8 * p.radius.max()
    middle = (p.radius > 0.3 * p.radius.max()) & (p.radius < 0.6 * p.radius.max())
    assert np.mean(p.radial[outer]) > 0.2 and np.mean(p.radial[middle]) < 0


@pytest.mark.parametrize("lens, model", [(False, "none"), (True, "k1k2p1p2")])
def test_noise_is_noise(cameras, known, lens, model):
    """No false alarm: over 8 seeds the F statistic stays far below the threshold
    (over 20 seeds it ranged 0.1-3.4 for the nominal camera; threshold 25)."""
    cam = cameras[1] if lens else cameras[0]
    for seed in range(8):
        r = sheet_calibration(cam, known, rng=np.random.default_rng(seed), distortion=model)
        p = residual_pattern(r)
        assert not p.fit_distortion, (seed, p.to_dict())
        if model == "none":
            assert p.f_statistic < F_THRESHOLD / 4, (seed, p.f_statistic)
        else:
            assert p.richer is None and p.f_statistic == 0.0


def test_figures_refusal_and_report(cameras, known, rng, tmp_path):
    nominal, lens = cameras
    bad = sheet_calibration(lens, known, rng=rng, name="front_left")
    good = sheet_calibration(nominal, known, rng=rng, name="front_right")
    figs = [residual_figure(r) for r in (bad, good)]
    for fig in figs:
        assert not plot.figure_problems(fig), fig.get_suptitle()
        assert len(fig.axes) == 3  # the vectors, the radial residual, the colour bar
    assert figs[0].get_suptitle().endswith("fit distortion")
    assert figs[1].get_suptitle().endswith("noise")
    results = {"front_left": bad, "front_right": good}
    # above the threshold: the refusal points at the figure and the model
    (above,) = calibration_problems(results, rms_threshold=0.3)
    assert "front_left_residuals.png" in above and 'distortion = "k1k2p1p2"' in above
    # under a loose threshold the pattern alone refuses the camera
    (loose,) = calibration_problems(results, rms_threshold=2.0)
    assert loose.startswith("camera 'front_left'") and "leaves the lens out" in loose
    summary = write_calibration_report(tmp_path, results, problems=[above])
    assert summary["cameras"]["front_left"]["residuals"]["fit_distortion"] is True
    assert summary["cameras"]["front_right"]["residuals"]["fit_distortion"] is False
    text = (tmp_path / "report.txt").read_text()
    assert "grow with the image radius (see front_left_residuals.png)" in text
    assert "residuals as noise" in text
    assert (tmp_path / "front_left_residuals.png").stat().st_size > 10_000
