"""Sub-pixel bias and scatter on real photographs moved by exact sub-pixel steps, over dot sizes.

Real optics, real sensor, real dot edges: the stereo photographs of the DICe dot plate
(2448 x 2048 greyscale JPEG, black dots about 95 px across, 228 px apart) are turned
into image series of dots ``D`` px across (``--sizes``, default 5 to 40 px) with
exactly known sub-pixel motion, ``k`` frames a series (``--phases``, default 10: steps
of 0.1 px):

1. the photo is resampled once by ``m = D k / D0`` (``D0`` its median dot diameter,
   measured with ``stereotriax.targets.find_blobs``): down with ``cv2.INTER_AREA``
   (the area average over each new pixel, the anti-aliasing filter of a pixel that
   integrates light) or up with ``cv2.INTER_LANCZOS4`` (a band-limited interpolation:
   no detail is added, the frames below are then a plain ``D0 / D`` area average of
   the photo);
2. frame ``s`` (``s = 0 .. k - 1``) is that one resampled image shifted by ``s``
   whole pixels (in both axes: a diagonal step) and block-averaged ``k x k``.

The shift is exact whatever the resampling did: every frame is cut from the *same*
fixed image, and a ``k x k`` block average of it moved by ``s`` of its pixels is
the image of the same scene by a sensor grid moved by exactly ``s / k`` of the new
pixels (each binned pixel integrates the same scene over a box moved by ``s``). The
resampling only sets the scene (the photo's dots at the new size, its edges, its
noise); it cannot make the known motion wrong. Frames stay floating point (no 8-bit
rounding): what differs between frames is only where the pixels fall. The dots keep
the plate's spacing (2.4 diameters between centres), so at small sizes a subset of
the usual size holds parts of the neighbouring dots.

A second series (``--strain``, at the sizes ``--strain-sizes``) adds a homogeneous
stretch (axial ``-e``, lateral ``+e/2`` about the image centre, ``e`` growing to
``--strain``) by resampling the resampled image (Lanczos, on dots ``k`` times the
final size) before binning; its truth is the affine map at each dot centre.

Dots are found on frame 0 by ``find_blobs`` (ring markers dropped). Every method
measures the displacement of each dot from frame 0; per dot size, method and series
the script prints the bias per sub-pixel phase (mean error over the dots at each phase
of the true displacement, u and v), the largest |bias|, the scatter about the
per-phase bias (SD), the RMS error, its ratio to the plain reference's, and the time
per target and frame; then a summary of the default against the goals (max |bias| <=
0.002 px, RMS <= 1.05x the plain reference, at every size).

Methods:

* ``HybridTracker`` (default: quintic, central-difference reference gradients, the
  central dot's edge pixels, subset radius ``ceil(1.2 r + 5)``), and each option:
  ``subset_pixels="all"``; ``subset_radius`` by a tighter (``ceil(r + 4)``) and a
  wider (``ceil(1.6 r + 8)``) rule; ``gradient="spline"``; ``order=3`` (the fast
  option);
* ``biquadratic``: ``HybridTracker("biquadratic")`` (ZNCC + 9-point quadric);
* ``plain IC-GN``: a reference written here, independent of the package: affine shape
  function, all pixels of a 21 x 21 subset (larger where the dots are: half side
  ``ceil(r + 4)``), ZNSSD, quintic B-spline of the *whole* current image
  (``scipy.ndimage.spline_filter`` then ``map_coordinates(prefilter=False)``),
  reference gradients by central differences, iterated to a step below 1e-5 px;
* peers on the same images: ``trackpy.locate``, per-dot
  ``skimage.registration.phase_cross_correlation`` (upsampled 100x, the plain
  reference's crops), and pyidi's Lucas-Kanade run in a separate interpreter
  (``--pyidi-python``, default ``/work/venv-pyidi/bin/python`` when it exists: pyidi
  pulls ``opencv-python``, which must not share an environment with
  ``opencv-contrib-python-headless``), on the first ``--pyidi-images`` photographs
  only (slow; its time includes starting that interpreter and compiling its kernels).

Run: ``python benchmarks/subpixel_real.py [--data DIR] [--sizes 5 7 10 14 20 28 40]
[--images 4]`` (about 15 minutes on one core; ``--methods tracker plain`` for the
package's own). Without the photographs (``../shared/data`` beside the project) it
prints "skipped: no ../shared/data" and exits 0.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
# ruff: noqa: E402  (the thread limits must be set before numpy is imported)

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import xarray as xr
from scipy import ndimage as ndi

from stereotriax.targets import find_blobs
from stereotriax.tracking import HybridTracker

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT / ".." / "shared" / "data"
PLATE = "dice-dot-plate"
PYIDI_PYTHON = Path("/work/venv-pyidi/bin/python")
REF_RADIUS = 10  # 21 x 21 subsets for the plain IC-GN, phase correlation and pyidi


def tight_rule(r):  # the tighter subset-radius rule tried (r: the dot radius, px)
    return r + 4


def wide_rule(r):  # ... and the wider one
    return 1.6 * r + 8


# --- image series -----------------------------------------------------------------------


def bin_image(full: np.ndarray, k: int, offset: int, shape) -> np.ndarray:
    """Block average ``k x k`` of ``full[offset:, offset:]`` to ``shape`` (rows, cols).

    Binned pixel ``i`` covers full pixels ``offset + k i ... offset + k i + k - 1``: its
    centre is at full coordinate ``offset + k i + (k - 1) / 2``.
    """
    h, w = shape
    crop = full[offset : offset + h * k, offset : offset + w * k]
    return crop.reshape(h, k, w, k).mean(axis=(1, 3), dtype=np.float64)


def dot_diameter(photo: np.ndarray) -> float:
    """Median diameter (px) of the plain dots of a photograph (ring markers dropped)."""
    ds = find_blobs(np.clip(np.rint(photo), 0, 255).astype(np.uint8), polarity="dark")
    return float(2 * np.sqrt(np.median(ds.area.values[~ds.ring.values]) / np.pi))


def resample(photo: np.ndarray, factor: float) -> np.ndarray:
    """The photo scaled by ``factor`` (float32): area average down, Lanczos up.

    ``cv2.INTER_AREA`` gives each new pixel the mean of the photo over its footprint
    (a pixel that integrates light: the anti-aliasing filter of a sensor);
    ``cv2.INTER_LANCZOS4`` interpolates the photo band-limited, adding no detail.
    """
    h, w = photo.shape
    size = (round(w * factor), round(h * factor))
    interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LANCZOS4
    return cv2.resize(photo.astype(np.float32), size, interpolation=interp)


def stretch_full(full: np.ndarray, e: float) -> np.ndarray:
    """Resample ``full`` under ``X' = C + A (X - C)``, ``A = diag(1 - e, 1 + e / 2)``.

    Rows (axial) shorten by ``e``, columns widen by ``e / 2``; ``C`` the image centre.
    """
    h, w = full.shape
    c = np.array([(h - 1) / 2, (w - 1) / 2])
    a_inv = np.diag([1 / (1 - e), 1 / (1 + e / 2)])  # (row, col)
    t = c - a_inv @ c
    # warpAffine works in (x=col, y=row); WARP_INVERSE_MAP: dst(Y) = src(M Y)
    m = np.array([[a_inv[1, 1], 0, t[1]], [0, a_inv[0, 0], t[0]]])
    return cv2.warpAffine(
        full.astype(np.float32),
        m,
        (w, h),
        flags=cv2.INTER_LANCZOS4 | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


def make_series(full: np.ndarray, k: int, *, strain: float = 0.0):
    """Frames ``(k, h, w)`` and the map of true displacement per frame.

    ``full`` is the (resampled) photo. Frame ``s`` is it shifted by ``s`` of its pixels
    (offset ``k - s``), and with ``strain > 0`` stretched by ``e = strain * s / (k - 1)``,
    then binned ``k x k``.
    Returns ``frames``, and ``truth(pts) -> (k, n, 2)`` the true displacement (row, col)
    of binned points ``pts (n, 2)`` of frame 0 in every frame.
    """
    h = (full.shape[0] - 2 * k) // k
    w = (full.shape[1] - 2 * k) // k
    c = np.array([(full.shape[0] - 1) / 2, (full.shape[1] - 1) / 2])
    frames, specs = [], []
    for s in range(k):
        e = strain * s / max(k - 1, 1)
        src = stretch_full(full, e) if e else full
        frames.append(bin_image(src, k, k - s, (h, w)))
        specs.append((s, e))

    def truth(pts):
        out = []
        x = k + k * np.asarray(pts, float) + (k - 1) / 2  # full-resolution (row, col)
        for s, e in specs:
            a = np.array([1 - e, 1 + e / 2])
            xs = c + a * (x - c)
            b = (xs - (k - s) - (k - 1) / 2) / k
            out.append(b - pts)
        return np.stack(out)

    return np.stack(frames), truth


def find_dots(frame0: np.ndarray):
    """Dot centres ``(n, 2)`` (row, col) and areas on a binned frame: plain dots only,
    far enough from the border for every method's windows."""
    ds = find_blobs(np.clip(np.rint(frame0), 0, 255).astype(np.uint8), polarity="dark")
    pts = np.stack([ds.v.values, ds.u.values], axis=1)
    r_dot = np.sqrt(np.median(ds.area.values) / np.pi)
    margin = max(2 * REF_RADIUS, int(np.ceil(wide_rule(r_dot))) + 14)
    h, w = frame0.shape
    keep = (
        ~ds.ring.values
        & (pts[:, 0] > margin)
        & (pts[:, 1] > margin)
        & (pts[:, 0] < h - 1 - margin)
        & (pts[:, 1] < w - 1 - margin)
    )
    return pts[keep], ds.area.values[keep]


