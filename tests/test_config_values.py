"""Typed configuration: every value of every table of both TOML files checked.

One parametrised test per table: for each of its keys a value of the wrong type and
one out of range (or not among the choices), each refused with a ConfigurationError
that names the file, the key with its table, the value as written and what was
expected. The cases are written here by hand, not drawn from the declarations they
test; a completeness check holds every declared key to at least two cases. The good
files (this module's, the examples', the demo's) load unchanged, and no value of any
type reaches a user as anything but a ConfigurationError.
"""

import re
from pathlib import Path

import numpy as np
import pytest

from stereotriax import io
from stereotriax._schema import QUANTITIES  # the quantities a log may hold
from stereotriax.config import load_calibration_config, load_config
from stereotriax.errors import ConfigurationError

pytest.importorskip("stereotriax.synthetic.rig")  # the project's cameras
ROOT = Path(__file__).resolve().parents[1]

CALIBRATION = """\
[calibration]
output = "cameras.json"
report = "report"
cell_outer_radius = 133.0
rms_threshold = 0.3

[calibration.sheet]
outer_radius = 133.0

[calibration.grid]
row_colour = "red"

[[calibration.cameras]]
name = "front_left"
photos = ["photos/front_left"]

[calibration.cameras.intrinsics]
images = "photos/front_left"
columns = 9
rows = 6
"""


@pytest.fixture(scope="module")
def project(tmp_path_factory, write_run_project):
    """A project folder (tests/conftest.py): run.toml, cameras file, photos, a log."""
    root = tmp_path_factory.mktemp("typed")
    write_run_project(root)
    return root


@pytest.fixture(scope="module")
def run_text(project):
    """The good run file's text, every table in it."""
    return (project / "run.toml").read_text()


def _set(text: str, header: str, key: str, value: str) -> str:
    """``key = value`` as the first line of the first table ``header`` (replacing it)."""
    lines = text.splitlines()
    i = lines.index(header)
    j = next((k for k in range(i + 1, len(lines)) if lines[k].startswith("[")), len(lines))
    body = [line for line in lines[i + 1 : j] if not re.match(rf"{key}\s*=", line)]
    return "\n".join([*lines[: i + 1], f"{key} = {value}", *body, *lines[j:]]) + "\n"


def _set_cell(text: str, key: str, value: str | None, **more) -> str:
    """The face's inline cell with ``key = value`` and ``more`` (None: without that key)."""
    cell = {"outer_radius": "133.0", "inner_radius": "115.0"}
    for k, v in {key: value, **more}.items():
        cell.pop(k, None)
        if v is not None:
            cell[k] = v
    inline = "{ " + ", ".join(f"{k} = {v}" for k, v in cell.items()) + " }"
    return re.sub(r"cell = \{.*\}", lambda _: f"cell = {inline}", text)


def _refused(path: Path, load, where: str, shown: str, expected: str) -> str:
    """Loading ``path`` is refused naming the file, ``where``, ``shown`` and ``expected``."""
    with pytest.raises(ConfigurationError) as info:
        load(path)
    msg = str(info.value)
    for part in (str(path), where, shown, expected):
        assert part in msg, (part, msg)
    return msg


# --- the run file --------------------------------------------------------------------

OUTPUT = [
    ("path", "5", "expected a path"),
    ("path", '""', "expected a path"),
    ("checkpoint", "true", "expected a path"),
    ("checkpoint", '" "', "expected a path"),
    ("report", "3", "expected a path (a string, relative to the configuration file), or false"),
    ("report", "true", ", or false"),
    ("report_frames", "3", "expected a list"),
    ("report_frames", "[]", "(at least 1)"),
    ("report_frames", "[1.5]", "each an integer"),
]

