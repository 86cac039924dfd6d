"""A synthetic test stage through the images, as a user measures one (notebooks 06-09).

`measure_stage` writes a project folder for one synthetic stage, photographed at the
times given, exactly as ``stereotriax demo`` writes its own (`stereotriax.demo`:
the calibration sheet and its photos, the photo folders with EXIF times, the test log,
``calibrate.toml`` and ``test.toml`` with the nominal cell), then measures it only
through the commands' code paths:
`stereotriax.config.calibrate_config` (cameras calibrated from the rendered sheet
photos) and `stereotriax.config.run_config` (detection, tracking, triangulation
through the nominal cell, strains, and with the test log the global strains and
stiffness). No true camera, cell or point enters the measurement; the synthetic truth
only scores it, in the notebooks.

The photographs are of an actual laboratory
(:class:`stereotriax.synthetic.laboratory.Laboratory`), by default
``Laboratory.typical()``, as ``stereotriax demo`` renders: the cell re-seated after
calibration, its radii and indices off the typed ones, warm water, the wall swelling
under the cell pressure, distorting lenses (so ``calibrate.toml`` fits ``k1k2p1p2``, as
``stereotriax calibrate`` tells a user to), blur, vignetting, drifting light, a lamp's
highlight on the wall, camera clocks seconds apart; over a stage of many hours its
trends are bounded (:func:`for_stage`). ``laboratory="ideal"`` renders the
laboratory exactly as its configuration says. The configuration files hold the nominal
laboratory either way, and the test log is the stage's own (its apparatus as the
stage was built), with the laboratory's water temperature column.

The project is kept in ``_cache/<key>/`` beside this file, keyed by its arguments, so
that re-running a notebook reuses it.
"""

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path

import numpy as np

from stereotriax import demo, io
from stereotriax.rig import Measurement
from stereotriax.synthetic.laboratory import Laboratory
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.rig import paper_rig

CACHE = Path(__file__).resolve().parent / "_cache"
VERSION = 3  # bump when what is written or measured changes


#: Hours over which a laboratory's linear trends (the room light's drift and gradient,
#: the camera's image drift) are carried; a longer stage sees no more change than that.
TREND_HOURS = 5.0
#: The largest rise of the cell water's temperature over a stage, K.
WATER_RISE_K = 3.0


def for_stage(laboratory, hours):
    """``laboratory`` over a stage of ``hours``: its linear trends bounded.

    ``Laboratory.typical()`` gives its trends as rates per hour, right for a test of an
    hour or two (the demo's), but a linear trend carried over a multi-day stage is not
    physical: the light's -2 %/h would reach a negative gain after 50 h. Over a stage
    longer than :data:`TREND_HOURS` (a working morning of the typical rates: 10 % less
    light, a 10 % gradient, 0.25 px of image drift) the lighting drift and gradient
    and the camera noise's ``drift_rate`` are scaled down so that the stage ends with
    that much change; the water warms by at most :data:`WATER_RISE_K` (the typical
    laboratory's "a multi-day test sees 1-3 K"). Every other departure is kept.

    Returns
    -------
    Laboratory
        ``laboratory`` itself when the stage is short enough.
    """
    lab = Laboratory.named(laboratory)
    hours = float(hours)
    changes = {}
    if hours > TREND_HOURS:
        f = TREND_HOURS / hours
        changes["lighting_drift"] = lab.lighting_drift * f
        changes["lighting_gradient"] = lab.lighting_gradient * f
        drift = tuple(f * r for r in lab.camera_noise.drift_rate)
        changes["camera_noise"] = lab.camera_noise.replace(drift_rate=drift)
    if lab.water_warming * hours > WATER_RISE_K:
        changes["water_warming"] = WATER_RISE_K / hours
    return dataclasses.replace(lab, **changes) if changes else lab