# --- methods: (frames (T, h, w), pts (n, 2), area (n,)) -> positions (T, n, 2) ---------


def tracker_method(method="icgn", *, radius_rule=None, **kw):
    """``HybridTracker(method, **kw)``; ``radius_rule(r)``: the subset radius from the
    dots' median radius ``r`` (px), rounded up."""

    def run(frames, pts, area):
        if radius_rule is not None:
            r_dot = np.sqrt(np.median(area) / np.pi)
            kw["subset_radius"] = max(3, int(np.ceil(radius_rule(r_dot))))
        start = xr.Dataset(
            {"u": ("target", pts[:, 1]), "v": ("target", pts[:, 0]), "area": ("target", area)},
            coords={"target": np.arange(len(pts))},
        )
        ds = HybridTracker(method, progress=False, **kw).track(frames, start)
        ok = np.isin(ds.status.values, (0, 4))  # tracked, corrected
        pos = np.stack([ds.v.values, ds.u.values], axis=2)
        pos[~ok] = np.nan
        return pos

    return run


def ref_radius(area) -> int:
    """21 x 21 subsets, larger where the dots need it (k = 5: dots ~19 px across)."""
    return max(REF_RADIUS, int(np.ceil(np.sqrt(np.median(area) / np.pi) + 4)))


