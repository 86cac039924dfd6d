"""Every target to large axial strain: the tracker over step schedules and template policies.

A rendered series of ``stereotriax.synthetic`` at 1/4 of the paper's resolution: the
front face seen by its stereo pair through the water-filled cell, the specimen under
homogeneous strain (``HomogeneousStrain``, axial ``ea`` from 0 to ``--max-strain``,
radial ``er = -ea / 2``), camera noise (shot and read noise, JPEG quality 95). The
targets are detected on frame 0 by ``TargetGrid.detect`` (colours classified, so the
red reference row and green reference column are known), matched to the renderer's
truth (the projected dot centres) by position, and tracked by ``HybridTracker`` with
``template="reference"``, ``"previous"`` and ``"auto"`` on series cut from the same
frames:

* steps of ``--step`` (1 %) to ``--max-strain``;
* steps of 1 % to 5 %, then of 2 % (``2 % above 5 %``);
* the mixed schedule 0, 0.5, 1, 2, 3.5, 5, 7, 9, 11, 13, 15 % (issue 20.3: on an
  independent renderer the red row beside the green intersection was lost from 9 %);
* every ``--coarse`` frames of the first (2 %, 3 % and 5 % steps). Between frames 3 %
  or more apart the dots at the ends of the view jump by more than half the dot pitch
  from a standstill: no local tracker can tell which dot is which then (a detection of
  the frame, the coarse pass of ``stereotriax.rig``'s chunks, is the remedy).

Printed per camera, series and policy, frame by frame: the targets ``lost``,
``predicted`` and ``corrected`` (``corrected``: measured after a second search; the
others are not measured), how many of the not measured are coloured reference dots
(row, column, origin), how many measured are ``wrong`` (more than 1 px off: matched on
another dot, the worst outcome, a silent one), and the RMS and largest error of the
measured displacements from frame 0 (pixel; the truth's displacement of the projected
centre, so the growing difference between a dot's image centroid and the image of its
centre is part of the error); then the smallest ZNCC, the tracking time per frame and
the departure of the measured steps from their neighbours' affine motion (what the
tracker's mis-track tolerance must allow, inside the grid and at its edge). For the
default policy, every target the tracker searched again (its DEBUG record, see
``_neighbours.search_again``): the first match and its ZNCC, the neighbours' affine
prediction, the departure of the match from it and its tolerance, and the outcome,
the positions given against the truth.

The laboratory can depart from the default specimen and camera: ``--dot-diameter``
(mm; 3.5 makes the tracker's windows reach the neighbouring columns and rows at 1/4
scale, where the red row, from the dot beside the green intersection on, was lost
before the PTV step judged each target against its own look) and ``--psf-sigma``
(optical blur, pixel).

Run: ``python benchmarks/large_strain.py [--max-strain 0.2] [--step 0.01]
[--dot-diameter 3.5] [--psf-sigma 1]`` (rendering takes a few minutes on one core;
``--frames-cache FILE`` keeps the frames).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import time
from pathlib import Path

import cv2
import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from stereotriax import synthetic
from stereotriax.synthetic.noise import CameraNoise
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.vocabulary import STATUS

render = importlib.import_module("stereotriax.synthetic.render")
rigmod = importlib.import_module("stereotriax.synthetic.rig")
SCALE = 0.25
POLICIES = ("reference", "previous", "auto")
T = STATUS["tracking"]
MEASURED = (T.tracked, T.corrected)
MIXED = (0.0, 0.005, 0.01, 0.02, 0.035, 0.05, 0.07, 0.09, 0.11, 0.13, 0.15)


class _Research(logging.Handler):
    """Collects the tracker's DEBUG records of re-searched targets, frame by frame."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records = []

    def emit(self, record):
        if hasattr(record, "research"):
            self.records.append((record.args[0], record.research))


def render_frames(eps, specimen, noise, *, seed=1):
    """Frames per camera ``(T, H, W, 3)`` and the truth Dataset, ``ea = eps``."""
    rig = rigmod.paper_rig(scale=SCALE, faces=("front",))
    times = 60.0 * np.arange(len(eps))
    dfm = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    series = render.render_series(
        rig, specimen, dfm, times, rng=np.random.default_rng(seed), noise=noise
    )
    return series.frames, series.truth


def start_and_truth(rgb0, grid, tu0, tv0):
    """Detected start (targets matched to a visible truth dot) and their truth index."""
    start = grid.detect(rgb0)
    ok = np.isfinite(tu0)
    d, j = cKDTree(np.stack([tu0[ok], tv0[ok]], 1)).query(
        np.stack([start.u.values, start.v.values], 1)
    )
    keep = np.flatnonzero(d < 1.0)
    return start.isel(target=keep), np.flatnonzero(ok)[j[keep]]