def laboratory_line(laboratory="typical"):
    """One line naming the laboratory photographed and its departures, for the notebooks."""
    lab = Laboratory.named(laboratory)
    what = ", ".join(d for d in lab.departures() if d != "log")
    what = what or "none: exactly as its configuration says"
    return (
        f"laboratory: {lab.name} (Laboratory.{lab.name}(), departures: {what}; the test "
        f"log is each stage's own; over a stage longer than {TREND_HOURS:g} h its light "
        f"and image drift change no more than in {TREND_HOURS:g} h and its water warms by "
        f"at most {WATER_RISE_K:g} K)"
    )


def distortion_model(laboratory):
    """The ``distortion`` a user types in ``calibrate.toml`` for ``laboratory``'s lenses.

    ``"k1k2p1p2"`` when they distort (what ``stereotriax calibrate`` tells a user to
    fit: radial and decentring), else ``"none"``; the choice of
    ``stereotriax.demo.DemoSettings``.
    """
    return demo.DemoSettings(laboratory=Laboratory.named(laboratory)).distortion


def measure_stage(
    name,
    stage,
    times,
    *,
    specimen,
    faces=("front", "rear"),
    scale=0.25,
    seed=0,
    layout=None,
    laboratory="typical",
):
    """Photograph ``stage`` at ``times`` and measure it through the calibrated pipeline.

    Parameters
    ----------
    name : str
        A readable name for the project folder.
    stage : Stage
        The synthetic stage (its deformation is photographed, its log written).
    times : array_like
        Photo times, s from the start of the stage.
    specimen : Specimen
        The synthetic specimen (grid, strips).
    faces : sequence of str
        Faces photographed, one stereo pair each.
    scale : float
        Resolution relative to the paper's cameras.
    seed : int
        Seed of the photos' noise.
    layout : str, optional
        The dot grid ``test.toml`` names (default: the specimen's).
    laboratory : {"typical", "ideal"} or Laboratory
        The actual laboratory photographed (see the module docstring); default
        ``Laboratory.typical()``, its trends bounded over the photographed span
        (:func:`for_stage`).

    Returns
    -------
    dict
        ``measurement`` (:class:`stereotriax.rig.Measurement`, the results file),
        ``times`` (the photo times), ``folder``, ``photos`` (number of photographs),
        ``seconds`` (to write and to measure the project, when it was not cached),
        ``calibration`` (per camera: reprojection RMS, px, and targets),
        ``laboratory`` (its name and departures), ``distortion`` (the model fitted).
    """
    times = np.asarray(times, float)
    lab = for_stage(laboratory, (times[-1] - times[0]) / 3600.0)
    layout = layout or specimen.grid
    # the key: what is photographed (the stage's true strains and log at the photo
    # times), how, and by whom
    content = [
        np.interp(times, stage.times, stage.truth[v].values).round(12).tolist()
        for v in ("eps_a", "eps_r")
    ]
    content += [
        np.interp(times, stage.times, stage.log[v].values).round(9).tolist()
        for v in stage.log.data_vars
    ]
    spec = json.dumps(
        [VERSION, name, str(stage.name), times.round(6).tolist(), content, list(faces), scale,
         seed, layout, repr(specimen), repr(lab)]
    )  # fmt: skip
    key = f"{name}_{hashlib.sha1(spec.encode()).hexdigest()[:10]}"
    folder = CACHE / key
    done = folder / "done.json"
    if not done.exists():
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        _write_and_measure(folder, stage, times, specimen, tuple(faces), scale, seed, layout, lab)
    record = json.loads(done.read_text())
    return {
        "measurement": Measurement.open(folder / "results.nc"),
        "times": times,
        "folder": folder,
        "photos": int(times.size * 2 * len(faces)),
        "seconds": record["seconds"],
        "calibration": record["calibration"],
        "laboratory": {
            "name": lab.name,
            "departures": lab.departures(),
            "lighting_drift_per_h": lab.lighting_drift,
            "water_warming_K_per_h": lab.water_warming,
        },
        "distortion": distortion_model(lab),
    }


