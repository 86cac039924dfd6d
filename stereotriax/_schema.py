"""The tables of the configuration files, declared: every key's type, range and meaning.

``stereotriax run`` reads :func:`run_file`, ``stereotriax calibrate``
:func:`calibration_file`; :mod:`stereotriax.config` builds the pipeline from the checked
tables, and the docs' reference of the keys (:func:`reference`, the page
``docs/configuration.md``) is written from the same declarations. Tables whose keys are
a class's options (``[grid]``: :class:`~stereotriax.targets.TargetGrid`, ``[tracker]``:
:class:`~stereotriax.tracking.HybridTracker`, a face's ``cell``:
:class:`~stereotriax.refraction.RefractiveCell`, ``[calibration.sheet]``:
:class:`~stereotriax.sheet.CalibrationSheet`) take their defaults from the class; a
test checks that their keys are its options.
"""

from __future__ import annotations

import functools

from stereotriax._tables import REQUIRED, Key, Table

QUANTITIES = (
    "axial_load",
    "deviator_stress",
    "cell_pressure",
    "pore_pressure",
    "ram_displacement",
    "volume_change",
    "cell_temperature",
)
_PRESSURE = {"Pa": 1e-3, "kPa": 1.0, "MPa": 1e3, "bar": 100.0, "psi": 6.894757293168361}
#: Accepted units of each test-log column and their factor to the library's unit.
LOG_UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "min": 60.0, "h": 3600.0},
    "axial_load": {"N": 1e-3, "kN": 1.0, "MN": 1e3},
    "deviator_stress": _PRESSURE,
    "cell_pressure": _PRESSURE,
    "pore_pressure": _PRESSURE,
    "ram_displacement": {"um": 1e-3, "mm": 1.0, "cm": 10.0, "m": 1e3, "in": 25.4},
    "volume_change": {"mm3": 1.0, "cm3": 1e3, "ml": 1e3, "mL": 1e3, "l": 1e6, "L": 1e6, "m3": 1e9},
    "cell_temperature": {"degC": 1.0},
}
#: The library's unit of each logged quantity (what ``[log.units]`` defaults to).
LOG_DEFAULT_UNITS = {
    "time": "s",
    "axial_load": "kN",
    "deviator_stress": "kPa",
    "cell_pressure": "kPa",
    "pore_pressure": "kPa",
    "ram_displacement": "mm",
    "volume_change": "mm3",
    "cell_temperature": "degC",
}


def _num(name, doc="", **kw) -> Key:
    return Key(name=name, kind="number", doc=doc, **kw)


def _int(name, doc="", **kw) -> Key:
    return Key(name=name, kind="integer", doc=doc, **kw)


def _str(name, doc="", **kw) -> Key:
    return Key(name=name, kind="string", doc=doc, **kw)


def _list(name, item: Key, doc="", **kw) -> Key:
    return Key(name=name, kind="list", item=item, doc=doc, **kw)


def _table(name, table: Table, doc="", **kw) -> Key:
    return Key(name=name, kind="table", table=table, doc=doc, **kw)


def _tables(name, table: Table, doc="", **kw) -> Key:
    return Key(name=name, kind="tables", table=table, doc=doc, **kw)


# --- the run file -----------------------------------------------------------------------

OUTPUT = Table(
    name="[output]",
    doc="Where the results go.",
    keys=(
        Key(
            name="path", kind="path", default=REQUIRED,
            doc="The results file: `.nc` (netCDF) or `.zarr`; open it with "
            "`Measurement.open`.",
        ),
        Key(
            name="checkpoint", kind="path",
            doc="A folder that makes the run resumable (omit: no checkpoint).",
        ),
        Key(
            name="report", kind="path", or_false=True, default="report",
            doc="The folder of the report's figures; false: no report.",
        ),
        _list(
            "report_frames", Key(name="frame", kind="integer", doc=""), min_length=1,
            doc="Frames of the report's strain maps (negative counts from the end); "
            "default three spread over the test.",
        ),
    ),
)  # fmt: skip