def run(grey, start, tid, tu, tv, policy):
    """Track one series with one policy; per-frame counts, errors and re-searches."""
    tracker = HybridTracker(template=policy, progress=False)
    handler = _Research()
    logger = logging.getLogger("stereotriax.tracking")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:
        t0 = time.process_time()
        ds = tracker.track(grey, start)
        per = (time.process_time() - t0) / max(len(grey) - 1, 1)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    st = ds.status.values
    meas = np.isin(st, MEASURED)
    du = (ds.u.values - ds.u.values[:1]) - (tu[:, tid] - tu[:1, tid])
    dv = (ds.v.values - ds.v.values[:1]) - (tv[:, tid] - tv[:1, tid])
    visible = np.isfinite(tu[:, tid])
    dep, edge = departures(ds.u.values, ds.v.values, meas)
    return {
        "departure": dep,
        "edge": edge,
        "status": st,
        "missed": visible & ~meas,
        "err": np.where(meas, np.hypot(du, dv), np.nan),
        "zncc": np.nanmin(np.where(meas, ds.zncc.values, np.nan)),
        "per": per,
        "research": handler.records,
    }


def departures(u, v, meas, k=8):
    """Departure (px) of each measured step from its neighbours' affine motion.

    ``u, v, meas (T, n) -> (T - 1, n)`` and ``edge (n,)``: per frame, the displacement
    since the frame before against a least-squares fit ``d = a + B dx`` of the ``k``
    nearest neighbours' displacements (frame-0 positions), evaluated at the target,
    NaN where the target or fewer than 3 neighbours were measured in both frames;
    ``edge``: the target's neighbours lie mostly on one side (the grid's border).
    Written here independently of the tracker's own check (``_neighbours``).
    """
    p0 = np.stack([u[0], v[0]], 1)
    nbr = cKDTree(p0).query(p0, k=k + 1)[1][:, 1:]
    dx = p0[nbr] - p0[:, None]
    edge = np.linalg.norm(dx.mean(1), axis=1) > 0.4 * np.linalg.norm(dx, axis=2).mean(1)
    x = np.concatenate([np.ones((*dx.shape[:2], 1)), dx], axis=2)  # (n, k, 3)
    out = np.full((len(u) - 1, len(p0)), np.nan)
    for t in range(1, len(u)):
        ok = meas[t] & meas[t - 1]
        d = np.stack([u[t] - u[t - 1], v[t] - v[t - 1]], 1)
        w = ok[nbr].astype(float)
        a = np.einsum("nk,nki,nkj->nij", w, x, x) + 1e-9 * np.eye(3)
        b = np.einsum("nk,nki,nkj->nij", w, x, np.where(ok[nbr][..., None], d[nbr], 0.0))
        fit = np.linalg.solve(a, b)[:, 0]  # the intercept: the motion at the target
        use = ok & (w.sum(1) >= 3)
        out[t - 1, use] = np.linalg.norm(d - fit, axis=1)[use]
    return out, edge


def schedules(eps, args):
    """``(label, frame indices)`` of each series, cut from the rendered strains."""

    def pick(values):
        values = [v for v in values if v <= eps[-1] + 1e-9]
        return np.array([int(np.argmin(np.abs(eps - v))) for v in values])

    one = np.round(np.arange(0.0, args.max_strain + 1e-9, args.step), 6)
    above = np.round(np.arange(0.07, args.max_strain + 1e-9, 0.02), 6)
    out = [(f"steps of {args.step:.0%}", pick(one))]
    out.append(("steps of 1 % to 5 %, then 2 %", pick([*np.arange(6) / 100, *above])))
    out.append(("mixed 0-0.5-1-2-3.5-5-7-...-15 %", pick(MIXED)))
    out += [(f"steps of {c * args.step:.0%}", pick(one)[::c]) for c in args.coarse]
    return out