def sheet_calibrated(rig, *, rng, noise=None, laboratory="ideal"):
    """The rig's cameras as a user would have them: calibrated from sheet photos.

    The library's calibration sheet for the nominal cell (the one a user would type,
    ``stereotriax.demo.NOMINAL_CELL``), wrapped facing the rig's cameras, photographed
    by each of them (rendered in air) and calibrated with
    :func:`stereotriax.calibrate.calibrate_camera_from_photos` (DLT, refinement, the
    dots' eccentricity corrected; ``k1k2p1p2`` distortion fitted when the laboratory's
    lenses distort). No true camera enters: the truth stays with ``rig``.

    Parameters
    ----------
    rig : Rig
        The nominal cameras and cell.
    rng : numpy.random.Generator
        The photos' noise.
    noise : CameraNoise, optional
        The photos' camera noise (None: the laboratory's).
    laboratory : {"ideal", "typical"} or Laboratory
        The actual laboratory whose cameras photograph the sheet (their lenses, the
        sheet on the actual outer radius). Default "ideal": ``rig``'s cameras as they
        are, which is what a caller rendering its scene with ``rig.cameras`` itself
        (notebook 03) must calibrate; a caller rendering the typical laboratory
        (``pipeline_noise``) passes it here too.

    Returns
    -------
    cameras : dict
        ``{name: PinholeCamera}``, calibrated.
    cell : RefractiveCell
        The nominal cell, to triangulate through.
    """
    import math

    from stereotriax.calibrate import calibrate_camera_from_photos
    from stereotriax.refraction import RefractiveCell
    from stereotriax.sheet import CalibrationSheet
    from stereotriax.synthetic.render import render_calibration
    from stereotriax.synthetic.rig import calibration_sheet

    lab = Laboratory.named(laboratory)
    c = np.mean([cam.center for cam in rig.cameras.values()], axis=0)
    sheet = CalibrationSheet(
        outer_radius=demo.NOMINAL_CELL["outer_radius"], reference_angle=math.atan2(c[0], c[2])
    )
    photos = render_calibration(
        rig, calibration_sheet(sheet=sheet), rng=rng, noise=noise, laboratory=_actual(lab)
    )
    cameras = {
        name: calibrate_camera_from_photos(
            [photos.frames[name][0]], sheet.known_xyz(), name=name,
            dot_diameter=sheet.dot_diameter, distortion=distortion_model(lab),
        ).camera
        for name in rig.cameras
    }  # fmt: skip
    return cameras, RefractiveCell(**demo.NOMINAL_CELL)


def _actual(lab):
    """``lab`` for the renderer: None for the ideal one (the rig as it is, bit for bit)."""
    return None if lab == Laboratory.ideal() else lab


def _write_and_measure(folder, stage, times, specimen, faces, scale, seed, layout, lab):
    """Write the project in ``folder`` and measure it, as a user runs the commands."""
    rng = np.random.default_rng(seed)
    log_rng = np.random.default_rng([seed, 21])  # the log's own stream (the thermometer)
    rig = paper_rig(scale=scale, faces=faces)
    noise = CameraNoise() if _actual(lab) is None else lab.camera_noise
    t0 = time.perf_counter()
    demo.write_calibration(
        folder, rig, rng=rng, noise=noise, laboratory=_actual(lab),
        distortion=distortion_model(lab),
    )  # fmt: skip
    demo.write_test(
        folder, rig, specimen, stage, times, rng=rng, noise=noise, layout=layout,
        laboratory=_actual(lab), log_rng=log_rng,
    )  # fmt: skip
    t1 = time.perf_counter()
    demo.measure_project(folder)
    t2 = time.perf_counter()
    info = {}
    for cameras in sorted(folder.glob("cameras*.json")):
        for cam, i in io.load_calibration_info(cameras).items():
            info[cam] = {"rms_px": float(i["rms_px"]), "n_points": int(i["n_points"])}
    record = {
        "seconds": {"write": round(t1 - t0, 1), "measure": round(t2 - t1, 1)},
        "calibration": info,
        "laboratory": lab.name,
    }
    (folder / "done.json").write_text(json.dumps(record))
