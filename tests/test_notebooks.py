"""Every notebook runs top to bottom and its headline numbers are what they should be.

Each notebook prints its headline numbers as JSON from one cell tagged ``headline``;
the checks below hold them against the truth the synthetic laboratory knows and against
the paper's figures, with the tolerances stated next to each. A notebook that stops
computing a headline number fails here (a missing key, or NaN). nbformat and nbclient
are test dependencies: their absence is an error, not a skip.

The notebooks run at reduced resolution (``STEREOTRIAX_FAST=1``, set here) with the
inline matplotlib backend, so their figures are kept; the executed copy is written to
``docs/tutorials/`` stamped with its source's hash, and the docs build renders it
without executing the notebook again (see docs/conf.py). Every figure a notebook shows
is checked as it is shown (``tests/notebook_figures.py``, run in the kernel at its
start): no overlapping text, no repeated tick labels (:func:`stereotriax.plot.figure_problems`).
"""

import json
import math
import sys
from pathlib import Path

import nbclient
import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
TUTORIALS = ROOT / "docs" / "tutorials"
FIGURE_CHECK = Path(__file__).resolve().parent / "notebook_figures.py"
sys.path.insert(0, str(ROOT / "docs"))
from nbstamp import stamp  # noqa: E402


def headline(nb):
    """The dict the notebook's ``headline`` cell printed."""
    cells = [c for c in nb.cells if "headline" in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, "the notebook needs exactly one cell tagged 'headline'"
    text = "".join(o.get("text", "") for o in cells[0].outputs if o.get("name") == "stdout")
    values = json.loads(text)
    missing = [
        k
        for k, v in values.items()
        if k != "laboratory" and not k.endswith("_paper_MPa") and not math.isfinite(v)
    ]
    assert not missing, f"headline numbers not computed (NaN): {missing}"
    return values


def within(value, target, tol):
    return abs(value - target) <= tol


#: The laboratory whose rendered photographs notebooks 06-09 measure (their headline's
#: "laboratory"): the typical one, as the demo renders (issue 21.1). Their tolerances
#: below were measured in it.
PHOTOGRAPHED = "typical"


# ------------------------------------------------------------------------------------
# The checks, one function per notebook. Units are in the key names.


def check_01_ray_tracing(h):
    # ray tracing recovers the true points exactly (truth: 0 mm)
    assert h["ray_traced_max_error_mm"] < 1e-6
    assert h["sheet_ray_tracing_rms_3d_mm"] < 1e-6
    # ignoring the cell is off by millimetres (paper: "mm-scale offsets")
    assert h["cell_ignored_mean_error_mm"] > 1.0
    # magnification against the independent paraxial (ABCD) formula, to 0.1 %
    for k in ("circ", "axial"):
        assert within(h[f"magnification_{k}"] / h[f"magnification_{k}_truth"], 1.0, 1e-3)
    assert h["magnification_circ"] / h["magnification_axial"] > 1.05  # anisotropic, Fig. 1b
    # a DLT through the cell cannot absorb refraction: several px (paper: not adopted)
    assert h["dlt_through_cell_rms_px"] > 1.0
    assert h["dlt_through_cell_rms_3d_mm"] > 0.05
    # an index error of 0.003: absolute positions off by some 40 um, a 5 mm move by ~0.1 %
    assert 0.02 < h["dn_0.003_mean_abs_error_mm"] < 0.15
    assert h["dn_0.003_move_error_percent"] < 0.3


def check_02_targets(h):
    # the paper: sub-pixel centroids (+/- 0.3 px scatter); grey-weighted ones are better
    assert h["centroid_rms_binary_px"] < 0.3
    assert h["centroid_rms_weighted_px"] < h["centroid_rms_binary_px"]
    # common numbering is the stereo match: every label right (truth: 100 %)
    assert h["labels_correct_percent"] == 100.0
    assert h["stereo_matches"] >= 100
    assert within(
        h["targets_labelled"], h["targets_facing_truth"], 0.05 * h["targets_facing_truth"]
    )
    # "each blob typically has as many pixels as a few thousands" at full resolution
    assert 1000 < h["blob_area_full_resolution_px2"] < 5000


def check_03_precision(h):
    # relative precision below the paper's (0.002 / 0.002 / 0.003 mm raw,
    # 0.001 / 0.001 / 0.002 mm with a 5-point moving average); truth: 0
    paper = {"x": (0.002, 0.001), "y": (0.002, 0.001), "z": (0.003, 0.002)}
    for a, (raw, avg5) in paper.items():
        assert 0 < h[f"relative_sd_{a}_w1_mm"] < raw
        assert 0 < h[f"relative_sd_{a}_w5_mm"] < avg5
        assert h[f"relative_sd_{a}_w5_mm"] < h[f"relative_sd_{a}_w1_mm"]
    # the drift along v shows in absolute dY and cancels in relative dY (Fig. 7b, 7e)
    assert h["relative_sd_y_w1_mm"] < h["absolute_sd_y_w1_mm"]
    # image space: PTV within the paper's +/- 0.3 px (about 2 sd), the hybrid far below
    assert h["image_sd_du_ptv_px"] < 0.15
    assert h["image_sd_du_biquadratic_px"] < h["image_sd_du_ptv_px"]
    assert h["image_sd_du_icgn_px"] < h["image_sd_du_ptv_px"]
    # Fig. 7(f): four adjacent targets scatter less than one (independent noise: 0.79)
    ratio = h["relative_sd_z_adjacent4_mm"] / h["relative_sd_z_single_mm"]
    assert 0.5 < ratio < 1.0
    # section 6: each target's predicted uncertainty against its observed scatter (the
    # issue's bars: median 0.9-1.1, 90 % within 0.75-1.33), and sd(z) of the
    # displacements at rest near 1 (measured 0.99-1.00 and 1.03-1.04, 205 targets)
    for a in "xyz":
        assert 0.9 < h[f"uncertainty_ratio_median_{a}"] < 1.1
        assert h[f"uncertainty_ratio_within_{a}"] >= 0.9
        assert 0.9 < h[f"uncertainty_sd_z_{a}"] < 1.12


def check_04_accuracy(h):
    # 5 mm moves measured within 100 +/- 1 % on the moved axis (paper: 1 % of the span),
    # cross-axis below 0.5 % (paper: up to 0.4 %), scatter over targets below 1 %
    for setting, axes in (("air", "xyz"), ("water", "xz")):
        for a in axes:
            assert within(h[f"{setting}_diagonal_{a}_percent"], 100.0, 1.0)
            assert h[f"{setting}_sd_{a}_percent"] < 1.0
        assert h[f"{setting}_max_cross_axis_percent"] < 0.5
        assert h[f"{setting}_targets"] >= 100


def check_05_cell_wall(h):
    # the wall's growth against the hand Lamé solution (truth), to 2 %
    truth = h["outer_radius_growth_400kPa_truth_mm"]
    assert within(h["outer_radius_growth_400kPa_mm"], truth, 0.02 * truth)
    # the rigid cylinder's apparent motion: paper < 0.02 mm over 400 kPa, 0.005 per 100 kPa
    assert h["max_apparent_displacement_mm"] < 0.02
    assert h["apparent_displacement_per_100kPa_mm"] < 0.005
    # apparent strains negligible against the soil's (paper): below 0.05 %
    assert abs(h["apparent_eps_r_percent"]) < 0.05
    assert abs(h["apparent_eps_a_percent"]) < 0.05
    # the radii from the log's pressure: the rigid cylinder stands still (the synthetic
    # wall is Lame's at the same modulus; a linearised triangulation, 1e-5 mm), and a
    # modulus 20 % low leaves about a quarter of the artefact
    assert h["max_apparent_displacement_corrected_mm"] < 0.001
    wrong = h["max_apparent_displacement_corrected_wrong_modulus_mm"]
    assert (
        0.1 * h["max_apparent_displacement_mm"] < wrong < 0.5 * h["max_apparent_displacement_mm"]
    )


def check_06_consolidation_swelling(h):
    assert h["laboratory"] == PHOTOGRAPHED
    # from rendered photos of the typical laboratory measured by sheet -> calibrate -> run
    # (Front + Rear), except eps_v from the log. Measured (photo seed 6, one run each):
    # the largest |error| against the observed surface over both cases is, typical
    # (ideal), eps_a 0.0003 % (0.0007 %), eps_theta 0.034 % (0.022 %; typical: Case L's
    # Front face), eps_r about the fitted axis 0.010 % (0.020 %), the axis drift 0.005 mm
    # (0.001 mm); the bars below are unchanged
    for case in ("NL", "L"):
        # per cent strain: image-based averages against the truth on the observed surface
        assert within(
            h[f"{case}_eps_a_cell_axis_percent"], h[f"{case}_eps_a_truth_observed_percent"], 0.02
        )
        assert within(
            h[f"{case}_eps_theta_cell_axis_percent"],
            h[f"{case}_eps_theta_truth_observed_percent"],
            0.05,
        )
        assert within(
            h[f"{case}_eps_r_fitted_axis_percent"], h[f"{case}_eps_r_truth_observed_percent"], 0.05
        )
        # paper: horizontal strains larger than axial
        assert h[f"{case}_eps_theta_over_eps_a"] > 1.0
        # eps_v from the log against Table 3's void ratios (calibrated to the paper: this
        # checks the log-to-strain arithmetic only)
        assert within(h[f"{case}_eps_v_log_percent"], h[f"{case}_eps_v_paper_percent"], 0.01)
    # paper, Case NL: smaller eps_theta near the ends; Case L uniform
    assert h["NL_eps_theta_ends_over_middle"] < 0.9
    assert within(h["L_eps_theta_ends_over_middle"], 1.0, 0.05)
    # Case L: the drifting axis shows as front/rear eps_r difference about the cell axis,
    # and vanishes about the fitted axis
    assert h["L_front_minus_rear_eps_r_cell_percent"] < -0.3
    assert abs(h["L_front_minus_rear_eps_r_fitted_percent"]) < 0.05
    assert abs(h["L_axis_drift_x_truth_mm"]) > 0.1
    assert abs(h["L_axis_drift_x_error_mm"]) < 0.02 and abs(h["L_axis_drift_z_error_mm"]) < 0.02


def check_07_small_strain_cycles(h):
    assert h["laboratory"] == PHOTOGRAPHED
    # E_H and nu_H at 250 kPa from rendered photos of cycle 2 of the typical laboratory
    # measured by sheet -> calibrate -> run (photo seed 7: E_H +1.0 % (NL) and +3.0 % (L)
    # against the truth, nu_H +0.013 and +0.015; the ideal laboratory gave +2.5 % and
    # +4.1 %, +0.001 and -0.009); the others library API on ground truth + noise (no
    # images), its noise measured in the typical laboratory (notebook 03's chain: relative
    # scatter 0.90 / 1.05 / 2.32 um against the ideal's 0.80 / 0.88 / 1.82 um)
    for case in ("NL", "L"):
        for p in (70, 250):
            # Table 3 over H: the library against the truth to 10 %
            truth = h[f"E_H_{case}_{p}_truth_MPa"]
            assert within(h[f"E_H_{case}_{p}_MPa"], truth, 0.10 * truth)
            # the global modulus falls short of the image-based one (paper). Over the
            # notebook's seed 7 and seeds 0-8 (benchmarks/tolerances.py notebook07, the
            # library API on ground truth + noise), E_global / E_H is 0.85-0.88 (NL) and
            # 0.79-0.83 (L) at 250 kPa, but 0.97-1.01 (NL) and 0.90-0.97 (L) at 70 kPa:
            # there the synthetic compliance leaves them equal within the noise, and
            # only "not above" is held (seed 7 alone gave 0.991 < 1, by luck)
            ratio = h[f"E_global_{case}_{p}_MPa"] / h[f"E_H_{case}_{p}_MPa"]
            assert ratio < (0.95 if p == 250 else 1.03), ratio
            # its size follows from the compliance calibrated to the paper: over those
            # seeds 26-28 % below it (NL, 250 kPa), 2-12 % elsewhere; held to 33 %
            assert within(
                h[f"E_global_{case}_{p}_MPa"], h[f"E_global_{case}_{p}_paper_MPa"],
                0.33 * h[f"E_global_{case}_{p}_paper_MPa"],
            )  # fmt: skip
            # Table 4: undrained Poisson's ratio, over H, against the truth to 0.06 and
            # within the paper's span 0.418-0.657 widened to 0.40-0.70
            assert within(h[f"nu_H_{case}_{p}"], h[f"nu_H_{case}_{p}_truth"], 0.06)
            assert 0.40 < h[f"nu_H_{case}_{p}"] < 0.70


def check_08_large_strain(h):
    assert h["laboratory"] == PHOTOGRAPHED
    # every number from rendered photos of the typical laboratory measured by sheet ->
    # calibrate -> run (Front + Rear). Measured (photo seed 8, one run): the largest
    # |error| of the strains at 15 % is 0.079 % (Case NL, eps_r about the fitted axis;
    # the ideal laboratory's 0.046 %), of the Poisson's ratios 0.0026 (ideal 0.0019)
    for case in ("NL", "L"):
        for key in ("eps_a_FR", "eps_theta_FR", "eps_r_FR_fitted_axis"):
            # per cent at 15 %: against the truth on the observed surface to 0.1 %
            assert within(
                h[f"{case}_{key}_percent"], h[f"{case}_{key}_truth_observed_percent"], 0.1
            )
        # Poisson's ratio at 10 %: nominal 0.541, log 0.500 (constant volume), to 0.01
        assert within(h[f"{case}_nu_10pc_nominal"], 0.541, 0.01)
        assert within(h[f"{case}_nu_10pc_log"], 0.500, 0.01)
        assert within(h[f"{case}_nu_10pc_nominal"], h[f"{case}_nu_10pc_nominal_truth"], 0.01)
    # paper, Case L: nominal eps_r "clearly greater in the Rear face"
    assert h["L_eps_r_Rear_cell_axis_percent"] > h["L_eps_r_Front_cell_axis_percent"] + 1.0


def check_09_stiffness_degradation(h):
    assert h["laboratory"] == PHOTOGRAPHED
    for case in ("NL", "L"):
        for tag, tol_e0, tol_ref in (("H", 0.05, 0.15), ("H3", 0.10, 0.25)):
            # the monotonic branch's fit against the law it was generated from
            e0 = h[f"{case}_{tag}_truth_E0_MPa"]
            ref = h[f"{case}_{tag}_truth_eps_ref_percent"]
            assert within(h[f"{case}_{tag}_mono_E0_MPa"], e0, tol_e0 * e0)
            assert within(h[f"{case}_{tag}_mono_eps_ref_percent"], ref, tol_ref * ref)
            assert within(h[f"{case}_{tag}_mono_a"], h["truth_a"], 0.05)
            # E(0.01 %)/E0 against the truth to 0.05; near the paper's 0.9 (the law is
            # calibrated to the paper, so this one holds by construction) to 0.06
            assert within(h[f"{case}_{tag}_E001_over_E0"], h["truth_E001_over_E0"], 0.05)
            assert within(h[f"{case}_{tag}_E001_over_E0"], 0.9, 0.06)
        # resolved from below the paper's 0.005 % over the whole height
        assert h[f"{case}_H_resolved_from_percent"] < 0.005
        # the monotonic branch from rendered photos of the typical laboratory (Front face,
        # sheet -> calibrate -> run): secant modulus against the truth at the same
        # photographs from 0.01 % strain up, and E(0.01 %) over the apparent E0 against
        # the truth and the paper's 0.9. Over the notebook's photo seed 9 and seeds 1-3
        # (benchmarks/tolerances.py notebook09 --seeds 1,2,3): the largest error
        # 0.20-2.45 %, the ratio -0.013 to +0.022 from the truth's and -0.025 to +0.010
        # from 0.9; the bars are twice the largest. The ideal laboratory (seeds 9, 0-4)
        # gave 2.1-6.2 %, always at 0.01 % and always above (the image path's
        # small-strain bias on sharp dots, docs/algorithms "The smallest strains"), the
        # ratio 0.019-0.055 above the truth's and 0.007-0.043 above 0.9: the typical
        # laboratory's 0.8 px of blur likely takes that bias away (notebook 09's summary)
        assert h[f"{case}_H_images_E_sec_max_abs_error_percent"] < 5.0
        ratio = h[f"{case}_H_images_E001_over_truth_E0"]
        assert within(ratio, h[f"{case}_H_images_E001_truth_over_truth_E0"], 0.045)
        assert within(ratio, 0.9, 0.05)


CHECKS = {
    name[len("check_") :]: f for name, f in dict(globals()).items() if name.startswith("check_")
}


def test_every_notebook_has_its_checks():
    assert set(CHECKS) == {p.stem for p in NOTEBOOKS}


def test_a_long_stage_bounds_the_typical_laboratorys_trends(monkeypatch):
    # notebooks/image_pipeline.for_stage against its rule computed by hand: over 80 h the
    # light, its gradient and the image drift change as over 5 h, the water by 3 K
    import dataclasses

    from stereotriax.synthetic.laboratory import Laboratory

    monkeypatch.syspath_prepend(str(ROOT / "notebooks"))
    from image_pipeline import for_stage

    lab = Laboratory.typical()
    assert for_stage(lab, 2.0) is lab  # short stages: the preset as it is
    long = for_stage("typical", 80.0)
    assert long.lighting_drift * 80.0 == pytest.approx(-0.02 * 5.0)
    assert long.lighting_gradient * 80.0 == pytest.approx(0.02 * 5.0)
    assert long.camera_noise.drift_rate[1] * 80.0 == pytest.approx(0.05 * 5.0)
    assert long.water_warming * 80.0 == pytest.approx(3.0)
    back = dataclasses.replace(
        long, lighting_drift=-0.02, lighting_gradient=0.02, water_warming=0.1,
        camera_noise=long.camera_noise.replace(drift_rate=(0.0, 0.05)),
    )  # fmt: skip
    assert back == lab  # every other departure kept
    assert for_stage("ideal", 80.0) == Laboratory.ideal()


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook(path, monkeypatch, tmp_path):
    monkeypatch.setenv("STEREOTRIAX_FAST", "1")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # inline backend: figures are kept
    found = tmp_path / "figure_problems.jsonl"
    monkeypatch.setenv("STEREOTRIAX_FIGURE_PROBLEMS", str(found))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=1200,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
        extra_arguments=[f"--IPKernelApp.exec_files={FIGURE_CHECK}"],
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, errors
    source = path.read_text(encoding="utf-8")
    if "plt." in source:  # a notebook that draws shows its figures
        assert any("image/png" in o.get("data", {}) for o in outputs), "no figure was kept"
    TUTORIALS.mkdir(exist_ok=True)
    nbformat.write(stamp(nb, path), TUTORIALS / path.name)
    CHECKS[path.stem](headline(nb))
    figures = (
        [json.loads(line) for line in found.read_text().splitlines()] if found.exists() else []
    )
    assert not figures, "\n".join(
        f"cell [{f['cell']}]: {p}" for f in figures for p in f["problems"]
    )
