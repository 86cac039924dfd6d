"""The demo is the tutorial: sheet photos and test photos to stiffness, as a user would.

Ground truth: the synthetic laboratory (true cameras, true strain, the stiffness law)
scores what ``stereotriax calibrate`` and ``stereotriax run`` measured from the
project folder's files alone. The demo photographs the typical laboratory
(``Laboratory.typical()``: the cell re-seated, warm water, distorting lenses, blur, ...)
while its files hold the nominal one. The tolerances come from the distribution over
the demo's seed 2026 (this run) and seeds 0-4 that ``benchmarks/tolerances.py demo``
prints in that laboratory; each says what it was, at about 1.6 times its largest value.
"""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from stereotriax import io
from stereotriax.config import check_keys, load_calibration_config, load_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_whole_chain_with_self_calibrated_cameras(tmp_path, monkeypatch, capsys):
    from stereotriax.demo import DemoSettings, run_demo

    summary = run_demo(tmp_path, settings=DemoSettings.quick())
    json.dumps(summary)  # plain data
    # the cameras the library calibrated itself from the rendered sheet photos:
    # distance of each calibrated camera centre from the true one, mm
    for name, c in summary["calibration"].items():
        assert c["centre_error_mm"] < 0.0125, (name, c)  # seeds: 0.0030-0.0078 mm, worst camera
    # image regression axial strain (whole height) against the true strain, every frame
    # (seeds: 1.8e-6 to 5.3e-6, median 3.9e-6; the ideal laboratory's 5.1e-6 to 8.1e-6)
    assert summary["axial_strain_max_abs_error"] < 8.5e-6, summary
    # the face-averaged circumferential strain (seeds: 1.1e-5 to 2.2e-5) and the 3D
    # position of the specimen's dots (seeds: 0.066-0.069 mm: the offset toward the
    # cameras that one pair cannot see, held at the typed axis, and the wall's radii
    # as typed; docs/algorithms.md, "The cell's pose")
    sp = summary["specimen"]
    assert sp["eps_theta_max_abs_error"] < 3.5e-5, sp
    assert sp["points_rms_first_mm"] < 0.11, sp
    assert sp["targets_scored"] == summary["targets_tracked"]
    # secant stiffness (same q) at 0.2 % axial strain and above (seeds: 0.075-0.29 %)
    st = summary["stiffness"]
    assert st["max_strain_percent"] >= 0.2
    assert st["max_abs_error_percent_from_0.2%"] < 0.5, st
    # precision against the better of assess.precision's two references, named
    prec = summary["precision"]
    assert prec["reference"] in ("relative", "drift")
    assert prec["mm"] == prec[f"{prec['reference']}_mm"]
    other = prec["drift_mm" if prec["reference"] == "relative" else "relative_mm"]
    assert sum(prec["mm"].values()) <= sum(other.values())
    assert max(prec["mm"].values()) < 0.0018  # seeds: 0.99-1.10 um on the worst axis
    # the printed summary says which reference the precision is against
    from stereotriax.cli import _print_demo

    _print_demo(summary)
    printed = capsys.readouterr().out
    words = {"drift": "the face's rigid motion", "relative": "the single plain reference dot"}
    assert words[prec["reference"]] in printed and "the better of the two references" in printed
    assert f"{prec['mm']['z'] * 1e3:.2f} um" in printed
    # the element strain noise stated on the figure: finite, far below the 0.4 % strain
    # (seeds: 1.22e-4 to 1.35e-4), and the scatter the map of a loaded frame carries: the
    # element strains of the first loaded photo scatter about their face mean by about
    # as much (seeds: ratio 0.94 to 1.15; later frames add the tracker's motion-dependent
    # error)
    noise = summary["element_eps_a_noise"]
    assert 0 < noise < 2.2e-4
    from stereotriax.rig import Measurement

    first = Measurement.open(tmp_path / "results.nc").strains.eps_a.isel(time=3).values
    spread = np.nanstd(first, ddof=1)
    assert 0.75 < spread / noise < 1.4, (spread, noise)
    # the summary names the laboratory and the cell it rendered apart from the typed one
    assert summary["laboratory"]["name"] == "typical"
    assert any(d.startswith("axis_point") for d in summary["cell"]["rendered_differs"])
    assert summary["cell"]["refined"]["front"]["fitted"]
    assert "the front face's cell axis refined from the first frame" in printed
    # the project a user would have; summary.json lists every file the demo wrote
    on_disk = sorted(
        p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()
    )
    assert summary["files"] == on_disk
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    for f in (
        "sheet/sheet.pdf",
        "calibrate.toml",
        "test.toml",
        "log.csv",
        "cameras.json",
        "results.nc",
        "demo.png",
        "summary.json",
        "calibration-report/summary.json",
    ):
        assert f in summary["files"], f
    n_photos = sum(f.startswith("photos/") for f in summary["files"])
    assert n_photos == 2 * summary["stiffness"]["frames"]
    assert "front_left" in io.load_calibration_info(tmp_path / "cameras.json")
    head = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    cols = ["datetime", "load_kN", "cell_kPa", "pore_kPa", "ext_disp_mm", "dV_mm3", "water_C"]
    assert head == cols
    assert len(list((tmp_path / "photos" / "front_left").glob("*.jpg"))) == st["frames"]
    assert io.exif_time(next((tmp_path / "photos" / "front_right").glob("*.jpg"))) is not None
    # the measurement came from the project's files alone: the commands a user runs on
    # the folder reproduce it exactly
    from stereotriax.cli import main
    from stereotriax.rig import Measurement

    demo_E = Measurement.open(tmp_path / "results.nc").stiffness["E_sec"].values
    (tmp_path / "results.nc").rename(tmp_path / "demo_results.nc")
    assert main(["calibrate", str(tmp_path / "calibrate.toml")]) == 0
    assert main(["run", str(tmp_path / "test.toml"), "--quiet"]) == 0
    again = Measurement.open(tmp_path / "results.nc").stiffness["E_sec"].values
    np.testing.assert_array_equal(again, demo_E)
    # the commented examples are this project's configuration files
    for name, load in (("calibrate.toml", load_calibration_config), ("test.toml", load_config)):
        shutil.copy(ROOT / "examples" / name, tmp_path / f"example_{name}")
        load(tmp_path / f"example_{name}")
    # the docs' Jupyter cell runs on the project and gives the law's secant stiffness
    text = (ROOT / "docs" / "measuring.md").read_text()
    # the section "Open the results in Jupyter": the block that opens results.nc
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    block = next(b for b in blocks if 'Measurement.open("results.nc")' in b)
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(block, "measuring.md", "exec"), ns)
    from stereotriax.synthetic import ModifiedHyperbola

    eps, E = ns["eps_a"].values, ns["E"].values
    big = eps > 2e-3 - 1e-4
    true = ModifiedHyperbola.kasaoka().secant(eps[big])  # at the measured strain
    # seeds: 0.03-0.26 % at most
    assert big.any() and np.all(np.abs(E[big] / true - 1) < 0.0042), (E[big], true)