GRID = [
    ("layout", "1", 'one of "square", "staggered"'),
    ("layout", '"hexagonal"', 'one of "square", "staggered"'),
    ("dot_diameter", '"8"', "write 8, without quotes"),
    ("dot_diameter", "0.5", "a number > 1 (pixel)"),
    ("pitch", "5", "a list of 2 values"),
    ("pitch", "[0, 20]", "each a number > 0"),
    ("pitch", "[10, 20, 30]", "(it has 3)"),
    ("polarity", "true", 'one of "auto", "dark", "light"'),
    ("polarity", '"bright"', 'one of "auto", "dark", "light"'),
    ("block_factor", '"5"', "without quotes"),
    ("block_factor", "30", "a number from 1 to 20"),
    ("offset", "[15]", "a number from -255 to 255"),
    ("offset", "300", "a number from -255 to 255"),
    ("row_colour", "5", "a colour name"),
    ("row_colour", '"purple"', '"red", "green"'),
    ("row_colour", "[1, 2]", "or [r, g, b]"),
    ("column_colour", "[300, 0, 0]", "or [r, g, b] (0-1 or 0-255)"),
    ("column_colour", "1.5", "a colour name"),
    ("origin_colour", "true", "a colour name"),
    ("origin_colour", '"violet"', "a colour name"),
    ("membrane_colour", "false", "[r, g, b] (0-1 or 0-255)"),
    ("membrane_colour", "[-1, 0, 0]", "[r, g, b] (0-1 or 0-255)"),
    ("markers", '"0,0"', "a list of values (at least 2)"),
    ("markers", "[[0, 0]]", "(it has 1)"),
    ("markers", "[[0, 0, 1], [1, 0]]", "a list of 2 values, each an integer"),
    ("min_circularity", '"0.7"', "without quotes"),
    ("min_circularity", "1.0", "a number >= 0 and < 1"),
    ("area_factor", "true", "a number > 1"),
    ("area_factor", "1.0", "a number > 1"),
    ("tolerance", '"0.3"', "without quotes"),
    ("tolerance", "0.5", "a number > 0 and < 0.5 (lattice units)"),
    ("max_gap", "1.5", "an integer >= 0"),
    ("max_gap", "-1", "an integer >= 0"),
    ("centroid", "1", 'one of "binary", "weighted"'),
    ("centroid", '"median"', 'one of "binary", "weighted"'),
    ("method", "1", 'one of "fast", "opencv"'),
    ("method", '"slow"', 'one of "fast", "opencv"'),
]

TRACKER = [
    ("method", "1", 'one of "icgn", "biquadratic"'),
    ("method", '"ncc"', 'one of "icgn", "biquadratic"'),
    ("method", '"ICGN"', 'did you mean "icgn"?'),
    ("template", "true", 'one of "reference", "previous", "auto"'),
    ("template", '"first"', 'one of "reference", "previous", "auto"'),
    ("subset_radius", "7.5", "an integer >= 3"),
    ("subset_radius", "2", "an integer >= 3"),
    ("search", '"2"', "without quotes"),
    ("search", "6", "an integer from 1 to 5"),
    ("zncc_threshold", '"0.9"', "without quotes"),
    ("zncc_threshold", "1.0", "a number > 0 and < 1"),
    ("min_zncc", "true", "a number > 0 and < 1"),
    ("min_zncc", "0", "a number > 0 and < 1"),
    ("mistrack_tol", '"0.5"', "without quotes"),
    ("mistrack_tol", "0", "a number > 0 (pixel)"),
    ("neighbours", "8.0", "write 8, without a decimal point"),
    ("neighbours", "2", "an integer >= 3"),
    ("min_contrast", "[]", "a number > 0 and < 1"),
    ("min_contrast", "1.5", "a number > 0 and < 1"),
    ("order", '"5"', "one of 3, 5"),
    ("order", "4", "one of 3, 5"),
    ("max_iter", "2.5", "an integer >= 1"),
    ("max_iter", "0", "an integer >= 1"),
    ("tol", '"1e-3"', "without quotes"),
    ("tol", "-1", "a number > 0 (pixel)"),
    ("progress", '"true"', "write true, without quotes"),
    ("progress", "1", "true or false"),
    ("ptv", "1", 'one of "auto", "always"'),
    ("ptv", '"never"', 'one of "auto", "always"'),
    ("gradient", "1", 'one of "central", "spline"'),
    ("gradient", '"sobel"', 'one of "central", "spline"'),
    ("subset_pixels", "1", 'one of "edge", "all"'),
    ("subset_pixels", '"some"', 'one of "edge", "all"'),
]