def plain_icgn(frames, pts, area, *, tol=1e-5, max_iter=100):
    """Textbook IC-GN with ZNSSD (Pan et al. 2013), independent of ``stereotriax``.

    Affine warp ``p = (u, u_x, u_y, v, v_x, v_y)``, all pixels of the square subset of
    half side ``radius`` centred on the pixel nearest each dot, reference gradients by
    central differences, the current image a quintic B-spline of the whole frame.
    """
    radius = ref_radius(area)
    ref = frames[0]
    gy, gx = np.gradient(ref)
    c = np.rint(pts).astype(int)
    d = pts - c
    eta, xi = (
        g.ravel().astype(float) for g in np.mgrid[-radius : radius + 1, -radius : radius + 1]
    )
    rr = c[:, 0, None] + eta.astype(int)
    cc = c[:, 1, None] + xi.astype(int)
    f = ref[rr, cc]
    fx, fy = gx[rr, cc], gy[rr, cc]
    fm = f.mean(axis=1, keepdims=True)
    fz = f - fm
    df = np.sqrt((fz**2).sum(axis=1, keepdims=True))
    jac = np.stack([fx, fx * xi, fx * eta, fy, fy * xi, fy * eta], axis=2)
    hinv = np.linalg.inv(np.einsum("nki,nkj->nij", jac, jac))
    n = len(pts)
    out = np.full((len(frames), n, 2), np.nan)
    out[0] = pts
    p = np.zeros((n, 6))
    rad = radius * np.sqrt(2)
    for t in range(1, len(frames)):
        coef = ndi.spline_filter(frames[t], order=5, mode="mirror")
        todo = np.ones(n, bool)
        for _ in range(max_iter):
            if not todo.any():
                break
            q = p[todo]
            col = c[todo, 1, None] + xi + q[:, 0, None] + q[:, 1, None] * xi + q[:, 2, None] * eta
            row = c[todo, 0, None] + eta + q[:, 3, None] + q[:, 4, None] * xi + q[:, 5, None] * eta
            g = ndi.map_coordinates(
                coef, [row.ravel(), col.ravel()], order=5, prefilter=False, mode="mirror"
            ).reshape(row.shape)
            gz = g - g.mean(axis=1, keepdims=True)
            dg = np.sqrt((gz**2).sum(axis=1, keepdims=True))
            res = fz[todo] - df[todo] / dg * gz
            dp = -np.einsum("nij,nkj,nk->ni", hinv[todo], jac[todo], res)
            p[todo] = _compose(q, dp)
            step = np.sqrt(
                dp[:, 0] ** 2 + dp[:, 3] ** 2 + rad**2 * (dp[:, [1, 2, 4, 5]] ** 2).sum(1)
            )
            idx = np.flatnonzero(todo)
            todo[idx[step < tol]] = False
        bad = todo | ~np.isfinite(p).all(axis=1)
        u = p[:, 0] + p[:, 1] * d[:, 1] + p[:, 2] * d[:, 0]
        v = p[:, 3] + p[:, 4] * d[:, 1] + p[:, 5] * d[:, 0]
        pos = pts + np.stack([v, u], axis=1)
        pos[bad] = np.nan
        out[t] = pos
        p[bad] = 0.0
    return out