def test_demo_toml_files_are_valid(tmp_path):
    """The demo's TOML text is what the loaders accept (checked without rendering)."""
    from stereotriax import demo
    from stereotriax.config import _CAL_CAMERA_KEYS, _CAL_KEYS
    from stereotriax.sheet import CalibrationSheet

    def loads(text):
        (tmp_path / "x.toml").write_text(text)
        return io.read_config(tmp_path / "x.toml")

    cal = loads(demo._calibrate_toml(CalibrationSheet()))
    check_keys(cal["calibration"], _CAL_KEYS, "[calibration]")
    for c in cal["calibration"]["cameras"]:
        check_keys(c, _CAL_CAMERA_KEYS, "camera")
    run = loads(demo._test_toml(3))
    assert run["test"]["stationary"] == [0, 3]
    assert run["faces"][0]["cell"] == demo.NOMINAL_CELL
    extra = loads(demo.specimen_and_log_sections())
    assert extra["log"]["columns"]["time"] == "datetime"
    assert extra["specimen"] == {"height": 150.0, "diameter": 75.0, "dot_diameter": 2.5}
    assert "[specimen]" in demo._test_toml(3)  # switched on: run goes to the stiffness


def test_demo_project_writers_for_several_faces(tmp_path):
    """Several faces: one sheet and calibrate-<face>.toml each, test.toml names them."""
    from stereotriax import demo
    from stereotriax.config import _CAL_KEYS
    from stereotriax.sheet import CalibrationSheet

    def loads(text):
        (tmp_path / "x.toml").write_text(text)
        return io.read_config(tmp_path / "x.toml")

    faces = {"front": ("front_left", "front_right"), "rear": ("rear_left", "rear_right")}
    run = loads(demo._test_toml(0, faces=faces, layout="staggered"))
    assert "stationary" not in run["test"]
    assert run["grid"]["layout"] == "staggered"
    assert [f["calibration"] for f in run["faces"]] == ["cameras-front.json", "cameras-rear.json"]
    assert [c["images"] for c in run["faces"][1]["cameras"]] == [
        "photos/rear_left",
        "photos/rear_right",
    ]
    cal = loads(demo._calibrate_toml(CalibrationSheet(), faces["rear"], "-rear"))
    check_keys(cal["calibration"], _CAL_KEYS, "[calibration]")
    assert cal["calibration"]["output"] == "cameras-rear.json"
    assert cal["calibration"]["report"] == "calibration-report-rear"
    assert cal["calibration"]["sheet"]["csv"] == "sheet-rear/sheet.csv"
    assert [c["photos"] for c in cal["calibration"]["cameras"]] == [
        ["calibration-rear/rear_left"],
        ["calibration-rear/rear_right"],
    ]
    # written_files lists what is on disk, relative and sorted
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "c.txt").write_text("x")
    assert "a/b/c.txt" in demo.written_files(tmp_path)