TEST = [
    ("stationary", "3", "a list of 2 values, each an integer >= 0"),
    ("stationary", "[-1, 2]", "each an integer >= 0"),
    ("chunk", '"25"', "write 25, without quotes"),
    ("chunk", "1", "an integer >= 2"),
    ("axis", "1", 'one of "cell", "fitted", "rigid"'),
    ("axis", '"fited"', 'one of "cell", "fitted", "rigid"'),
    ("refine", '"false"', "write false, without quotes"),
    ("refine", "0", "true or false"),
    ("split", "1", 'one of "cameras", "time"'),
    ("split", '"frames"', 'one of "cameras", "time"'),
    ("miss_tolerance", '"5"', "write 5, without quotes"),
    ("miss_tolerance", "1.0", "a number > 1"),
    ("reference_frames", "1.0", "write 1, without a decimal point"),
    ("reference_frames", "0", "an integer >= 1"),
    ("fit_cell", '"true"', "write true, without quotes"),
    ("fit_cell", "1", "true or false"),
    ("face_miss_ratio", '"3"', "write 3, without quotes"),
    ("face_miss_ratio", "1.0", "a number > 1"),
]

SPECIMEN = [
    ("height", '"150"', "without quotes"),
    ("height", "-150.0", "a number > 0 (mm)"),
    ("diameter", "true", "a number > 0 (mm)"),
    ("diameter", "0", "a number > 0 (mm)"),
    ("dot_diameter", '"2.5"', "without quotes"),
    ("dot_diameter", "-1", "a number > 0 (mm)"),
    ("mid_height", '"75"', "a number (mm)"),
    ("mid_height", "nan", "a number (mm)"),
]

LOG = [
    ("path", "5", "expected a path"),
    ("path", '""', "expected a path"),
    ("time_offset", '"12"', "without quotes"),
    ("time_offset", "inf", "a number (s)"),
    ("columns", "5", "expected a table"),
    ("units", '"kN"', "expected a table"),
    ("negate", '"volume_change"', 'write ["volume_change"]'),
    ("negate", '["volume"]', 'each one of "axial_load"'),
    ("separator", "1", "a non-empty string"),
    ("separator", '""', "a non-empty string"),
    ("decimal", "1", 'one of ".", ","'),
    ("decimal", '";"', 'one of ".", ","'),
    ("max_gap", '"600"', "without quotes"),
    ("max_gap", "0", "a number > 0 (s)"),
    ("expand_cell", '"true"', "write true, without quotes"),
    ("expand_cell", "1", "true or false"),
    ("wall_modulus", '"3000"', "without quotes"),
    ("wall_modulus", "0", "a number > 0 (MPa)"),
    ("wall_poisson", '"0.37"', "without quotes"),
    ("wall_poisson", "0.5", "a number > 0 and < 0.5"),
]

LOG_COLUMNS = [("time", "5", "a non-empty string"), ("time", '""', "a non-empty string")]
LOG_COLUMNS += [(q, v, "a non-empty string") for q in QUANTITIES for v in ("5", '""')]

LOG_UNITS = [
    ("time", "60", 'one of "s", "min", "h"'),
    ("time", '"days"', 'one of "s", "min", "h"'),
    ("axial_load", "1", 'one of "N", "kN", "MN"'),
    ("axial_load", '"lbf"', 'one of "N", "kN", "MN"'),
    ("axial_load", '"kn"', 'did you mean "kN"?'),
    ("cell_temperature", "20", 'one of "degC"'),
    ("cell_temperature", '"K"', 'one of "degC"'),
    ("deviator_stress", "1", 'one of "Pa", "kPa", "MPa", "bar", "psi"'),
    ("deviator_stress", '"atm"', 'one of "Pa", "kPa"'),
    ("cell_pressure", "true", 'one of "Pa", "kPa"'),
    ("cell_pressure", '"kpa"', 'did you mean "kPa"?'),
    ("pore_pressure", "[1]", 'one of "Pa", "kPa"'),
    ("pore_pressure", '"mbar"', 'one of "Pa", "kPa"'),
    ("ram_displacement", "1", 'one of "um", "mm", "cm", "m", "in"'),
    ("ram_displacement", '"ft"', 'one of "um", "mm"'),
    ("volume_change", "1", 'one of "mm3", "cm3"'),
    ("volume_change", '"gal"', 'one of "mm3", "cm3"'),
]