def _colour(name, doc, *, none: bool = True) -> Key:
    from stereotriax.targets import NAMED_COLOURS

    return Key(name=name, kind="colour", choices=tuple(NAMED_COLOURS), or_false=none, doc=doc)


@functools.cache
def grid_table(name: str = "[grid]") -> Table:
    """The dot grid: :class:`~stereotriax.targets.TargetGrid`'s options."""
    from stereotriax.targets import LAYOUTS, POLARITIES, TargetGrid
    from stereotriax.targets._blobs import _CENTROIDS
    from stereotriax.targets._threshold import _METHODS

    pixel = {"unit": "pixel"}
    keys = (
        _str("layout", choices=LAYOUTS),
        _num("dot_diameter", low=1.0, low_open=True, **pixel),
        _list("pitch", _num("pitch", low=0.0, low_open=True), length=2, unit="pixel",
              doc="Expected range [min, max] of the nearest-neighbour spacing, pixels; "
              "default automatic."),
        _str("polarity", choices=POLARITIES),
        _num("block_factor", low=1.0, high=20.0),
        _num("offset", low=-255.0, high=255.0, unit="grey levels"),
        _colour("row_colour", "The reference row's colour; false: no reference row."),
        _colour("column_colour", "The reference column's colour; false: none."),
        _colour("origin_colour", "The intersection dot's own colour, if it has one."),
        _colour("membrane_colour", "The membrane's nominal colour.", none=False),
        _list("markers", _list("marker", _int("label"), length=2), min_length=2,
              doc="Ring marker dots as [col, row] labels from the origin, the first [0, 0]; "
              "with markers the grid is numbered from the rings, not by colour."),
        _num("min_circularity", low=0.0, high=1.0, high_open=True),
        _num("area_factor", low=1.0, low_open=True),
        _num("tolerance", low=0.0, high=0.5, low_open=True, high_open=True,
             unit="lattice units"),
        _int("max_gap", low=0),
        _str("centroid", choices=_CENTROIDS),
        _str("method", choices=_METHODS),
    )  # fmt: skip
    doc = "How the dots on the membrane are found and numbered (`TargetGrid`)."
    return Table(name=name, keys=keys, cls=TargetGrid, doc=doc)


@functools.cache
def tracker_table() -> Table:
    """The tracker: :class:`~stereotriax.tracking.HybridTracker`'s options."""
    from stereotriax import tracking as t

    unit = (0.0, 1.0)
    keys = (
        _str("method", choices=t.METHODS),
        _str("template", choices=t.TEMPLATES),
        _int("subset_radius", low=3, unit="pixel"),
        _int("search", low=1, high=5),
        _num("zncc_threshold", low=unit[0], high=unit[1], low_open=True, high_open=True),
        _num("min_zncc", low=unit[0], high=unit[1], low_open=True, high_open=True),
        _num("mistrack_tol", low=0.0, low_open=True, unit="pixel"),
        _int("neighbours", low=3),
        _num("min_contrast", low=unit[0], high=unit[1], low_open=True, high_open=True),
        _int("order", choices=(3, 5)),
        _int("max_iter", low=1),
        _num("tol", low=0.0, low_open=True, unit="pixel"),
        Key(name="progress", kind="boolean", doc="Show a progress bar over frames."),
        _str("ptv", choices=t.PTV_MODES),
        _str("gradient", choices=t.GRADIENTS),
        _str("subset_pixels", choices=t.SUBSET_PIXELS),
    )
    doc = "How the dots are followed from photo to photo (`HybridTracker`)."
    return Table(name="[tracker]", keys=keys, cls=t.HybridTracker, doc=doc)


