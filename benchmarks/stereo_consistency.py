"""What a swapped camera pair or a wrong calibration file does to the stereo rays.

Run: ``python benchmarks/stereo_consistency.py [--scale 0.25]``

Renders the synthetic front face through the water-filled cell (at rest, then a
homogeneous 0.4 % axial compression), detects and numbers the targets in both
frames, and triangulates them with (a) the right cameras, (b) the two cameras' photos
swapped, (c) the calibration of another stereo pair (closer and wider). For each it
prints the first frame's median ray miss distance (mm), its ratio to the miss
distance the calibration allows (:func:`stereotriax.rig.expected_miss_distance`, at
the default 0.5 px and at a 0.1 px calibration RMS), through the typed cell and through
the cell whose pose :func:`stereotriax.cellfit.refine_faces` refined from the same
photos (as ``Test.measure`` does before judging), and the regression axial strain the
points would give, against the truth: what a run without the check would have reported.
The check (``rig.check_stereo``) stops a run whose median ratio after the refinement
exceeds ``rig.FACE_MISS_RATIO``; a refinement that moves the cell implausibly far stops
it too (``CellFitError``).
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np
import xarray as xr

from stereotriax import cellfit, io, synthetic
from stereotriax.errors import CellFitError
from stereotriax.rig import FACE_MISS_RATIO, Face, expected_miss_distance, match_views
from stereotriax.rig import _detections_as_tracks as as_tracks
from stereotriax.strain import regression_axial_strain
from stereotriax.synthetic import rig as rigmod
from stereotriax.synthetic.render import render_series
from stereotriax.targets import TargetGrid
from stereotriax.triangulate import triangulate

EPS = 4e-3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=0.25)
    args = parser.parse_args()
    specimen = synthetic.Specimen()
    rig = rigmod.paper_rig(scale=args.scale, faces=("front",))
    times = np.array([0.0, 60.0])
    ea = synthetic.TimeSeries(times, np.array([0.0, EPS]))
    er = synthetic.TimeSeries(times, np.array([0.0, -EPS / 2]))
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    with tempfile.TemporaryDirectory() as tmp:
        series = render_series(
            rig,
            specimen,
            synthetic.HomogeneousStrain(eps_a=ea, eps_r=er),
            times,
            rng=np.random.default_rng(3),
            out_dir=tmp,
        )
        det = {
            c: [grid.detect(io.read_image(p, grey=False)) for p in series.paths[c]]
            for c in rig.cameras
        }
    a, b = list(rig.cameras)
    other = rigmod.paper_rig(scale=args.scale, faces=("front",), distance=200.0, stereo_angle=60.0)
    cases = {
        "right cameras": (dict(rig.cameras), det),
        "photos swapped": (dict(rig.cameras), {a: det[b], b: det[a]}),
        "another pair's calibration": (dict(other.cameras), det),
    }
    print(f"front face through the cell, scale {args.scale}; truth: axial strain {EPS:.4%}")
    print(f"the run stops when the median ratio exceeds {FACE_MISS_RATIO:g}")
    for name, (cams, d) in cases.items():
        frames = []
        for k in range(2):
            tracks = [as_tracks(d[c][k]) for c in cams]
            labels, uv = match_views(tracks)
            tri = triangulate(list(cams.values()), uv, rig.cell)
            frames.append((labels, uv, tri))
        labels, uv, tri = frames[0]
        ok = tri.status == 0
        ratios = {}
        face = Face(name="front", cameras=cams, cell=rig.cell)
        try:
            refined = cellfit.refine_faces([face], {"front": uv[:, 0]})[0][0].cell
            after = triangulate(list(cams.values()), uv, refined)
        except CellFitError as exc:
            refined, after = None, f"stops: {str(exc)[:60]}"
        for rms in (None, 0.1):
            face = Face(name="front", cameras=cams, cell=rig.cell,
                        rms_px=None if rms is None else dict.fromkeys(cams, rms))  # fmt: skip
            exp = expected_miss_distance(face, tri.points, uv)
            ratios[rms] = float(np.median(tri.miss_distance[ok] / exp[ok]))
            if refined is not None:
                good = after.status == 0
                exp = expected_miss_distance(face, after.points, uv)
                ratios[rms, "fit"] = float(np.median(after.miss_distance[good] / exp[good]))
        # the axial strain these points give (frames matched by label)
        common = labels.intersection(frames[1][0])
        pts = []
        for lab, _, t in frames:
            at = lab.get_indexer(common)
            pts.append(t.points[0, at])
        p = np.stack(pts)  # (time, target, 3)
        ds = xr.Dataset(
            {k: (("time", "face", "target"), p[:, None, :, i]) for i, k in enumerate("xyz")},
            coords={
                "time": times,
                "row": ("target", common.get_level_values(0).to_numpy(np.int64)),
                "col": ("target", common.get_level_values(1).to_numpy(np.int64)),
            },
        )
        eps = float(regression_axial_strain(ds)["eps_a"][1, 0])
        fit = (
            after
            if refined is None
            else f"{ratios[None, 'fit']:.3g} (0.5 px), {ratios[0.1, 'fit']:.3g} (0.1 px)"
        )
        print(
            f"  {name:27s} median miss {np.median(tri.miss_distance[ok]):.4f} mm; ratio "
            f"{ratios[None]:.3g} (0.5 px default), {ratios[0.1]:.3g} (0.1 px RMS); after the "
            f"cell's fit {fit}; axial strain {eps:.4%} ({100 * (eps / EPS - 1):+.1f} %)"
        )


if __name__ == "__main__":
    main()
