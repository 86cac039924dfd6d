"""Rendering speed: one camera's frame of the paper's specimen through the cell.

Prints wall and CPU seconds per noise-free frame at full resolution (3648 x 4864,
17.7 MP) and at scale 1/4, the number of dots in view, the cost of the camera noise
model, and ratios to a baseline measured in the same process (decoding the same
frame as a quality-95 JPEG, the per-frame floor of any tracker).

Bars (issue 3): at most 10 s per full-resolution frame, 0.5 s at scale 1/4.

Usage::

    python benchmarks/render.py [--repeat N] [--deformed]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from stereotriax.synthetic import Barrelling, Specimen
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.synthetic.render import image_truth, render
from stereotriax.synthetic.rig import paper_rig
from stereotriax.synthetic.stages import ground_truth


def timed(fn, repeat):
    best_wall, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, out


def dots_in_view(rig, name, sp):
    """(dots drawn: front-facing, unhidden, centre in the image; dots of the face)."""
    cam = rig.cameras[name]
    tg = sp.targets()
    xyz = np.stack([tg[k].values for k in "xyz"], -1)
    normal = xyz * [1, 0, 1] / sp.radius
    facing = np.einsum("ij,ij->i", normal, cam.center - xyz) > 0.1 * np.linalg.norm(
        cam.center - xyz, axis=-1
    )
    uv, status = rig.cell.project(cam, xyz)
    w, h = cam.size
    inside = (status == 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    drawn = int((facing & inside & ~tg["hidden"].values).sum())
    tr = image_truth(rig, ground_truth(sp, Barrelling(), [0.0], ["front"]))
    return drawn, int(np.isfinite(tr.u.sel(camera=name)).sum())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="runs per case (best is kept)")
    ap.add_argument("--deformed", action="store_true", help="10 %% barrelling instead of rest")
    args = ap.parse_args()

    deformation = Barrelling(eps_a=0.10) if args.deformed else None
    name = "front_left"
    print(f"camera {name} through the cell; deformation: {deformation}")
    rows = []
    for label, sp in (("Specimen()", Specimen()), ("Specimen.paper()", Specimen.paper())):
        sp.targets()  # build the target table outside the timings
        for scale in (1.0, 0.25):
            rows.append((label, *bench(sp, scale, name, deformation, args.repeat)))
    print(
        f"{'specimen':>16} {'scale':>6} {'size':>11} {'drawn':>6} {'face':>5} "
        f"{'render wall s':>14} {'render cpu s':>13} {'x jpeg decode':>14} "
        f"{'noise wall s':>13} {'noise cpu s':>12}"
    )
    for label, scale, w, h, drawn, n, wall, cpu, base, nwall, ncpu in rows:
        print(
            f"{label:>16} {scale:>6.3g} {w:>5}x{h:<5} {drawn:>6} {n:>5} {wall:>14.2f} "
            f"{cpu:>13.2f} {wall / base:>14.1f} {nwall:>13.2f} {ncpu:>12.2f}"
        )
    print("drawn: dots in the image; face: dots of the Front face (ground truth) in view")
    print("bars: full resolution <= 10 s, scale 1/4 <= 0.5 s (render only)")


def bench(sp, scale, name, deformation, repeat):
    rig = paper_rig(scale=scale, faces=("front",))
    cam = rig.cameras[name]
    drawn, n_face = dots_in_view(rig, name, sp)
    wall, cpu, img = timed(lambda: render(cam, sp, deformation, cell=rig.cell), repeat)
    frame = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
    _, buf = cv2.imencode(".jpg", frame[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    base, _, _ = timed(lambda: cv2.imdecode(buf, cv2.IMREAD_COLOR), 3)
    noise = CameraNoise.paper()
    rng = np.random.default_rng(0)
    nwall, ncpu, _ = timed(lambda: noise.apply(img, rng=rng), 1)
    w, h = cam.size
    return scale, w, h, drawn, n_face, wall, cpu, base, nwall, ncpu


if __name__ == "__main__":
    main()