@functools.cache
def test_table() -> Table:
    """``[test]``: the pipeline's settings (:class:`~stereotriax.rig.Test`)."""
    from stereotriax.rig import _AXES, _SPLITS, Test

    frame = _int("frame", low=0)
    keys = (
        _list("stationary", frame, length=2,
              doc="Photos [start, stop) taken at rest: their scatter is the precision "
              "(start < stop)."),
        _int("chunk", low=2, doc="Frames per tracking chunk (and checkpoint)."),
        _str("axis", choices=_AXES,
             doc="The axis radial strains are taken about; default \"cell\" for one face, "
             "\"fitted\" for several (`rig.Test`)."),
        Key(name="refine", kind="boolean",
            doc="Refine each triangulated point by its reprojection error."),
        _str("split", choices=_SPLITS, doc="Parallel work split by camera or by time."),
        _num("miss_tolerance", low=1.0, low_open=True,
             doc="Points whose rays miss by more than this many times the expected miss "
             "distance are flagged."),
        _int("reference_frames", low=1, default=1,
             doc="Photos at rest averaged for the stiffness's zero (strain and q)."),
        Key(name="fit_cell", kind="boolean",
            doc="Refine the cell's axis (point and direction) from the first frame "
            "before tracking (`cellfit`); false: the cell as typed."),
        _num("face_miss_ratio", low=1.0, low_open=True,
             doc="The stereo guard's limit: a face whose first-frame rays miss by more than "
             "this many times the expected miss distance (after the cell's refinement) "
             "stops the run."),
        Key(name="uncertainty", kind="boolean", default=False,
            doc="Give every point, strain and modulus its standard uncertainty, random and "
            "systematic (docs: Uncertainty); false (default: it adds about half to a short "
            "run's time): results bit for bit as without it."),
    )  # fmt: skip
    doc = "How the photos are measured (`rig.Test`)."
    return Table(name="[test]", keys=keys, cls=Test, doc=doc)


SPECIMEN = Table(
    name="[specimen]",
    doc="The specimen's initial size; needed for global strains and the stiffness.",
    keys=(
        _num("height", low=0.0, low_open=True, unit="mm", doc="H0, the initial height."),
        _num("diameter", low=0.0, low_open=True, unit="mm", doc="D0, the initial diameter."),
        _num("dot_diameter", low=0.0, low_open=True, unit="mm",
             doc="The membrane's printed dots; corrects each dot's eccentricity in the "
             "first frame."),
        _num("mid_height", unit="mm",
             doc="World y of mid-height; default the middle of the span the targets cover."),
    ),
)  # fmt: skip

LOG_COLUMNS = Table(
    name="[log.columns]",
    doc="Our name of each logged quantity -> the CSV's column name; omit what is not "
    "logged (map axial_load or deviator_stress, not both).",
    keys=(
        _str("time", default=REQUIRED,
             doc="The time column: ISO date-times (aligned to the photos' date-times) or "
             "numbers (seconds on the photos' clock, or [log.units] time)."),
        *(_str(q, doc=f"The column of the {q.replace('_', ' ')}.") for q in QUANTITIES),
    ),
)  # fmt: skip

LOG_UNITS_TABLE = Table(
    name="[log.units]",
    doc="The unit of each logged column, converted to the library's.",
    keys=tuple(
        _str(q, choices=tuple(u), doc=f"Default {LOG_DEFAULT_UNITS[q]}.")
        for q, u in LOG_UNITS.items()
    ),
)

