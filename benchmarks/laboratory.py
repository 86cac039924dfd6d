"""What each departure of the typical laboratory does to the pipeline, alone and together.

The demo's project (:func:`stereotriax.demo.make_project`: the calibration sheet and
its photos, the front stereo pair photographing the specimen through the
water-filled cell at rest and in undrained loading, the log, ``calibrate.toml`` and
``test.toml`` with the nominal configuration a user types) is written for
``Laboratory.ideal()``, for ``Laboratory.typical().only(d)`` of every departure ``d``
of :data:`stereotriax.synthetic.DEPARTURES` alone, and for the typical laboratory
with all of them. Each is measured as ``stereotriax calibrate`` and ``stereotriax run``
would (:func:`stereotriax.config.calibrate_config`, :func:`stereotriax.config.run_config`;
``distortion = "k1k2p1p2"`` in ``calibrate.toml`` where the lenses distort, the model
``stereotriax calibrate`` asks for; the case ``distortion, typed none`` shows the
refusal), then scored against the synthetic truth:

* ``guard``: the stereo guard's ratio (the first frame's median ray miss over what
  the calibration allows; the run stops above 3), or "stopped";
* ``centre``: the largest camera-centre error of the calibration, mm;
* ``3D RMS``: RMS error of the specimen's dots over every frame, mm;
* ``eps_a``, ``eps_t``: largest error of the face's axial strain (regression over the
  whole height) and of its lateral strain over the frames: the element mean of
  ``eps_theta`` (from chords round the face, equal to the radial strain of a
  cylinder that stays round) against the truth's radial strain. (The elements'
  ``eps_r``, from radii about the nominal cell axis, also carries the specimen's
  sideways drift of the demo's lubricated ends: 7e-4 at 0.4 % in the ideal
  laboratory.)
* ``E_sec``: largest error of the secant stiffness from 0.2 % strain, per cent;
* ``no log``: photos the test log does not cover (flagged by the alignment).

Usage::

    python benchmarks/laboratory.py [--scale 0.25] [--cases ideal typical cell_pose ...]
        [--seed 2026] [--full-demo]

``--full-demo`` uses the demo's own size (to 2 % strain) instead of the quick one
(to 0.4 %). The quick demo at 1/4 scale takes about a minute per case on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from stereotriax import demo, io
from stereotriax.config import calibrate_config, run_config
from stereotriax.errors import StereotriaxError
from stereotriax.synthetic import DEPARTURES, Laboratory


class _GuardLog(logging.Handler):
    """Keeps the stereo guard's first-frame ratio from the pipeline's log."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.ratios = []

    def emit(self, record):
        if "first-frame miss distance" in record.msg:
            self.ratios.append(float(record.args[3]))


def cases(names):
    """The laboratories to measure, with the distortion model typed in calibrate.toml."""
    typical = Laboratory.typical()
    out = {"ideal": (Laboratory.ideal(), None)}
    for d in DEPARTURES:
        if d in typical.departures():  # the preset leaves the print's scale at 1
            out[d] = (typical.only(d), None)
    out["distortion, typed none"] = (typical.only("distortion"), "none")
    out["typical"] = (typical, None)
    if names:
        unknown = [n for n in names if n not in out]
        if unknown:
            raise SystemExit(f"unknown case(s) {unknown}; choose from {list(out)}")
        out = {n: out[n] for n in names}
    return out


def _gist(exc) -> str:
    """The error's class and the sentence that says what to do (or its start)."""
    text = " ".join(str(exc).split())
    for key in ("Fit distortion", "Likely causes"):
        if key in text:
            i = text.index(key)
            return f"{type(exc).__name__}: ... {text[i : i + 110]}"
    return f"{type(exc).__name__}: {text[:120]}"


