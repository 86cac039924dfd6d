"""The run configuration: every table strict, [specimen] and [log] read and converted,
and the command line (options after the sub-command, ``python -m stereotriax``).

Every value's type and range: tests/test_config_values.py.
"""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from stereotriax.cli import build_parser
from stereotriax.config import load_config, read_log
from stereotriax.errors import ConfigurationError

pytest.importorskip("stereotriax.synthetic.rig")


@pytest.fixture
def project(tmp_path, write_run_project):
    """A project folder (tests/conftest.py): run.toml, cameras file, photos, a log."""
    return write_run_project(tmp_path)


def test_good_configuration_loads(project):
    rc = load_config(project)
    face = rc.test.faces[0]
    assert face.rms_px == {"front_left": 0.12, "front_right": 0.2}
    assert rc.specimen == {"height": 150.0, "diameter": 75.0}
    assert rc.report == project.parent / "report"
    assert rc.stationary == slice(0, 2)
    assert rc.test.axis == "cell"  # one face: the fitted axis would follow one arc


MISSPELT = [
    ('checkpoint = "ck"', 'chekpoint = "ck"', r"\[output\].*chekpoint.*checkpoint"),
    ('row_colour = "red"', 'row_color = "red"', r"\[grid\].*row_color.*row_colour"),
    ('method = "icgn"', 'metod = "icgn"', r"\[tracker\].*metod.*method"),
    ("chunk = 4", "chunck = 4", r"\[test\].*chunck.*chunk"),
    ("height = 150.0", "heigth = 150.0", r"\[specimen\].*heigth.*height"),
    ("time_offset = 12.0", "time_ofset = 12.0", r"\[log\].*time_ofset.*time_offset"),
    ('axial_load = "F_N"', 'axial_lod = "F_N"', r"\[log.columns\].*axial_lod.*axial_load"),
    ('axial_load = "N"', 'axial_loads = "N"', r"\[log.units\].*axial_loads.*axial_load"),
    ("cell = {", "cel = {", r"faces\[0\].*'cel'.*calibration"),
    ("inner_radius = 115.0", "inner_raduis = 115.0", r"faces\[0\].cell.*inner_raduis"),
    ("clock_offset = 0.0", "clock_ofset = 0.0", r"faces\[0\].cameras\[0\].*clock_ofset"),
    ("[specimen]", "[speciman]", r"unknown section.*speciman.*specimen"),
]


@pytest.mark.parametrize(("good", "bad", "message"), MISSPELT, ids=[m[1] for m in MISSPELT])
def test_every_table_rejects_a_misspelt_key(project, good, bad, message):
    text = project.read_text()
    assert good in text
    project.write_text(text.replace(good, bad, 1))
    with pytest.raises(ConfigurationError, match=message):
        load_config(project)


def test_log_units_signs_and_numeric_time(project):
    rc = load_config(project)
    ds = read_log(rc.log)
    # minutes -> s, plus time_offset; N -> kN; cm -> mm; cm3 -> mm3, negated
    assert_allclose(ds["time"].values, [12.0, 72.0, 132.0])
    assert_allclose(ds["axial_load"].values, [0.0, 0.1, 0.18])
    assert_allclose(ds["ram_displacement"].values, [0.0, 0.1, 0.2])
    assert_allclose(ds["volume_change"].values, [0.0, 1500.0, 3000.0])
    assert ds["axial_load"].attrs["units"] == "kN"


def test_log_date_times_align_to_the_photos_clock(project, tmp_path):
    stamps = pd.date_range("2026-03-01T09:59:50", periods=3, freq="30s")
    frame = pd.read_csv(tmp_path / "log.csv")
    frame["when"] = stamps.strftime("%Y-%m-%dT%H:%M:%S+01:00")  # a zone: dropped
    frame.to_csv(tmp_path / "log.csv", index=False)
    text = project.read_text().replace('time = "t_min"', 'time = "when"')
    project.write_text(text.replace('time = "min"\n', ""))
    rc = load_config(project)
    start = next(iter(rc.series.values())).times[0]  # 10:00:00 (EXIF)
    ds = read_log(rc.log, photo_start=start)
    assert_allclose(ds["time"].values, [-10.0 + 12, 20.0 + 12, 50.0 + 12])
    with pytest.raises(ConfigurationError, match="no EXIF time"):
        read_log(rc.log, photo_start=np.datetime64("NaT"))


def test_log_missing_column_names_it(project, tmp_path):
    log = tmp_path / "log.csv"
    log.write_text(log.read_text().replace("pore", "u_kPa"))
    rc = load_config(project)
    with pytest.raises(ConfigurationError, match=r"lacks the column.*pore_pressure.*u_kPa"):
        read_log(rc.log)


def test_deviator_stress_may_replace_the_load(project, tmp_path):
    text = project.read_text().replace('axial_load = "F_N"', 'deviator_stress = "q_kPa"')
    project.write_text(text.replace('axial_load = "N"\n', ""))
    ds = read_log(load_config(project).log)
    assert "axial_load" not in ds
    assert_allclose(ds["deviator_stress"].values, [0.0, 22.6, 40.7])
    assert ds["deviator_stress"].attrs["units"] == "kPa"


def test_verbose_after_the_sub_command():
    parser = build_parser()
    assert parser.parse_args(["run", "test.toml", "-v"]).verbose is True
    assert parser.parse_args(["-v", "run", "test.toml"]).verbose is True
    assert parser.parse_args(["run", "test.toml"]).verbose is False
    assert parser.parse_args(["export", "r.nc", "--verbose"]).verbose is True


def test_python_m_stereotriax(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "stereotriax", "run", str(tmp_path / "none.toml"), "-v"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 2
    assert "stereotriax: error:" in out.stderr and "does not exist" in out.stderr
    assert "unrecognized" not in out.stderr


def test_the_reference_page_is_current():
    """docs/configuration.md is what the declarations write (docs/conf.py rewrites it)."""
    from pathlib import Path

    from stereotriax.config import reference

    page = Path(__file__).resolve().parents[1] / "docs" / "configuration.md"
    assert page.read_text(encoding="utf-8") == reference(), "run the docs build to refresh it"