LOG = Table(
    name="[log]",
    doc="The loading frame's test log (CSV).",
    keys=(
        Key(name="path", kind="path", default=REQUIRED, doc="The CSV file."),
        _num("time_offset", default=0.0, unit="s",
             doc="Added to the log's clock to put it on the photos'."),
        _table("columns", LOG_COLUMNS, default=REQUIRED, doc="See [log.columns]."),
        _table("units", LOG_UNITS_TABLE, doc="See [log.units]."),
        _list("negate", _str("quantity"), choices=QUANTITIES, default=[],
              doc="Quantities logged with the opposite sign to the library's."),
        _str("separator", default=",", doc="The CSV's field separator."),
        _str("decimal", default=".", choices=(".", ","), doc="The CSV's decimal mark."),
        _num("max_gap", low=0.0, low_open=True, unit="s",
             doc="Longest log interval to interpolate over."),
        Key(name="expand_cell", kind="boolean", default=False,
            doc="Measure every photo with the wall's radii at its logged cell pressure "
            "(a thick-walled cylinder; needs [log.columns] cell_pressure); type the radii "
            "measured at atmospheric pressure."),
        _num("wall_modulus", low=0.0, low_open=True, unit="MPa",
             doc="The wall's Young's modulus for expand_cell; default acrylic's."),
        _num("wall_poisson", low=0.0, high=0.5, low_open=True, high_open=True,
             doc="The wall's Poisson's ratio for expand_cell; default acrylic's."),
    ),
)  # fmt: skip


@functools.cache
def uncertainty_table() -> Table:
    """``[uncertainty]``: the systematic part's stated tolerances and the log's channels."""
    from stereotriax.uncertainty import CELL_PARAMETERS, LOG_CHANNELS

    sd = {"low": 0.0, "default": 0.0}
    units = {"outer_radius": "mm", "inner_radius": "mm", "axis_x": "mm", "axis_z": "mm"}
    units.update(tilt_x="rad", tilt_z="rad")
    cell = Table(
        name="[uncertainty.cell]",
        doc="Standard uncertainties of the typed cell's parameters. With [test] fit_cell "
        "the parameters the first frame refines take the fit's standard errors instead.",
        keys=tuple(
            _num(k, low=0.0, unit=units.get(k, ""), doc=f"Of {k}.") for k in CELL_PARAMETERS
        ),
    )
    channel = Table(
        name="[uncertainty.log.<channel>]",
        doc="One log channel, in the library's unit of that channel (kN, kPa, mm, mm3).",
        keys=(
            _num("resolution", low=0.0,
                 doc="The reading's step: a random standard uncertainty resolution/sqrt(12)."),
            _num("accuracy", low=0.0,
                 doc="The calibration class as a relative limit (0.005: class 0.5): a "
                 "systematic relative standard uncertainty accuracy/sqrt(3)."),
        ),
    )  # fmt: skip
    log_table = Table(
        name="[uncertainty.log]",
        doc="The loading frame's channels; a channel not named contributes nothing.",
        keys=tuple(
            _table(k, channel, doc="See [uncertainty.log.<channel>].") for k in LOG_CHANNELS
        ),
    )
    keys = (
        _num("print_scale", doc="Relative standard uncertainty of the sheet's print scale.", **sd),
        _num("sheet_dot_diameter", unit="mm",
             doc="Standard uncertainty of the sheet's printed dot diameter.", **sd),
        _num("dot_diameter", unit="mm",
             doc="Standard uncertainty of the membrane's dot diameter ([specimen]).", **sd),
        _table("cell", cell, doc="See [uncertainty.cell]."),
        _table("log", log_table, doc="See [uncertainty.log]."),
    )  # fmt: skip
    doc = (
        "What the systematic part takes beyond the cameras' covariance in the cameras "
        "file (docs: Uncertainty); read only with [test] uncertainty = true."
    )
    return Table(name="[uncertainty]", keys=keys, doc=doc)


