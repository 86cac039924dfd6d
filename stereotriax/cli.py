"""Command line: ``stereotriax demo``, ``run CONFIG.toml``, ``watch CONFIG.toml``, ``export``.

``-v``/``--verbose`` (log progress) is accepted before or after the sub-command:
``stereotriax -v run test.toml`` and ``stereotriax run test.toml -v`` are the same.
``python -m stereotriax`` is the same command.
"""

from __future__ import annotations

import argparse
import logging
import sys

from stereotriax._version import __version__
from stereotriax.errors import StereotriaxError

__all__ = ["build_parser", "main"]


def _print_demo(summary: dict) -> None:
    p = summary["precision"]
    print(
        f"stereotriax {__version__} demo: front face, stereo pair {summary['cameras']}, "
        f"through the water-filled cell, scale {summary['scale']}"
    )
    print(f"  project written to {summary['out_dir']}/ (sheet, photos, log.csv, TOML files)")
    print("  stereotriax calibrate calibrate.toml: camera centre error vs truth")
    for name, c in summary["calibration"].items():
        print(
            f"    {name}: {c['centre_error_mm']:.3f} mm (reprojection RMS {c['rms_px']:.3f} px, "
            f"{c['n_points']} targets)"
        )
    lab = summary.get("laboratory", {"name": "ideal", "departures": []})
    departs = ", ".join(lab["departures"]) or "nothing: exactly as its configuration says"
    print(f"  laboratory {lab['name']!r}, departing from the nominal one in {departs}")
    cell = summary["cell"]
    if cell["rendered_differs"]:
        print("  the rendered cell differs from the nominal one in test.toml:")
        for d in cell["rendered_differs"]:
            print(f"    {d}")
    else:
        print(f"  the rendered cell is the nominal one in test.toml ({cell['nominal']})")
    for face, fit in cell.get("refined", {}).items():
        pose = ", ".join(
            f"{k} {v['value']:+.4f}" + (" (held)" if v["held"] else f" +/- {v['stderr']:.4f}")
            for k, v in fit.items() if isinstance(v, dict)
        )  # fmt: skip
        state = "refined from the first frame" if fit["fitted"] else "NOT refined"
        print(f"  the {face} face's cell axis {state} (mm, deg): {pose}")
    print(f"  stereotriax run test.toml: {summary['targets_tracked']} targets triangulated")
    sp = summary.get("specimen")
    if sp:
        print(
            f"  3D position error of the specimen's dots vs truth (RMS): "
            f"{sp['points_rms_first_mm']:.4f} mm in the first photo, "
            f"{sp['points_rms_mm']:.4f} mm over all frames ({sp['targets_scored']} targets)"
        )
    print(
        "  axial strain error vs truth, largest over all frames: "
        f"{summary['axial_strain_max_abs_error']:.2e}"
        + (f"; circumferential {sp['eps_theta_max_abs_error']:.2e}" if sp else "")
    )
    print(
        "  precision of stationary targets (1 sd per frame), displacements relative to "
        f"{p['reference_is']}, the better of the two references:"
    )
    um = p["mm"]
    print(f"    x {um['x'] * 1e3:.2f} um   y {um['y'] * 1e3:.2f} um   z {um['z'] * 1e3:.2f} um")
    other = "drift" if p["reference"] == "relative" else "relative"
    o = p[f"{other}_mm"]
    print(
        f"    (against the {other} reference: x {o['x'] * 1e3:.2f}  y {o['y'] * 1e3:.2f}  "
        f"z {o['z'] * 1e3:.2f} um)"
    )
    print(
        "  element axial strain noise, rest frames against the first photo (1 sd, on the figure): "
        f"{summary['element_eps_a_noise'] * 100:.4f} %"
    )
    st = summary["stiffness"]
    big = st["max_abs_error_percent_from_0.2%"]
    print(
        f"  stiffness (secant, image strain, q from the log): {st['frames']} frames to "
        f"{st['max_strain_percent']:.2f} % axial strain; error vs truth: max "
        + (f"{big:.3f} %" if big is not None else "n/a")
        + " from 0.2 % strain, median "
        f"{st['median_abs_error_percent_above_0.01%']:.3f} % / max "
        f"{st['max_abs_error_percent_above_0.01%']:.3f} % above 0.01 %"
    )
    sec = summary["seconds"]
    print(
        f"  time: project {sec['project']} s, calibrate {sec['calibrate']} s, "
        f"run {sec['run']} s, total {sec['total']} s"
    )
    out = summary["out_dir"]
    print(
        f"  wrote {len(summary['files'])} files in {out}/ (listed in summary.json), among them "
        "results.nc, demo.png, summary.json"
    )