def _compose(p, dp):
    """``W(p) o W(dp)^-1`` for affine warps in (u, u_x, u_y, v, v_x, v_y)."""

    def mat(q):
        m = np.zeros((len(q), 3, 3))
        m[:, 0] = np.stack([1 + q[:, 1], q[:, 2], q[:, 0]], 1)
        m[:, 1] = np.stack([q[:, 4], 1 + q[:, 5], q[:, 3]], 1)
        m[:, 2, 2] = 1
        return m

    m = mat(p) @ np.linalg.inv(mat(dp))
    return np.stack(
        [m[:, 0, 2], m[:, 0, 0] - 1, m[:, 0, 1], m[:, 1, 2], m[:, 1, 0], m[:, 1, 1] - 1], 1
    )


def trackpy_method(frames, pts, area):
    import trackpy

    trackpy.quiet()
    diam = int(2 * np.sqrt(np.median(area) / np.pi) + 4) | 1
    out = np.full((len(frames), len(pts), 2), np.nan)
    for t, img in enumerate(frames):
        # trackpy finds bright features: invert the dark dots
        feat = trackpy.locate(255.0 - img, diam, max_iterations=10)
        if len(feat) == 0:
            continue
        loc = feat[["y", "x"]].to_numpy()
        dist = np.linalg.norm(loc[None] - pts[:, None], axis=2)
        j = np.argmin(dist, axis=1)
        near = dist[np.arange(len(pts)), j] < 2.0
        out[t, near] = loc[j[near]]
    # positions relative to trackpy's own frame-0 estimate, on the detected centres
    return out - out[:1] + pts