@functools.cache
def photo_times_table() -> Table:
    """``[photo_times]``: where the photos' times come from (:class:`io.PhotoTimes`)."""
    from stereotriax._photo_times import SOURCES

    keys = (
        _str("source", choices=SOURCES, default="exif",
             doc="\"exif\": the EXIF time; \"name\": the file name, by pattern; \"csv\": a "
             "times file; \"index\": hardware-triggered cameras, photo i of every camera "
             "at start + i x interval; \"mtime\": the files' modification times (a copy "
             "changes them: a warning)."),
        _str("pattern",
             doc="\"name\": a strftime pattern (%Y %y %m %d %H %M %S %f) or a regular "
             "expression with named groups year, month, day, hour, minute, second, "
             "fraction (or seconds alone); \"index\": a regular expression with the group "
             "index, the frame number in the name. Searched anywhere in the file name."),
        Key(name="csv", kind="path",
            doc="\"csv\": the times file, columns file, time (ISO date-times or seconds) "
            "and optionally camera."),
        _num("interval", low=0.0, low_open=True, unit="s",
             doc="\"index\": seconds between trigger pulses."),
        Key(name="start", kind="datetime",
            doc="\"index\": date-time of the first frame (frame first_index with a "
            "pattern); omit it and the times are seconds, not date-times."),
        _int("first_index", low=0, default=0,
             doc="\"index\" with a pattern: the frame number of the photo taken at start."),
        _num("tolerance", low=0.0, low_open=True, unit="s",
             doc="Largest time difference between the photos of one frame when the "
             "cameras' photos are matched by time; default half the smallest interval between "
             "two photos of a camera."),
    )  # fmt: skip
    doc = (
        "When each photo was taken, for every camera of the test (one clock: frames are "
        "matched across cameras by time); each camera's clock_offset still applies."
    )
    return Table(name="[photo_times]", keys=keys, doc=doc)


@functools.cache
def cell_table() -> Table:
    """A face's ``cell``: :class:`~stereotriax.refraction.RefractiveCell`'s options."""
    from stereotriax.refraction import RefractiveCell

    radius = {"low": 0.0, "low_open": True, "unit": "mm", "default": REQUIRED}
    index = {"low": 1.0}
    keys = (
        _num("outer_radius", doc="The wall's outer radius; a cell needs both (the paper's: 133).",
             **radius),
        _num("inner_radius", doc="The wall's inner radius; a cell needs both (the paper's: 115).",
             **radius),
        _num("n_air", doc="Refractive index of the air.", **index),
        _num("n_wall", doc="Refractive index of the wall (acrylic 1.49).", **index),
        _num("n_water", doc="Refractive index of the cell water (1.33).", **index),
        _list("axis_point", _num("x"), length=3, unit="mm",
              doc="A point on the cell axis, mm (default the world origin)."),
        _list("axis_direction", _num("x"), length=3,
              doc="Direction of the cell axis (default world y)."),
    )  # fmt: skip
    doc = (
        "The cell between a face's cameras and the specimen (`RefractiveCell`), as an "
        "inline table `cell = { outer_radius = 133.0, inner_radius = 115.0 }`; both radii "
        "are required. Omit the cell for photos taken in air."
    )
    return Table(name="faces.cell", keys=keys, cls=RefractiveCell, doc=doc)


CAMERA = Table(
    name="[[faces.cameras]]",
    doc="One camera of a face.",
    keys=(
        _str("name", default=REQUIRED, doc="The camera's name in the calibration file."),
        Key(name="images", kind="path", default=REQUIRED, doc="The folder of its photos."),
        _num("clock_offset", default=0.0, unit="s", doc="Added to this camera's clock."),
    ),
)


@functools.cache
def face_table() -> Table:
    """``[[faces]]``: one face of the specimen, its cameras and its cell."""
    keys = (
        _str("name", default=REQUIRED, doc="The face's name, e.g. \"front\"."),
        Key(name="calibration", kind="path", default=REQUIRED,
            doc="The cameras file `stereotriax calibrate` wrote."),
        _table("cell", cell_table(), doc="See faces.cell; omit for photos taken in air."),
        _tables("cameras", CAMERA, default=REQUIRED, doc="See [[faces.cameras]]: two or more."),
    )  # fmt: skip
    return Table(name="[[faces]]", keys=keys, doc="One face of the specimen.")


