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

The project is kept in ``_cache/<key>/`` beside this file, keyed by its arguments, so
that re-running a notebook reuses it.
"""

import hashlib
import json
import shutil
import time
from pathlib import Path

import numpy as np

from stereotriax import demo, io
from stereotriax.rig import Measurement
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.rig import paper_rig

CACHE = Path(__file__).resolve().parent / "_cache"
VERSION = 1  # bump when what is written or measured changes


def measure_stage(
    name, stage, times, *, specimen, faces=("front", "rear"), scale=0.25, seed=0, layout=None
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

    Returns
    -------
    dict
        ``measurement`` (:class:`stereotriax.rig.Measurement`, the results file),
        ``times`` (the photo times), ``folder``, ``photos`` (number of photographs),
        ``seconds`` (to write and to measure the project, when it was not cached),
        ``calibration`` (per camera: reprojection RMS, px, and targets).
    """
    times = np.asarray(times, float)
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
         seed, layout, repr(specimen)]
    )  # fmt: skip
    key = f"{name}_{hashlib.sha1(spec.encode()).hexdigest()[:10]}"
    folder = CACHE / key
    done = folder / "done.json"
    if not done.exists():
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        _write_and_measure(folder, stage, times, specimen, tuple(faces), scale, seed, layout)
    record = json.loads(done.read_text())
    return {
        "measurement": Measurement.open(folder / "results.nc"),
        "times": times,
        "folder": folder,
        "photos": int(times.size * 2 * len(faces)),
        "seconds": record["seconds"],
        "calibration": record["calibration"],
    }


def sheet_calibrated(rig, *, rng, noise=None):
    """The rig's cameras as a user would have them: calibrated from sheet photos.

    The library's calibration sheet for the nominal cell (the one a user would type,
    ``stereotriax.demo.NOMINAL_CELL``), wrapped facing the rig's cameras, photographed
    by each of them (rendered in air) and calibrated with
    :func:`stereotriax.calibrate.calibrate_camera_from_photos` (DLT, refinement, the
    dots' eccentricity corrected). No true camera enters: the truth stays with ``rig``.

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

    c = np.mean([cam.center for cam in rig.cameras.values()], axis=0)
    sheet = CalibrationSheet(
        outer_radius=demo.NOMINAL_CELL["outer_radius"], reference_angle=math.atan2(c[0], c[2])
    )
    photos = render_calibration(rig, calibration_sheet(sheet=sheet), rng=rng, noise=noise)
    cameras = {
        name: calibrate_camera_from_photos(
            [photos.frames[name][0]], sheet.known_xyz(), name=name,
            dot_diameter=sheet.dot_diameter,
        ).camera
        for name in rig.cameras
    }  # fmt: skip
    return cameras, RefractiveCell(**demo.NOMINAL_CELL)


def _write_and_measure(folder, stage, times, specimen, faces, scale, seed, layout):
    """Write the project in ``folder`` and measure it, as a user runs the commands."""
    rng = np.random.default_rng(seed)
    rig = paper_rig(scale=scale, faces=faces)
    noise = CameraNoise()
    t0 = time.perf_counter()
    demo.write_calibration(folder, rig, rng=rng, noise=noise)
    demo.write_test(folder, rig, specimen, stage, times, rng=rng, noise=noise, layout=layout)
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
    }
    (folder / "done.json").write_text(json.dumps(record))