def _demo(args) -> int:
    from stereotriax.demo import DemoSettings, run_demo

    chosen = {"laboratory": args.laboratory}
    settings = DemoSettings.quick(**chosen) if args.quick else DemoSettings(**chosen)
    summary = run_demo(args.out, settings=settings)  # writes summary.json too
    _print_demo(summary)
    return 0


def _run(args) -> int:
    from stereotriax.config import report_folder, run_config

    path = run_config(
        args.config,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=not args.quiet,
        restart=args.restart,
    )
    print(f"wrote {path}")
    report = report_folder(args.config)
    if report is not None:
        print(f"wrote the report figures in {report}")
    return 0


def _watch(args) -> int:
    import signal

    from stereotriax.watch import FrameSet, Watcher

    interval = None if args.no_report_refresh else args.report_interval
    watcher = Watcher(
        args.config, poll=args.poll, timeout=args.timeout, idle=args.idle,
        restart=args.restart, report_interval=interval,
    )  # fmt: skip
    cams = ", ".join(c.name for c in watcher.cameras)
    print(
        f"stereotriax watch {args.config}: cameras {cams}, every {args.poll:g} s; results "
        f"appended to {watcher.store}; Ctrl-C stops (run it again to go on)",
        flush=True,
    )
    print(f"{'frame':>6s}  {'time':>12s}  local axial strain, q, E_sec, targets not measured")

    def stop(signum, frame):  # SIGTERM ends the watch cleanly (Ctrl-C: Watcher.events)
        watcher.stop()

    previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, stop)}
    n = 0
    try:
        for event in watcher:
            print(event.line, flush=True)
            n += isinstance(event, FrameSet)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"stopped: {watcher.n} frame set(s) in {watcher.store} ({n} measured now)")
    return 0


def _sheet(args) -> int:
    import math

    from stereotriax.sheet import CalibrationSheet

    try:
        sheet = CalibrationSheet(
            outer_radius=args.outer_radius, pitch=args.pitch, dot_diameter=args.dot_diameter,
            n_rows=args.rows, n_columns=args.columns, reference_row=args.reference_row,
            reference_column=args.reference_column, reference_height=args.reference_height,
            reference_angle=math.radians(args.reference_angle), thickness=args.thickness,
            margin=args.margin, name=args.name,
        )  # fmt: skip
    except ValueError as exc:
        print(f"stereotriax sheet: error: {exc}", file=sys.stderr)
        return 2
    files = sheet.write(args.out, stem=args.stem)
    w, h = sheet.size_mm
    print(f"{sheet.name}: {sheet.n_dots} dots, page {w:g} x {h:g} mm (print at 100 %)")
    for path in files.values():
        print(f"  wrote {path}")
    return 0


def _calibrate(args) -> int:
    from stereotriax.config import calibrate_config

    out = calibrate_config(args.config)
    for name, r in out["results"].items():
        c = r.centre
        print(
            f"{name}: RMS {r.rms_px:.3f} px over {r.n_points} targets; centre "
            f"({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm, {r.distance_from_axis:.1f} mm from the "
            "cell axis"
        )
    print(f"wrote {out['cameras']} and the report {out['report']}")
    return 0


def _export(args) -> int:
    from stereotriax.export import export_csv

    for path in export_csv(args.results, args.out):
        print(f"wrote {path}")
    return 0


def _verbose(parser) -> None:
    # SUPPRESS: a sub-parser's default must not overwrite a -v given before the command
    parser.add_argument(
        "-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log progress"
    )