@functools.cache
def run_file() -> Table:
    """The file of ``stereotriax run``: its sections."""
    keys = (
        _table("output", OUTPUT, default=REQUIRED, doc="See [output]."),
        _table("grid", grid_table(), doc="See [grid]."),
        _table("tracker", tracker_table(), doc="See [tracker]."),
        _table("test", test_table(), doc="See [test]."),
        _table("specimen", SPECIMEN, doc="See [specimen]."),
        _table("log", LOG, doc="See [log]."),
        _table("photo_times", photo_times_table(), doc="See [photo_times]."),
        _table("uncertainty", uncertainty_table(), doc="See [uncertainty]."),
        _tables("faces", face_table(), default=REQUIRED, doc="See [[faces]]."),
    )
    return Table(name="the run configuration", keys=keys, root=True)


# --- the calibration file ---------------------------------------------------------------


@functools.cache
def sheet_table() -> Table:
    """``[calibration.sheet]``: the sheet's CSV, or its parameters."""
    from stereotriax.sheet import CalibrationSheet
    from stereotriax.sheetfit import FITS
    from stereotriax.targets import NAMED_COLOURS

    pos = {"low": 0.0, "low_open": True, "unit": "mm"}
    keys = (
        Key(name="csv", kind="path",
            doc="The sheet's CSV from `stereotriax sheet` (then no other key)."),
        _num("outer_radius", **pos),
        _num("pitch", **pos),
        _num("dot_diameter", **pos),
        _int("n_rows", low=3),
        _int("n_columns", low=3),
        _int("reference_row", low=0),
        _int("reference_column", low=0),
        _num("reference_height", unit="mm"),
        _num("reference_angle", unit="rad"),
        _num("thickness", low=0.0, unit="mm"),
        _num("margin", **pos),
        _str("row_colour", choices=tuple(NAMED_COLOURS)),
        _str("column_colour", choices=tuple(NAMED_COLOURS)),
        _str("name"),
        _num("scale", low=0.98, high=1.02, default=1.0,
             doc="The print's scale: the scale bar's measured length over its printed "
             "length (a printer scales by up to 0.2 %); the sheet's coordinates are scaled "
             "about its reference dot."),
        _str("fit", choices=FITS, default="none",
             doc='Fit with the cameras the wrap radius ("radius", the scale as typed) or '
             'the print scale ("scale", the radius as typed): the photos determine their '
             "ratio, not both (`sheetfit`)."),
    )  # fmt: skip
    doc = (
        'The printed sheet: `csv = "sheet/sheet.csv"`, or the parameters given to '
        "`stereotriax sheet` (`CalibrationSheet`); with either, `scale` and `fit`."
    )
    return Table(name="[calibration.sheet]", keys=keys, cls=CalibrationSheet, doc=doc)


@functools.cache
def intrinsics_table() -> Table:
    """A camera's chessboard (or circles) views for OpenCV intrinsics."""
    from stereotriax.calibrate import _FLAGS, PATTERNS

    keys = (
        Key(name="images", kind="paths", default=REQUIRED, doc="The views: files, folders "
            "or glob patterns."),
        _str("pattern", choices=PATTERNS, default="chessboard", doc="The pattern's kind."),
        _int("columns", low=2, default=REQUIRED, doc="Inner corners (or circles) per row."),
        _int("rows", low=2, default=REQUIRED, doc="Inner corners (or circles) per column."),
        _num("spacing", low=0.0, low_open=True, unit="mm", default=25.0,
             doc="The square size or circle spacing."),
        _list("flags", _str("flag"), choices=tuple(_FLAGS), default=["fix_aspect_ratio"],
              doc="OpenCV calibration flags (`calibrate.calibrate_planar_views`)."),
    )  # fmt: skip
    doc = "Optional: intrinsics (focal length, principal point, distortion) from OpenCV."
    return Table(name="[calibration.cameras.intrinsics]", keys=keys, doc=doc)