PHOTO_TIMES = [
    ("source", "1", 'one of "exif", "name", "csv", "index", "mtime"'),
    ("source", '"gps"', 'one of "exif", "name", "csv", "index", "mtime"'),
    ("pattern", "5", "a non-empty string"),
    ("pattern", '""', "a non-empty string"),
    ("csv", "5", "expected a path"),
    ("csv", '""', "expected a path"),
    ("interval", '"60"', "without quotes"),
    ("interval", "0", "a number > 0 (s)"),
    ("start", "5", "a date-time"),
    ("start", '"yesterday"', "a date-time"),
    ("first_index", "1.5", "an integer >= 0"),
    ("first_index", "-1", "an integer >= 0"),
    ("tolerance", '"1"', "without quotes"),
    ("tolerance", "0", "a number > 0 (s)"),
]

CAMERA = [
    ("name", "5", "a non-empty string"),
    ("name", '""', "a non-empty string"),
    ("images", "5", "expected a path"),
    ("images", '""', "expected a path"),
    ("clock_offset", '"0"', "without quotes"),
    ("clock_offset", "nan", "a number (s)"),
]

RUN_TABLES = {
    "[output]": OUTPUT,
    "[grid]": GRID,
    "[tracker]": TRACKER,
    "[test]": TEST,
    "[specimen]": SPECIMEN,
    "[log]": LOG,
    "[log.columns]": LOG_COLUMNS,
    "[log.units]": LOG_UNITS,
    "[photo_times]": PHOTO_TIMES,
}


def _ids(cases):
    return [f"{k}={v}" for k, v, *_ in cases]


def _table_test(header, cases, *, calibration=False, where=None):
    """The parametrised test of one table: each case refused, named as it should be."""

    @pytest.mark.parametrize(("key", "value", "expected"), cases, ids=_ids(cases))
    def test(project, run_text, cal_project, key, value, expected):
        root, text, load = (
            (cal_project, CALIBRATION, load_calibration_config)
            if calibration
            else (project, run_text, load_config)
        )
        path = root / f"{header.strip('[]')}.toml"
        path.write_text(_set(text, header, key, value))
        _refused(path, load, (where or f"{header}.{{key}}").format(key=key), value, expected)

    return test


test_output_values = _table_test("[output]", OUTPUT)


test_grid_values = _table_test("[grid]", GRID)


test_tracker_values = _table_test("[tracker]", TRACKER)


test_test_values = _table_test("[test]", TEST)


def test_stationary_start_before_stop(project, run_text):
    path = project / "stationary.toml"
    path.write_text(_set(run_text, "[test]", "stationary", "[2, 0]"))
    _refused(path, load_config, "[test].stationary", "[2, 0]", "start < stop")


test_specimen_values = _table_test("[specimen]", SPECIMEN)


@pytest.mark.parametrize(("key", "value", "expected"), LOG, ids=_ids(LOG))
def test_log_values(project, run_text, key, value, expected):
    text = run_text
    if key in ("columns", "units"):  # the sub-table written as a value instead
        text = text.replace(f"[log.{key}]", "[ignored]")
        text = re.sub(r"\[ignored\]\n(\w+ = .*\n)+", "", text)
    path = project / "log.toml"
    path.write_text(_set(text, "[log]", key, value))
    where = f"[log.{key}]" if key in ("columns", "units") else f"[log].{key}"
    _refused(path, load_config, where, value, expected)


def test_log_units_and_the_mapping(project, run_text):
    path = project / "both.toml"
    path.write_text(_set(run_text, "[log.columns]", "deviator_stress", '"q"'))
    _refused(path, load_config, "[log.columns]", "deviator_stress", "map one")
    path.write_text(_set(run_text, "[log]", "path", '"nolog.csv"'))
    _refused(path, load_config, "[log].path", "nolog.csv", "does not exist")


test_log_columns_values = _table_test("[log.columns]", LOG_COLUMNS)


test_log_units_values = _table_test("[log.units]", LOG_UNITS)