def pcc_method(frames, pts, area):
    from skimage.registration import phase_cross_correlation

    radius = ref_radius(area)
    c = np.rint(pts).astype(int)
    out = np.full((len(frames), len(pts), 2), np.nan)
    out[0] = pts
    for i, (r0, c0) in enumerate(c):
        sl = np.s_[r0 - radius : r0 + radius + 1, c0 - radius : c0 + radius + 1]
        for t in range(1, len(frames)):
            shift, _, _ = phase_cross_correlation(
                frames[0][sl], frames[t][sl], upsample_factor=100
            )
            out[t, i] = pts[i] - shift  # it returns the shift registering t onto 0
    return out


_PYIDI_SCRIPT = r"""
import json, sys, tempfile, time, warnings
import numpy as np
import pyidi
data = np.load(sys.argv[1])
video, pts, radius = data["video"], data["pts"], int(data["radius"])
t0 = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
    warnings.simplefilter("ignore")
    vr = pyidi.VideoReader(video, root=tmp)
    lk = pyidi.LucasKanade(vr)
    lk.set_points(np.rint(pts).astype(int))
    lk.configure(roi_size=(2 * radius + 1, 2 * radius + 1), int_order=3, verbose=0,
                 show_pbar=False, processes=1, tol=1e-8, max_nfev=50)
    if hasattr(lk, "get_displacements"):
        disp = lk.get_displacements(autosave=False)
    else:
        lk.calculate_displacements()
        disp = lk.displacements
np.save(sys.argv[2], np.asarray(disp, float))
print(json.dumps({"seconds": time.perf_counter() - t0, "version": pyidi.__version__}))
"""


def pyidi_method(python: Path):
    def run(frames, pts, area):
        with tempfile.TemporaryDirectory() as tmp:
            inp, outp = Path(tmp) / "in.npz", Path(tmp) / "out.npy"
            np.savez(inp, video=frames, pts=pts, radius=ref_radius(area))
            res = subprocess.run(
                [str(python), "-c", _PYIDI_SCRIPT, str(inp), str(outp)],
                capture_output=True,
                text=True,
                timeout=1800,
            )
            if res.returncode != 0:
                raise RuntimeError(res.stderr.strip().splitlines()[-1] if res.stderr else "?")
            disp = np.load(outp)  # (n, T, 2) displacement (row, col) from frame 0
            run.info = json.loads(res.stdout.strip().splitlines()[-1])
        # pyidi tracks from the integer subset centres: the dot's displacement
        return pts[None] + np.transpose(disp, (1, 0, 2))

    return run


# --- scoring ----------------------------------------------------------------------------


def score(est, pts, truth, k):
    """Errors per phase; ``est (T, n, 2)`` positions, ``truth (T, n, 2)`` displacements."""
    err = (est - pts[None]) - truth
    phase = np.mod(truth, 1.0)
    err, phase = err[1:], phase[1:]  # frame 0 is the reference itself
    bins = np.clip(np.rint(phase * k).astype(int) % k, 0, k - 1)
    bias = np.full((k, 2), np.nan)
    resid = np.full_like(err, np.nan)
    for a in range(2):
        for b in range(k):
            sel = bins[..., a] == b
            e = err[..., a][sel]
            if np.isfinite(e).any():
                bias[b, a] = np.nanmean(e)
                resid[..., a][sel] = e - bias[b, a]
    fails = int((~np.isfinite(err).all(axis=2)).sum())
    return {
        "bias": bias,
        "max_bias": float(np.nanmax(np.abs(bias))),
        "sd": float(np.sqrt(np.nanmean(resid**2))),
        "rms": float(np.sqrt(np.nanmean(err**2))),
        "fails": fails,
    }


