"""The tests' accuracy claims re-measured over seeds: where their tolerances come from.

A test runs its scenario once, with one seed; a tolerance set from that one run has
the headroom of luck. This script runs each scenario as the test does over several
seeds of the noise and prints, per claim, the test's tolerance and the distribution of
the measured value over the seeds (each seed, then min / median / max). The tests cite
these numbers beside their tolerances; rerun after a change that moves them (the
tracker's defaults, the synthetic laboratory) and set the tolerances again.

Scenarios (the test each copies):

``demo``
    ``tests/test_demo.py``: ``run_demo`` with ``DemoSettings.quick()`` and the seed
    (sheet photos, test photos, ``stereotriax calibrate``, ``stereotriax run``).
``runflow``
    ``tests/test_runflow.py``: its lab (cameras calibrated from rendered sheet photos)
    with the seed for the photos (the sheet photos: seed + 1), ``stereotriax run``.
``reference_frames``
    ``tests/test_reference_frames.py``: the secant modulus at 3e-4 with the stage start
    over 8 rest frames, ground truth + noise.
``notebook07``
    ``notebooks/07_small_strain_cycles.ipynb`` up to its rendered photos (the library
    API on ground truth + noise), the notebook's generator seeded with the seed.
``notebook09``
    ``notebooks/09_stiffness_degradation.ipynb`` whole, the rendered photos' noise
    seeded with the seed (the stages and the laboratory stay the notebook's: the
    typical one); photos in a temporary cache.

``tests/test_pipeline.py`` is not here: its photos have no noise, its numbers no seed.

Usage::

    python benchmarks/tolerances.py demo runflow --seeds 0-7
    python benchmarks/tolerances.py notebook09 --seeds 9,1,2,3,4,5

Slow: a few minutes a seed for the image scenarios on two cores.
"""

from __future__ import annotations

import argparse
import contextlib
import io as _io
import json
import math
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# --- the scenarios: seed -> {claim: value} ----------------------------------------------


def demo(seed: int, tmp: Path) -> dict:
    import re

    from stereotriax.demo import DemoSettings, run_demo
    from stereotriax.rig import Measurement
    from stereotriax.synthetic import ModifiedHyperbola

    s = replace(DemoSettings.quick(), seed=seed)
    out = tmp / "demo"
    summary = run_demo(out, settings=s)
    strains = Measurement.open(out / "results.nc").strains
    spread = float(np.nanstd(strains.eps_a.isel(time=3).values, ddof=1))
    text = (ROOT / "docs" / "measuring.md").read_text()
    # the section "Open the results in Jupyter": the block that opens results.nc
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    block = next(b for b in blocks if 'Measurement.open("results.nc")' in b)
    ns: dict = {}
    with _chdir(out):
        exec(compile(block, "measuring.md", "exec"), ns)
    eps, E = ns["eps_a"].values, ns["E"].values
    big = eps > 2e-3 - 1e-4
    docs = np.abs(E[big] / ModifiedHyperbola.kasaoka().secant(eps[big]) - 1)
    return {
        "calibration centre error, worst camera (mm)": max(
            c["centre_error_mm"] for c in summary["calibration"].values()
        ),
        "axial strain error, max over frames (1)": summary["axial_strain_max_abs_error"],
        "circumferential strain error, max over frames (1)": summary["specimen"][
            "eps_theta_max_abs_error"
        ],
        "3D RMS of the specimen's dots, first photo (mm)": summary["specimen"][
            "points_rms_first_mm"
        ],
        "stiffness error from 0.2 % (%)": summary["stiffness"]["max_abs_error_percent_from_0.2%"],
        "precision, worst axis (mm)": max(summary["precision"]["mm"].values()),
        "element eps_a noise (1)": summary["element_eps_a_noise"],
        "first loaded frame's spread / noise": spread / summary["element_eps_a_noise"],
        "docs cell: E_sec error above 0.19 % (1)": float(docs.max()),
    }


def _tests_module(name: str):
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        return __import__(name)
    finally:
        sys.path.pop(0)


def runflow(seed: int, tmp: Path) -> dict:
    from stereotriax import io
    from stereotriax.cli import main
    from stereotriax.rig import Measurement, check_stereo
    from stereotriax.strain import StrainMesh, face_average

    rf = _tests_module("test_runflow")
    lab = rf.make_lab(tmp / "lab", seed=seed)
    cfg = rf._write_config(lab, tmp)
    assert main(["run", str(cfg), "--quiet"]) == 0
    m = Measurement.open(tmp / "out" / "results.nc")
    reg = m.average["eps_a_regression"]
    st = m.stiffness
    big = rf.EPS >= 2e-3
    loc = st["E_sec"].sel(source="local_whole").values[big]
    pts = m.points
    mesh = StrainMesh.from_grid(pts, layout=lab["specimen"].grid)
    err = {}
    for axis in ("cell", "fitted"):
        er = face_average(mesh.strains(pts, axis=axis))["eps_r"].values
        err[axis] = float(np.sqrt(np.mean((er + rf.EPS / 2) ** 2)))
    grid = rf._grid(lab)
    first = {
        c: grid.detect(io.read_image(p[0], grey=False)) for c, p in rf._first_images(lab).items()
    }
    inside = (pts["miss_distance"] < pts["expected_miss"]).sum() / np.isfinite(pts["x"]).sum()
    return {
        "regression eps_a error, whole (1)": float(
            np.abs(reg.sel(domain="whole").values - rf.EPS).max()
        ),
        "regression eps_a error, middle third (1)": float(
            np.abs(reg.sel(domain="middle_third").values - rf.EPS).max()
        ),
        "local E_sec error from 0.2 % (1)": float(
            np.abs(loc / rf.LAW.secant(rf.EPS[big]) - 1).max()
        ),
        "nu_sec error from 0.1 % (1)": float(
            np.abs(st["nu_sec"].values[rf.EPS >= 1e-3] - 0.5).max()
        ),
        "nu error (1)": abs(float(st["nu"]) - 0.5),
        "eps_r rms error, cell axis (1)": err["cell"],
        "eps_r rms error, fitted / cell axis": err["fitted"] / err["cell"],
        "first-frame miss ratio, median": check_stereo(rf._face(lab), first)["median_ratio"],
        "points within the expected miss (fraction)": float(inside),
        "calibration rms, worst camera (px)": max(lab["rms"].values()),
    }