def print_series(label, eps, rows, coloured, start, tu, tv, tid, max_lines):
    """The per-frame table of one series, then the re-searched targets of the default."""
    print(f"\n=== {label}: {len(tid)} targets ({int(coloured.sum())} coloured) ===")
    print("  strain  " + "  ".join(f"{p:^37s}" for p, _ in rows))
    print("  " + " " * 7 + "  ".join(" lost pred corr col wrong   RMS   max" for _ in rows))
    for i, e in enumerate(eps):
        cells = []
        for _, r in rows:
            st, m = r["status"][i], r["missed"][i]
            pred = int((m & (st == T.predicted)).sum())
            lost = int(m.sum()) - pred  # lost, or out of view where the truth is seen
            rms = np.sqrt(np.nanmean(r["err"][i] ** 2))
            wrong = int((r["err"][i] > 1.0).sum())  # measured, but more than 1 px off
            cells.append(
                f"{lost:5d}{pred:5d}{int((st == T.corrected).sum()):5d}"
                f"{int(m[coloured].sum()):4d}{wrong:6d} {rms:5.3f} {np.nanmax(r['err'][i]):5.2f}"
            )
        print(f"  {e:6.1%}  " + "  ".join(cells))
    print(f"  {'template':10s} {'min ZNCC':>9s} {'ms/frame':>9s} {'all measured':>13s}")
    for policy, r in rows:
        every = "yes" if not r["missed"].any() else f"no ({int(r['missed'].sum())})"
        print(f"  {policy:10s} {r['zncc']:9.4f} {r['per'] * 1e3:9.1f} {every:>13s}")
    print(
        f"  departure of measured steps from the neighbours' affine motion (px; the "
        f"tracker's tolerance {HybridTracker().mistrack_tol}): median / max inside, "
        "median / max at the grid's edge"
    )
    for policy, r in rows:
        dep, edge = r["departure"], r["edge"]
        inner, outer = dep[:, ~edge], dep[:, edge]
        print(
            f"  {policy:10s} {np.nanmedian(inner):.3f} / {np.nanmax(inner):.3f}   "
            f"{np.nanmedian(outer):.3f} / {np.nanmax(outer):.3f}"
        )
    research = rows[0][1]["research"]
    if not research:
        return
    print(
        f"  re-searched ({rows[0][0]}): frame strain row col kind: first match - truth "
        "(u, v) px, ZNCC; neighbours' prediction - truth; departure px -> outcome"
    )
    lines = 0
    for frame, rec in research:
        for k, i in enumerate(rec["target"]):
            if lines == max_lines:
                print(f"  ... (more; --max-lines {max_lines})")
                return
            truth = np.array([tu[frame, tid[i]], tv[frame, tid[i]]])
            match = np.array([rec["match_u"][k], rec["match_v"][k]]) - truth
            pred = np.array([rec["pred_u"][k], rec["pred_v"][k]]) - truth
            print(
                f"  {frame:3d} {eps[frame]:6.1%} {int(start.row.values[i]):+3d} "
                f"{int(start.col.values[i]):+3d} {int(start.kind.values[i])}: "
                f"({match[0]:+7.2f}, {match[1]:+7.2f}) {rec['zncc'][k]:5.3f}; "
                f"({pred[0]:+6.2f}, {pred[1]:+6.2f}); {rec['departure'][k]:6.2f} "
                f"(tol {rec['tolerance'][k]:.2f}) -> "
                f"{T.meanings[int(rec['status'][k])]}"
            )
            lines += 1


def load_or_render(eps, specimen, noise, cache):
    if cache is not None and cache.exists() and cache.with_suffix(".nc").exists():
        data = np.load(cache)
        frames = {k: data[k] for k in data.files}
        return frames, xr.open_dataset(cache.with_suffix(".nc")).load()
    frames, truth = render_frames(eps, specimen, noise)
    if cache is not None:
        np.savez_compressed(cache, **frames)
        truth.drop_vars("datetime").to_netcdf(cache.with_suffix(".nc"))
    return frames, truth


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-strain", type=float, default=0.20)
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--frames-cache", type=Path, help="npz file to keep the rendered frames")
    ap.add_argument(
        "--coarse", type=int, nargs="*", default=[2, 3, 5], help="also every n-th frame only"
    )
    ap.add_argument("--dot-diameter", type=float, help="dot diameter, mm (default 2.5)")
    ap.add_argument("--psf-sigma", type=float, default=0.0, help="optical blur, pixel")
    ap.add_argument("--policies", nargs="*", default=list(POLICIES), choices=POLICIES)
    ap.add_argument("--max-lines", type=int, default=40, help="re-searched targets shown")
    args = ap.parse_args(argv)
    one = np.arange(0.0, args.max_strain + 1e-9, args.step)
    eps = np.unique(np.round(np.concatenate([one, [0.005, 0.035]]), 6))
    eps = eps[eps <= args.max_strain + 1e-9]
    kw = {} if args.dot_diameter is None else {"dot_diameter": args.dot_diameter}
    specimen = synthetic.Specimen(**kw)
    noise = CameraNoise(psf_sigma=args.psf_sigma)
    t0 = time.perf_counter()
    frames, truth = load_or_render(eps, specimen, noise, args.frames_cache)
    print(
        f"{len(eps)} frames per camera to {eps[-1]:.0%} axial strain (er = -ea/2), "
        f"scale {SCALE}, through the cell, dots {specimen.dot_diameter} mm, blur "
        f"{args.psf_sigma} px; rendered in {time.perf_counter() - t0:.0f} s"
    )
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    for cam, rgb in frames.items():
        grey_all = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb])
        tu_all = truth.u.sel(camera=cam).values
        tv_all = truth.v.sel(camera=cam).values
        start, tid = start_and_truth(rgb[0], grid, tu_all[0], tv_all[0])
        coloured = start.kind.values != 0  # row/column reference, origin
        for policy in args.policies:  # compile the kernels outside the timings
            HybridTracker(template=policy, progress=False).track(grey_all[:2], start)
        for label, idx in schedules(eps, args):
            grey, tu, tv = grey_all[idx], tu_all[idx], tv_all[idx]
            rows = [(p, run(grey, start, tid, tu, tv, p)) for p in args.policies]
            print_series(
                f"{cam}, {label}", eps[idx], rows, coloured, start, tu, tv, tid, args.max_lines
            )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
