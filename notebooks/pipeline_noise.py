"""The relative scatter the image pipeline measures on stationary targets (notebook 03).

Notebooks 06-09 follow whole test stages of hundreds of photographs, too many to
render and track in CI. Their headline figures and tables go through rendered photos
(``image_pipeline.measure_stage``: sheet, ``stereotriax calibrate``, ``stereotriax
run``) at a few photographs per stage; for the dense time series and the rest, which
each notebook's boxed note names, they take the synthetic laboratory's ground-truth
points and add measurement error (the fallback, labelled "library API on ground truth
+ noise (no images)"). This module measures that error through the images, with the
chain of notebook 03: a stationary dummy in the water-filled cell rendered for the
Front pair, photographed ``n_frames`` times, tracked by ``HybridTracker("icgn")``,
triangulated through the nominal cell with cameras calibrated from rendered sheet
photos (``image_pipeline.sheet_calibrated``), summarised by ``assess.precision``
(displacements relative to the central target, raw).

The photographs are of an actual laboratory
(:class:`stereotriax.synthetic.laboratory.Laboratory`), by default the typical one, as
``image_pipeline.measure_stage`` renders: its distorting lenses (the sheet calibration
fits ``k1k2p1p2``), its cell as re-seated at test time with warm water, its light
(vignetting, the lamp's highlight on the wall) and its camera noise
(``CameraNoise.paper`` with 0.8 px blur and JPEG 92). ``laboratory="ideal"`` is the
laboratory exactly as configured, photographed through ``CameraNoise.paper()`` as
before laboratories existed.

The result is cached in ``_cache/`` beside this file, keyed by its arguments, so that
the four notebooks measure it once per checkout.
"""

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import xarray as xr
from image_pipeline import _actual, sheet_calibrated

from stereotriax import assess
from stereotriax.rig import match_views
from stereotriax.synthetic.laboratory import Laboratory
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.render import render
from stereotriax.synthetic.rig import dummy_cylinder, paper_rig
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.triangulate import triangulate

CACHE = Path(__file__).resolve().parent / "_cache"


def hash_of(lab):
    """A short digest of a laboratory's every departure, for the cache key."""
    return hashlib.sha1(repr(lab).encode()).hexdigest()[:8]


def relative_scatter(scale=0.25, n_frames=15, seed=3, laboratory="typical"):
    """Standard deviation (mm) of displacements relative to one target, per world axis.

    Parameters
    ----------
    scale : float
        Resolution relative to the paper's cameras.
    n_frames : int
        Photos of the stationary dummy, 10 s apart.
    seed : int
        Seed of the photos' noise.
    laboratory : {"typical", "ideal"} or Laboratory
        The actual laboratory photographed (see the module docstring).

    Returns
    -------
    dict
        ``relative_sd``: [x, y, z] in mm (mean over targets of each target's standard
        deviation over frames, relative to the central target); ``targets``,
        ``n_frames``, ``scale``, ``laboratory`` (its name): what was measured.
    """
    lab = Laboratory.named(laboratory)
    actual = _actual(lab)
    tag = "" if actual is None else f"_{lab.name}{hash_of(lab)}"
    key = f"relative_scatter_sheet_s{scale}_n{n_frames}_seed{seed}{tag}.json"
    if (CACHE / key).exists():
        return json.loads((CACHE / key).read_text())
    rng = np.random.default_rng(seed)
    rig = paper_rig(scale=scale, faces=["front"])
    names = list(rig.cameras)
    dummy = dummy_cylinder()
    noise = CameraNoise.paper() if actual is None else lab.camera_noise
    cell = rig.cell if actual is None else lab.test_cell(rig.cell)
    times = 10.0 * np.arange(n_frames)
    grid = TargetGrid(layout="square")
    tracks = []
    for n in names:
        cam = lab.camera(n, rig.cameras[n])  # its lens
        clean = render(cam, dummy, cell=cell)
        shots = [
            noise.apply(
                clean if actual is None else lab.light(clean, cam, t, cell=cell), rng=rng, time=t
            )
            for t in times
        ]
        grey = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in shots])
        start = grid.detect(shots[0])
        tracks.append(HybridTracker("icgn", progress=False).track(grey, start, times=times))
    labels, uv = match_views(tracks)
    # cameras calibrated from rendered sheet photos, the nominal cell: as a user has them
    cameras, cell = sheet_calibrated(
        rig, rng=rng, noise=CameraNoise() if actual is None else None, laboratory=lab
    )
    tri = triangulate([cameras[n] for n in names], uv, cell)
    points = xr.Dataset(
        {k: (("time", "target"), tri.points[..., j]) for j, k in enumerate("xyz")},
        coords={"time": times, "target": np.arange(len(labels))},
    ).dropna("target", how="any")
    prec = assess.precision(points, windows=(1,))
    sd = [float(prec[f"mean_sd_{a}"].sel(reference="relative", window=1)) for a in "xyz"]
    out = {
        "relative_sd": sd,
        "targets": int(points.sizes["target"]),
        "n_frames": int(n_frames),
        "scale": float(scale),
        "laboratory": lab.name,
    }
    CACHE.mkdir(exist_ok=True)
    (CACHE / key).write_text(json.dumps(out))
    return out