@functools.cache
def calibration_camera_table() -> Table:
    """``[[calibration.cameras]]``: one camera and its photos of the sheet."""
    from stereotriax.camera import DISTORTION_MODELS

    keys = (
        _str("name", default=REQUIRED, doc="The name test.toml uses."),
        Key(name="photos", kind="paths", default=REQUIRED,
            doc="Its photos of the sheet: files, folders (every image in them) or globs."),
        _str("distortion", choices=tuple(DISTORTION_MODELS),
             doc="Overrides [calibration] distortion for this camera."),
        _table("intrinsics", intrinsics_table(),
               doc="See [calibration.cameras.intrinsics]."),
    )  # fmt: skip
    return Table(name="[[calibration.cameras]]", keys=keys, doc="One camera to calibrate.")


@functools.cache
def calibration_table() -> Table:
    """``[calibration]``: how the cameras are calibrated and checked."""
    from stereotriax.camera import DISTORTION_MODELS

    keys = (
        Key(name="output", kind="path", default="cameras.json",
            doc="The cameras file to write (what test.toml's [[faces]] read)."),
        Key(name="report", kind="path", default="calibration-report",
            doc="The calibration report's folder."),
        _num("cell_outer_radius", low=0.0, low_open=True, unit="mm", default=REQUIRED,
             doc="The cell's outer radius: a camera whose fitted centre lies inside it "
             "is refused."),
        _num("rms_threshold", low=0.0, low_open=True, unit="pixel", default=0.5,
             doc="A camera whose reprojection RMS is above it is refused."),
        _str("distortion", choices=tuple(DISTORTION_MODELS), default="none",
             doc="Lens distortion fitted with the pose (brown: k1 k2 p1 p2 k3)."),
        _int("min_points", low=6, default=30,
             doc="Fewest numbered dots per camera (over its photos)."),
        Key(name="perspective_correction", kind="boolean", default=True,
            doc="Correct each dot's image centroid for perspective (needs the dot "
            "diameter: from the sheet's parameters or its CSV header)."),
        _table("sheet", sheet_table(), default=REQUIRED, doc="See [calibration.sheet]."),
        _table("grid", grid_table("[calibration.grid]"),
               doc="See [grid]: how the sheet's dots are found."),
        _tables("cameras", calibration_camera_table(), default=REQUIRED,
                doc="See [[calibration.cameras]]: one or more."),
    )  # fmt: skip
    doc = "The calibration of `stereotriax calibrate` (paths relative to the file)."
    return Table(name="[calibration]", keys=keys, doc=doc)


@functools.cache
def calibration_file() -> Table:
    """The file of ``stereotriax calibrate``: its one section."""
    keys = (_table("calibration", calibration_table(), default=REQUIRED, doc=""),)
    return Table(name="the calibration configuration", keys=keys, root=True)


def reference() -> str:
    """The reference of every key of both files, as Markdown (``docs/configuration.md``)."""
    head = (
        "# Configuration reference\n\n"
        "Every key of the two TOML files, with what it accepts and its default. A value of "
        "the wrong type or out of range, an unknown key and a missing required one are "
        "refused with a message naming the file, the key, the value and what was "
        "expected. Written from the declarations the files are checked against "
        "(`stereotriax/_schema.py`), so it cannot drift from them; `examples/` holds "
        "commented files and {doc}`measuring` the workflow.\n\n"
    )
    parts, seen = [head], set()
    files = (("run test.toml", run_file()), ("calibrate calibrate.toml", calibration_file()))
    for title, file in files:
        parts.append(f"## `stereotriax {title}`\n\n")
        for t in file.subtables()[1:]:  # a table several keys share: once
            if t.name not in seen:
                seen.add(t.name)
                parts.append(t.markdown() + "\n")
    return "".join(parts).rstrip() + "\n"