def reference_frames(seed: int, tmp: Path) -> dict:
    rf = _tests_module("test_reference_frames")
    from stereotriax.synthetic.experiments import measured_points

    specimen, gt = rf.truth.__wrapped__()
    pts = measured_points(
        gt, rng=np.random.default_rng(seed), sigma=(0.002, 0.002, 0.004), drift=0.0
    )
    m = rf._measurement(specimen, pts)
    sec = m.analyse(test_log=rf.LOG, height=150.0, reference_frames=rf.N_REST).stiffness
    e = float(sec["E_sec"].sel(source="local_whole").values[-1])
    return {"E_sec at 3e-4, relative error (1)": abs(e / rf.E_MPA - 1)}


def _run_notebook(path: Path, seeds: dict[str, str], *, stop: str | None = None) -> dict:
    """Run a notebook's code cells in one namespace (Agg, STEREOTRIAX_FAST=1), with the
    texts of ``seeds`` replaced; stop before the cell that holds ``stop``. Returns the
    namespace and, when the last cell ran, the headline JSON it printed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import nbformat

    os.environ["STEREOTRIAX_FAST"] = "1"
    sys.path.insert(0, str(path.parent))
    ns: dict = {"__name__": "__notebook__"}
    printed = _io.StringIO()
    cells = [c for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code"]
    with _chdir(path.parent):
        for k, cell in enumerate(cells):
            src = cell.source
            if stop is not None and stop in src:
                break
            for old, new in seeds.items():
                src = src.replace(old, new)
            with contextlib.redirect_stdout(printed) if k == len(cells) - 1 else _null():
                exec(compile(src, f"{path.name}[{k}]", "exec"), ns)
            plt.close("all")
    sys.path.remove(str(path.parent))
    text = printed.getvalue()
    ns["__headline__"] = json.loads(text) if text.strip() else None
    return ns


@contextlib.contextmanager
def _null():
    with contextlib.redirect_stdout(_io.StringIO()):
        yield


@contextlib.contextmanager
def _chdir(path):
    here = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(here)


def notebook07(seed: int, tmp: Path) -> dict:
    ns = _run_notebook(
        ROOT / "notebooks" / "07_small_strain_cycles.ipynb",
        {"np.random.default_rng(7)": f"np.random.default_rng({seed})"},
        stop="measure_stage",
    )
    lib, paper = ns["lib"], ns["PAPER_T3"]
    out = {}
    for case in ("NL", "L"):
        for p in (70, 250):
            e_h, e_g = np.mean(lib["over H", case, p]), np.mean(lib["global", case, p])
            out[f"E_global / E_H, {case} {p} kPa"] = e_g / e_h
            out[f"E_global / paper - 1, {case} {p} kPa"] = e_g / paper["global", case, p] - 1
    return out


def notebook09(seed: int, tmp: Path) -> dict:
    sys.path.insert(0, str(ROOT / "notebooks"))
    import image_pipeline

    sys.path.pop(0)
    image_pipeline.CACHE = tmp / "cache"  # the photos of other seeds stay out of the repo
    h = _run_notebook(
        ROOT / "notebooks" / "09_stiffness_degradation.ipynb", {"seed=9,": f"seed={seed},"}
    )["__headline__"]
    out = {}
    for case in ("NL", "L"):
        out[f"{case}: E_sec error from 0.01 %, images (%)"] = h[
            f"{case}_H_images_E_sec_max_abs_error_percent"
        ]
        out[f"{case}: E(0.01 %)/E0, images - truth"] = (
            h[f"{case}_H_images_E001_over_truth_E0"]
            - h[f"{case}_H_images_E001_truth_over_truth_E0"]
        )
        out[f"{case}: E(0.01 %)/E0, images - 0.9"] = h[f"{case}_H_images_E001_over_truth_E0"] - 0.9
    return out


SCENARIOS = {f.__name__: f for f in (demo, runflow, reference_frames, notebook07, notebook09)}


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="+", choices=sorted(SCENARIOS))
    ap.add_argument("--seeds", default="0-5", help="e.g. 0-7 or 7,1,2 (default 0-5)")
    args = ap.parse_args(argv)
    seeds = _seeds(args.seeds)
    for name in args.scenarios:
        rows: dict[str, list[float]] = {}
        for seed in seeds:
            with tempfile.TemporaryDirectory(prefix=f"tol_{name}_") as tmp:
                got = SCENARIOS[name](seed, Path(tmp))
            for k, v in got.items():
                rows.setdefault(k, []).append(float(v))
            print(f"{name} seed {seed}: " + json.dumps(got), flush=True)
        print(f"\n{name} over seeds {seeds}")
        for k, v in rows.items():
            a = np.array(v)
            print(
                f"  {k:<48} min {_g(a.min())}  median {_g(np.median(a))}  max {_g(a.max())}"
                f"   [{', '.join(_g(x) for x in a)}]"
            )
        print(flush=True)


def _g(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.3g}"


if __name__ == "__main__":
    main()