test_photo_times_values = _table_test("[photo_times]", PHOTO_TIMES)


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ('source = "name"', "needs pattern"),
        ('source = "csv"', "needs csv"),
        ('source = "index"', "needs interval"),
        ('source = "exif"\ninterval = 60.0', "interval do(es) not apply to source 'exif'"),
        ('source = "name"\npattern = "%Y%m%d"', "must give a whole date-time"),
        ('source = "name"\npattern = "%Y%m%d_%H%M%S_%q"', "%q is not supported"),
        ('source = "index"\ninterval = 1.0\npattern = "(?P<frame>\\\\d+)"', "unknown group"),
        ('source = "csv"\ncsv = "none.csv"', "cannot read the times file"),
    ],
)
def test_photo_times_options_fit_together(project, run_text, options, expected):
    path = project / "options.toml"
    path.write_text(
        run_text.replace('[photo_times]\nsource = "exif"', f"[photo_times]\n{options}")
    )
    msg = _refused(path, load_config, "[photo_times]", "", expected)
    assert "[photo_times]: " in msg


FACE = [
    ("name", "5", "a non-empty string"),
    ("name", '""', "a non-empty string"),
    ("calibration", "5", "expected a path"),
    ("calibration", '""', "expected a path"),
    ("cell", "5", "expected a table"),
    ("cell", "{ }", "needs 'outer_radius'"),
]


@pytest.mark.parametrize(("key", "value", "expected"), FACE, ids=_ids(FACE))
def test_face_values(project, run_text, key, value, expected):
    text = run_text if key != "cell" else re.sub(r"cell = \{.*\}\n", "", run_text)
    path = project / "face.toml"
    path.write_text(_set(text, "[[faces]]", key, value))
    where = "faces[0].cell" if key == "cell" else f"faces[0].{key}"
    _refused(path, load_config, where, "" if value == "{ }" else value, expected)


def test_face_cameras_value(project, run_text):
    bare = run_text[: run_text.index("[[faces.cameras]]")]
    path = project / "cameras.toml"
    path.write_text(_set(bare, "[[faces]]", "cameras", "5"))
    _refused(path, load_config, "faces[0].cameras", "5", "expected an array of tables")
    one = '[{ name = "front_left", images = "photos/front_left" }]'
    path.write_text(_set(bare, "[[faces]]", "cameras", one))
    _refused(path, load_config, "faces[0]", "1 camera(s)", "stereo needs at least two")


CELL = [
    ("outer_radius", '"133"', "without quotes"),
    ("outer_radius", "-1.0", "a number > 0 (mm)"),
    ("inner_radius", '"115"', "without quotes"),
    ("inner_radius", "0", "a number > 0 (mm)"),
    ("n_air", '"1"', "without quotes"),
    ("n_air", "0.5", "a number >= 1"),
    ("n_wall", "true", "a number >= 1"),
    ("n_wall", "0.9", "a number >= 1"),
    ("n_water", '"1.33"', "without quotes"),
    ("n_water", "0.99", "a number >= 1"),
    ("axis_point", "0", "a list of 3 values, each a number"),
    ("axis_point", "[0, 0]", "(it has 2)"),
    ("axis_direction", '"y"', "a list of 3 values, each a number"),
    ("axis_direction", "[0, nan, 0]", "each a number"),
]


@pytest.mark.parametrize(("key", "value", "expected"), CELL, ids=_ids(CELL))
def test_cell_values(project, run_text, key, value, expected):
    path = project / "cell.toml"
    path.write_text(_set_cell(run_text, key, value))
    _refused(path, load_config, f"faces[0].cell.{key}", value, expected)


def test_cell_needs_both_radii(project, run_text):
    # the case: the outer radius alone kept the paper's 115 mm inner radius
    path = project / "radii.toml"
    for given, missing in (("outer_radius", "inner_radius"), ("inner_radius", "outer_radius")):
        path.write_text(_set_cell(run_text, missing, None, **{given: "150.0"}))
        msg = _refused(path, load_config, "faces[0].cell", f"needs '{missing}'", "a number > 0")
        assert "mm" in msg
    path.write_text(_set_cell(run_text, "outer_radius", "115.0", inner_radius="133.0"))
    _refused(path, load_config, "faces[0].cell", "inner_radius (133.0)", "smaller than outer")
    path.write_text(_set_cell(run_text, "axis_direction", "[0, 0, 0]"))
    _refused(path, load_config, "faces[0].cell", "axis_direction", "non-zero")