DEFAULT = "tracker (default)"
REFERENCE = "plain IC-GN"


def methods_table(args):
    m = {
        DEFAULT: tracker_method(),
        "tracker all pixels": tracker_method(subset_pixels="all"),
        "tracker r=ceil(r+4)": tracker_method(radius_rule=tight_rule),
        "tracker r=ceil(1.6r+8)": tracker_method(radius_rule=wide_rule),
        "tracker all, r+4": tracker_method(subset_pixels="all", radius_rule=tight_rule),
        "tracker spline grad": tracker_method(gradient="spline"),
        "tracker order=3": tracker_method(order=3),
        "biquadratic": tracker_method("biquadratic"),
        REFERENCE: plain_icgn,
        "trackpy.locate": trackpy_method,
        "phase_xcorr": pcc_method,
    }
    if args.pyidi_python:
        m["pyidi LK"] = pyidi_method(Path(args.pyidi_python))
    if args.methods:
        m = {k: v for k, v in m.items() if any(s in k for s in args.methods)}
    return m


def run_series(methods, fulls, size, k, strain, args):
    """Every method on the series of every photo at one dot size -> scores, us/target."""
    errs = {name: [] for name in methods}
    times = dict.fromkeys(methods, 0.0)
    n_dots = dict.fromkeys(methods, 0)
    n_targets = 0
    for i_photo, (photo, d0) in enumerate(fulls):
        frames, truth_fn = make_series(resample(photo, size * k / d0), k, strain=strain)
        pts, area = find_dots(frames[0])
        truth = truth_fn(pts)
        n_targets += len(pts)
        for name, fn in methods.items():
            if name == "pyidi LK" and i_photo >= args.pyidi_images:
                continue  # slow: the first photographs only
            t0 = time.perf_counter()
            try:
                est = fn(frames, pts, area)
            except Exception as exc:  # a peer failing must not stop the benchmark
                print(f"  {name} failed: {exc!r}")
                est = np.full((len(frames), len(pts), 2), np.nan)
            times[name] += time.perf_counter() - t0
            errs[name].append((est, pts, truth))
            n_dots[name] += len(pts)
    scores = {}
    for name in methods:
        est = np.concatenate([e for e, _, _ in errs[name]], axis=1)
        pts = np.concatenate([p for _, p, _ in errs[name]], axis=0)
        tr = np.concatenate([t for _, _, t in errs[name]], axis=1)
        scores[name] = score(est, pts, tr, k)
        scores[name]["us"] = times[name] / ((k - 1) * n_dots[name]) * 1e6
        scores[name]["dots"] = n_dots[name]
    return scores, n_targets


def print_scores(title, scores, n_targets, k):
    print(f"\n=== {title}; {n_targets} dots x {k - 1} frames, step {1 / k:.3f} px ===")
    ref = scores.get(REFERENCE)
    print(
        f"  {'method':24s} {'max|bias|':>9s} {'SD':>8s} {'RMS':>8s} "
        f"{'RMS/ref':>7s} {'us/target':>9s} {'fails':>6s}"
    )
    for name, s in scores.items():
        ratio = s["rms"] / ref["rms"] if ref else np.nan
        print(
            f"  {name:24s} {s['max_bias']:9.5f} {s['sd']:8.5f} {s['rms']:8.5f} "
            f"{ratio:7.3f} {s['us']:9.1f} {s['fails']:6d}"
            + (f"  ({s['dots']} dots)" if s["dots"] != n_targets else "")
        )
    phases = np.arange(k) / k
    for a, axis in ((1, "u"), (0, "v")):
        print(f"\n  bias in {axis} (px) per sub-pixel phase of the true displacement:")
        print(f"  {'method':24s} " + " ".join(f"{ph:7.3f}" for ph in phases))
        for name, s in scores.items():
            print(f"  {name:24s} " + " ".join(f"{b:+7.4f}" for b in s["bias"][:, a]))