def measure(name, lab, distortion, *, scale, seed, full):
    """One case: the project written, calibrated, run and scored (a dict)."""
    base = demo.DemoSettings() if full else demo.DemoSettings.quick()
    settings = dataclasses.replace(
        base, scale=scale, seed=seed, laboratory=lab, distortion=distortion
    )
    row = {"case": name, "typed": settings.distortion}
    with tempfile.TemporaryDirectory(prefix="stereotriax-lab-") as tmp:
        out = Path(tmp)
        t0 = time.perf_counter()
        truth = demo.make_project(out, settings=settings)
        try:
            cal = calibrate_config(out / "calibrate.toml")
        except StereotriaxError as exc:
            row["stopped"] = f"calibrate: {_gist(exc)}"
            return row
        cams = io.load_cameras(cal["cameras"])
        row["centre"] = max(
            float(np.linalg.norm(cams[n].center - truth.rig.cameras[n].center)) for n in cams
        )
        guard = _GuardLog()
        logger = logging.getLogger("stereotriax.stereo")
        logger.addHandler(guard)
        level = logger.level
        logger.setLevel(logging.INFO)
        try:
            results = run_config(out / "test.toml", progress=False)
        except StereotriaxError as exc:
            row["stopped"] = f"run: {_gist(exc)}"
            return row
        finally:
            logger.removeHandler(guard)
            logger.setLevel(level)
        row["guard"] = max(guard.ratios) if guard.ratios else float("nan")
        curve, m = demo.results_curve(results)
        row["no_log"] = int(np.isnan(curve["q"].values).sum())
        eps_true = truth.eps_a
        row["eps_a"] = float(np.nanmax(np.abs(curve["eps_a"].values - eps_true)))
        err = demo.specimen_errors(m, truth)  # 3D RMS (mm), circumferential strain error
        row["rms"], row["eps_t"] = err["points_rms_mm"], err["eps_theta_max_abs_error"]
        big = eps_true >= 2e-3
        with np.errstate(invalid="ignore", divide="ignore"):
            err = 100.0 * (curve["E_sec"].values / truth.law.secant(eps_true) - 1.0)
        row["E_sec"] = float(np.nanmax(np.abs(err[big]))) if big.any() else float("nan")
        row["seconds"] = time.perf_counter() - t0
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--cases", nargs="*", default=None, help="case names (default: all)")
    ap.add_argument("--full-demo", action="store_true", help="the demo's size, to 2 % strain")
    args = ap.parse_args()
    print(__doc__.split("\n\n")[0])
    size = "demo (to 2 %)" if args.full_demo else "quick demo (to 0.4 %)"
    print(f"scale {args.scale:g}, seed {args.seed}, {size}; nominal configuration throughout\n")
    head = (
        f"{'case':<24} {'typed':<6} {'guard':>6} {'centre':>7} {'3D RMS':>7} "
        f"{'eps_a':>8} {'eps_t':>8} {'E_sec %':>8} {'no log':>6} {'s':>5}"
    )
    print(head)
    print("-" * len(head))
    for name, (lab, distortion) in cases(args.cases).items():
        r = measure(name, lab, distortion, scale=args.scale, seed=args.seed, full=args.full_demo)
        if "stopped" in r:
            print(f"{name:<24} {r['typed']:<6} stopped ({r['stopped']})", flush=True)
            continue
        print(
            f"{name:<24} {r['typed']:<6} {r['guard']:6.2f} {r['centre']:7.4f} {r['rms']:7.4f} "
            f"{r['eps_a']:8.1e} {r['eps_t']:8.1e} {r['E_sec']:8.3f} {r['no_log']:6d} "
            f"{r['seconds']:5.0f}",
            flush=True,
        )
    print(
        "\nguard: the first frame's median ray miss over what the calibration allows "
        "(stops above 3); centre: camera-centre error, mm; 3D RMS: the specimen's dots "
        "over all frames, mm; eps_a, eps_t: largest error over the frames; E_sec: largest "
        "error from 0.2 % strain; no log: photos the log does not cover (it logs every minute "
        "and at the photos, from a minute before the first to a minute after the last)."
    )


if __name__ == "__main__":
    main()