test_camera_values = _table_test("[[faces.cameras]]", CAMERA, where="faces[0].cameras[0].{key}")


# --- the calibration file ------------------------------------------------------------

CALIBRATION_CASES = [
    ("output", "5", "expected a path"),  # the case: a bare TypeError
    ("output", '""', "expected a path"),
    ("report", "false", "expected a path"),
    ("report", '""', "expected a path"),
    ("cell_outer_radius", '"133"', "without quotes"),
    ("cell_outer_radius", "0", "a number > 0 (mm)"),
    ("rms_threshold", '"0.5"', "without quotes"),
    ("rms_threshold", "0", "a number > 0 (pixel)"),
    ("distortion", "1", 'one of "none", "k1", "k1k2", "brown"'),
    ("distortion", '"k1k2k3"', 'one of "none", "k1", "k1k2", "brown"'),
    ("min_points", "30.5", "an integer >= 6"),
    ("min_points", "5", "an integer >= 6"),
    ("perspective_correction", '"true"', "write true, without quotes"),
    ("perspective_correction", "1", "true or false"),
    ("sheet", "5", "expected a table"),
    ("grid", '"red"', "expected a table"),
    ("cameras", "5", "expected an array of tables"),
]

SHEET = [
    ("csv", "5", "expected a path"),
    ("csv", '""', "expected a path"),
    ("outer_radius", '"133"', "without quotes"),
    ("outer_radius", "0", "a number > 0 (mm)"),
    ("pitch", "true", "a number > 0 (mm)"),
    ("pitch", "-1", "a number > 0 (mm)"),
    ("dot_diameter", '"4"', "without quotes"),
    ("dot_diameter", "0", "a number > 0 (mm)"),
    ("n_rows", "15.0", "write 15, without a decimal point"),
    ("n_rows", "2", "an integer >= 3"),
    ("n_columns", '"27"', "an integer >= 3"),
    ("n_columns", "2", "an integer >= 3"),
    ("reference_row", "1.5", "an integer >= 0"),
    ("reference_row", "-1", "an integer >= 0"),
    ("reference_column", '"13"', "an integer >= 0"),
    ("reference_column", "-1", "an integer >= 0"),
    ("reference_height", '"75"', "a number (mm)"),
    ("reference_height", "nan", "a number (mm)"),
    ("reference_angle", '"pi"', "a number (rad)"),
    ("reference_angle", "inf", "a number (rad)"),
    ("thickness", '"0.1"', "without quotes"),
    ("thickness", "-0.1", "a number >= 0 (mm)"),
    ("margin", '"10"', "without quotes"),
    ("margin", "0", "a number > 0 (mm)"),
    ("row_colour", "1", 'one of "red", "green"'),
    ("row_colour", '"purple"', 'one of "red", "green"'),
    ("column_colour", "[0, 1, 0]", 'one of "red", "green"'),
    ("column_colour", '"Green"', 'did you mean "green"?'),
    ("name", "5", "a non-empty string"),
    ("name", '""', "a non-empty string"),
]

CAL_CAMERA = [
    ("name", "5", "a non-empty string"),
    ("name", '""', "a non-empty string"),
    ("photos", "5", "a path or a list of paths"),
    ("photos", "[]", "a path or a list of paths"),
    ("distortion", "1", 'one of "none", "k1"'),
    ("distortion", '"fisheye"', 'one of "none", "k1"'),
    ("intrinsics", "5", "expected a table"),
]

INTRINSICS = [
    ("images", "5", "a path or a list of paths"),
    ("images", "[]", "a path or a list of paths"),
    ("pattern", "1", 'one of "chessboard", "circles", "asymmetric_circles"'),
    ("pattern", '"checkerboard"', 'one of "chessboard", "circles"'),
    ("columns", "9.0", "write 9, without a decimal point"),
    ("columns", "1", "an integer >= 2"),
    ("rows", '"6"', "write 6, without quotes"),
    ("rows", "1", "an integer >= 2"),
    ("spacing", '"25"', "without quotes"),
    ("spacing", "0", "a number > 0 (mm)"),
    # the case: a string became a tuple of characters
    ("flags", '"fix_aspect_ratio"', 'write ["fix_aspect_ratio"]'),
    ("flags", '["fix_everything"]', 'each one of "fix_aspect_ratio"'),
]