def main(argv=None):
    warnings.filterwarnings("ignore", message=".*inplace keyword.*")  # pandas in trackpy
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data folder")
    ap.add_argument(
        "--sizes",
        type=float,
        nargs="+",
        default=[5, 7, 10, 14, 20, 28, 40],
        help="dot diameters (px)",
    )
    ap.add_argument("--phases", type=int, default=10, help="frames a series (step 1/phases px)")
    ap.add_argument("--images", type=int, default=4, help="photographs used (of 26)")
    ap.add_argument("--strain", type=float, default=0.01, help="largest stretch (0: none)")
    ap.add_argument(
        "--strain-sizes",
        type=float,
        nargs="*",
        default=[7, 20],
        help="dot diameters of the stretch series",
    )
    ap.add_argument("--methods", nargs="+", help="only the methods whose name contains one")
    ap.add_argument(
        "--pyidi-python",
        default=str(PYIDI_PYTHON) if PYIDI_PYTHON.exists() else None,
        help="interpreter of a separate venv with pyidi",
    )
    ap.add_argument("--no-pyidi", action="store_true")
    ap.add_argument("--pyidi-images", type=int, default=1, help="photographs given to pyidi")
    args = ap.parse_args(argv)
    if args.no_pyidi:
        args.pyidi_python = None
    folder = Path(args.data) / PLATE
    photos = sorted(folder.glob("*.jpeg"))
    if not photos:
        print(f"skipped: no ../shared/data ({folder} has no photographs)")
        return 0
    # spread the chosen photos over the set (left and right cameras, several poses)
    pick = np.unique(np.linspace(0, len(photos) - 1, max(1, args.images)).round().astype(int))
    photos = [photos[i] for i in pick]
    methods = methods_table(args)
    if args.pyidi_python is None:
        print("pyidi LK: not run (no separate venv with pyidi; see --pyidi-python)")
    fulls = []
    for p in photos:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float64)
        fulls.append((img, dot_diameter(img)))
    print(
        "photographs (dot diameter, px): "
        + ", ".join(f"{p.name} ({d:.1f})" for p, (_, d) in zip(photos, fulls, strict=True))
    )
    t_all = time.perf_counter()
    k = args.phases
    warm, _ = make_series(resample(fulls[0][0], 10 * k / fulls[0][1]), k)
    wpts, warea = find_dots(warm[0])
    for name, fn in methods.items():  # compile the numba kernels outside the timings
        if name.startswith("tracker") or name == "biquadratic":
            fn(warm[:2], wpts[:4], warea[:4])
    summary = {}
    for size in args.sizes:
        kinds = [("shift", 0.0)]
        if args.strain and any(abs(size - s) < 1e-9 for s in args.strain_sizes):
            kinds.append(("stretch", args.strain))
        for kind, strain in kinds:
            scores, n_targets = run_series(methods, fulls, size, k, strain, args)
            title = f"dots {size:g} px: {kind}" + (f" to {strain:.1%} axial" if strain else "")
            print_scores(title, scores, n_targets, k)
            summary[(size, kind)] = scores
        sys.stdout.flush()
    if DEFAULT in methods and REFERENCE in methods:
        print(
            "\nsummary: the default against the goals (max |bias| <= 0.002 px, RMS <= 1.05x ref)"
        )
        print(
            f"  {'dots px':>7s} {'series':8s} {'max|bias|':>9s} {'RMS':>8s} {'ref RMS':>8s} "
            f"{'RMS/ref':>7s}  verdict"
        )
        for (size, kind), scores in summary.items():
            d, r = scores[DEFAULT], scores[REFERENCE]
            ratio = d["rms"] / r["rms"]
            ok = d["max_bias"] <= 0.002 and ratio <= 1.05
            print(
                f"  {size:7g} {kind:8s} {d['max_bias']:9.5f} {d['rms']:8.5f} {r['rms']:8.5f} "
                f"{ratio:7.3f}  {'meets' if ok else 'misses'}"
            )
    print(f"\ntotal {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