def build_parser() -> argparse.ArgumentParser:
    """The ``stereotriax`` argument parser (each sub-command also takes ``-v``)."""
    parser = argparse.ArgumentParser(
        prog="stereotriax",
        description="DIC-aided stereophotogrammetry of soil specimens in the triaxial cell.",
    )
    parser.add_argument("--version", action="version", version=f"stereotriax {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the whole pipeline on a built-in synthetic test")
    demo.add_argument("--out", default="stereotriax-demo", help="output folder")
    demo.add_argument("--quick", action="store_true", help="fewer frames (for tests)")
    demo.add_argument(
        "--laboratory",
        choices=("ideal", "typical"),
        default="typical",
        help="the synthetic laboratory photographed: departing from its configuration as "
        "real ones do (typical, the default: re-seated cell, warm water, distortion, ...) "
        "or exactly as configured (ideal)",
    )
    _verbose(demo)
    demo.set_defaults(func=_demo)

    run = sub.add_parser("run", help="measure a test described by a TOML configuration")
    run.add_argument("config", help="configuration file (TOML)")
    where = run.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, help="local processes (cameras)")
    where.add_argument("--scheduler", default=None, help="dask.distributed scheduler address")
    run.add_argument("--quiet", action="store_true", help="no progress bars")
    run.add_argument(
        "--restart",
        action="store_true",
        help="clear the checkpoint folder and measure afresh (instead of resuming)",
    )
    _verbose(run)
    run.set_defaults(func=_run)

    watch = sub.add_parser(
        "watch", help="follow a running test: measure each frame set as its photos arrive"
    )
    watch.add_argument("config", help="configuration file (TOML), as for run")
    watch.add_argument("--poll", type=float, default=0.5, help="seconds between polls (0.5)")
    watch.add_argument(
        "--timeout", type=float, default=60.0,
        help="seconds a frame set waits for a camera before it is reported (60)",
    )  # fmt: skip
    watch.add_argument(
        "--idle", type=float, default=None,
        help="stop once no photo has arrived for this many seconds (default: never)",
    )  # fmt: skip
    watch.add_argument(
        "--report-interval", type=float, default=60.0,
        help="seconds between refreshes of the report figures (60)",
    )  # fmt: skip
    watch.add_argument(
        "--no-report-refresh", action="store_true",
        help="draw the report figures only when the watch ends",
    )  # fmt: skip
    watch.add_argument(
        "--restart", action="store_true",
        help="clear the checkpoint and the results store and measure afresh",
    )  # fmt: skip
    _verbose(watch)
    watch.set_defaults(func=_watch)

    sheet = sub.add_parser(
        "sheet", help="write a printable calibration sheet (PDF, SVG) and its dots (CSV)"
    )
    sheet.add_argument("--out", default="sheet", help="output folder")
    sheet.add_argument("--stem", default="sheet", help="file name stem")
    sheet.add_argument("--outer-radius", type=float, default=133.0, help="cell outer radius, mm")
    sheet.add_argument("--pitch", type=float, default=10.0, help="dot pitch, mm")
    sheet.add_argument("--dot-diameter", type=float, default=4.0, help="dot diameter, mm")
    sheet.add_argument("--rows", type=int, default=15, help="rows of dots")
    sheet.add_argument("--columns", type=int, default=27, help="columns of dots")
    sheet.add_argument("--reference-row", type=int, default=None, help="red row, from bottom")
    sheet.add_argument(
        "--reference-column", type=int, default=None, help="green column, from the left"
    )
    sheet.add_argument(
        "--reference-height", type=float, default=75.0, help="world y of the red row, mm"
    )
    sheet.add_argument(
        "--reference-angle",
        type=float,
        default=180.0,
        help="world theta of the green column, degrees (180: front face)",
    )
    sheet.add_argument("--thickness", type=float, default=0.1, help="paper thickness, mm")
    sheet.add_argument("--margin", type=float, default=10.0, help="paper round the dots, mm")
    sheet.add_argument("--name", default=None, help="name printed on the sheet")
    _verbose(sheet)
    sheet.set_defaults(func=_sheet)

    calib = sub.add_parser(
        "calibrate", help="calibrate cameras from sheet photos ([calibration] TOML)"
    )
    calib.add_argument("config", help="calibration configuration (TOML)")
    _verbose(calib)
    calib.set_defaults(func=_calibrate)

    export = sub.add_parser("export", help="write tidy CSV files of a results file")
    export.add_argument("results", help="results file written by 'stereotriax run' (.nc)")
    export.add_argument(
        "--out", default=None, help="output folder (default: <results stem>_csv beside it)"
    )
    _verbose(export)
    export.set_defaults(func=_export)

    return parser


def main(argv=None) -> int:
    """Entry point of the ``stereotriax`` command."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return args.func(args)
    except (StereotriaxError, FileNotFoundError) as exc:
        print(f"stereotriax: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