@pytest.fixture(scope="module")
def cal_project(tmp_path_factory):
    root = tmp_path_factory.mktemp("typed_cal")
    (root / "photos" / "front_left").mkdir(parents=True)
    io.write_jpeg(root / "photos" / "front_left" / "a.jpg", np.zeros((8, 8), np.uint8))
    return root


def _cal_case(root, header, key, value, expected, *, text=CALIBRATION, where=None):
    path = root / "cal.toml"
    path.write_text(_set(text, header, key, value))
    return _refused(path, load_calibration_config, where or f"{header}.{key}", value, expected)


@pytest.mark.parametrize(
    ("key", "value", "expected"), CALIBRATION_CASES, ids=_ids(CALIBRATION_CASES)
)
def test_calibration_values(cal_project, key, value, expected):
    text = CALIBRATION
    if key in ("sheet", "grid"):
        text = re.sub(rf"\[calibration\.{key}\]\n(\w+ = .*\n)+", "", text)
    if key == "cameras":
        text = text[: text.index("[[calibration.cameras]]")]
    where = {"cameras": "calibration.cameras", "sheet": "[calibration.sheet]"}.get(key)
    where = where or {"grid": "[calibration.grid]"}.get(key, f"[calibration].{key}")
    _cal_case(cal_project, "[calibration]", key, value, expected, text=text, where=where)


def test_calibration_sheet_and_cameras_ranges(cal_project):
    path = cal_project / "ranges.toml"
    no_cameras = CALIBRATION[: CALIBRATION.index("[[calibration.cameras]]")]
    path.write_text(_set(no_cameras, "[calibration]", "cameras", "[]"))
    _refused(path, load_calibration_config, "[calibration]", "", "at least one")
    path.write_text(_set(CALIBRATION, "[calibration.sheet]", "csv", '"sheet.csv"'))
    _refused(path, load_calibration_config, "[calibration.sheet]", "outer_radius", "alone")
    path.write_text(_set(CALIBRATION, "[calibration.sheet]", "dot_diameter", "12.0"))
    _refused(path, load_calibration_config, "[calibration.sheet]", "12.0", "smaller than pitch")


test_calibration_sheet_values = _table_test("[calibration.sheet]", SHEET, calibration=True)


@pytest.mark.parametrize(("key", "value", "expected"), GRID, ids=_ids(GRID))
def test_calibration_grid_values(cal_project, key, value, expected):
    # the case: a wrong type here was reported as a misspelt key
    msg = _cal_case(cal_project, "[calibration.grid]", key, value, expected)
    assert "misspelt" not in msg and "unknown" not in msg


@pytest.mark.parametrize(("key", "value", "expected"), CAL_CAMERA, ids=_ids(CAL_CAMERA))
def test_calibration_camera_values(cal_project, key, value, expected):
    text = CALIBRATION
    if key == "intrinsics":
        text = text[: text.index("[calibration.cameras.intrinsics]")]
    _cal_case(
        cal_project, "[[calibration.cameras]]", key, value, expected, text=text,
        where=f"calibration.cameras[0].{key}",
    )  # fmt: skip


test_calibration_intrinsics_values = _table_test(
    "[calibration.cameras.intrinsics]", INTRINSICS, calibration=True,
    where="calibration.cameras[0].intrinsics.{key}",
)  # fmt: skip


# --- every key covered; good files load; nothing but ConfigurationError ---------------


def _declared():
    from stereotriax._schema import calibration_file, run_file

    run = {t.name: t.names for t in run_file().subtables()[1:]}
    cal = {t.name: t.names for t in calibration_file().subtables()[1:]}
    return run, cal


def test_every_declared_key_has_its_cases():
    run, cal = _declared()
    cases = {**RUN_TABLES, "[[faces]]": FACE, "faces.cell": CELL, "[[faces.cameras]]": CAMERA}
    for name, keys in run.items():
        given = [k for k, *_ in cases[name]] + (["cameras"] * 2 if name == "[[faces]]" else [])
        assert {k for k in keys if given.count(k) < 2} <= {"cell", "columns", "units"}, name
        assert set(given) == keys, name
    cases = {
        "[calibration]": CALIBRATION_CASES,
        "[calibration.sheet]": SHEET,
        "[calibration.grid]": GRID,
        "[[calibration.cameras]]": CAL_CAMERA,
        "[calibration.cameras.intrinsics]": INTRINSICS,
    }
    for name, keys in cal.items():
        given = [k for k, *_ in cases[name]]
        assert {k for k in keys if given.count(k) < 2} <= {
            "sheet",
            "grid",
            "cameras",
            "intrinsics",
        }
        assert set(given) == keys, name


def test_class_tables_hold_the_class_options():
    """[grid], [tracker], cell, [calibration.sheet] take exactly their class's options."""
    from stereotriax import _schema
    from stereotriax._tables import init_keys

    for table, extra in (
        (_schema.grid_table(), set()),
        (_schema.tracker_table(), set()),
        (_schema.cell_table(), set()),
        (_schema.sheet_table(), {"csv"}),
    ):
        assert table.names == init_keys(table.cls) | extra, table.name
    test_keys = _schema.test_table().names - {"stationary", "reference_frames"}
    assert test_keys == init_keys(_schema.test_table().cls) - {
        "faces", "grid", "tracker", "dot_diameter",
    }  # fmt: skip


def test_good_files_load_unchanged(project, run_text, cal_project):
    from stereotriax import demo
    from stereotriax._schema import calibration_file, run_file
    from stereotriax.sheet import CalibrationSheet

    (project / "good.toml").write_text(run_text)
    rc = load_config(project / "good.toml")
    assert rc.test.faces[0].cell.inner_radius == 115.0 and rc.test.chunk == 4
    assert rc.report_frames == (0, -1) and rc.stationary == slice(0, 2)
    (cal_project / "good.toml").write_text(CALIBRATION)
    cc = load_calibration_config(cal_project / "good.toml")
    assert cc.cameras["front_left"]["intrinsics"]["flags"] == ("fix_aspect_ratio",)
    # the examples and the demo's files, checked table by table as written
    for name, table in (("test.toml", run_file()), ("calibrate.toml", calibration_file())):
        table.read(io.read_config(ROOT / "examples" / name))
    texts = [
        demo._test_toml(3),
        demo._test_toml(0, faces={"a": ("a1", "a2"), "b": ("b1", "b2")}, layout="staggered"),
    ]
    for i, text in enumerate(texts):
        (project / f"demo{i}.toml").write_text(text)
        run_file().read(io.read_config(project / f"demo{i}.toml"))
    (project / "democal.toml").write_text(demo._calibrate_toml(CalibrationSheet()))
    calibration_file().read(io.read_config(project / "democal.toml"))


WRONG = ["5", '"x"', "true", "[1]", "{ a = 1 }"]  # each TOML type (numbers' ranges above)


def test_no_value_reaches_a_user_as_anything_but_a_configuration_error(
    project, run_text, cal_project
):
    """Every key of every table given values of every TOML type: loaded, or refused
    with a ConfigurationError (never a bare TypeError, KeyError, AttributeError)."""
    path = project / "fuzz.toml"
    tables = {**RUN_TABLES, "[[faces.cameras]]": CAMERA}
    n = 0
    for header, cases in tables.items():
        for key in dict.fromkeys(k for k, *_ in cases):
            for value in WRONG:
                path.write_text(_set(run_text, header, key, value))
                try:
                    load_config(path)
                except ConfigurationError:
                    n += 1
    for key in dict.fromkeys(k for k, *_ in CELL):
        for value in WRONG:
            path.write_text(_set_cell(run_text, key, value))
            try:
                load_config(path)
            except ConfigurationError:
                n += 1
    path = cal_project / "fuzz.toml"
    tables = {
        "[calibration.sheet]": SHEET,
        "[calibration.grid]": GRID,
        "[calibration.cameras.intrinsics]": INTRINSICS,
    }
    for header, cases in tables.items():
        for key in dict.fromkeys(k for k, *_ in cases):
            for value in WRONG:
                path.write_text(_set(CALIBRATION, header, key, value))
                try:
                    load_calibration_config(path)
                except ConfigurationError:
                    n += 1
    assert n > 350
