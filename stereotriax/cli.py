"""Command line: ``stereotriax demo``, ``stereotriax run CONFIG.toml``, ``stereotriax export``.

``-v``/``--verbose`` (log progress) is accepted before or after the sub-command:
``stereotriax -v run test.toml`` and ``stereotriax run test.toml -v`` are the same.
``python -m stereotriax`` is the same command.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from stereotriax._version import __version__
from stereotriax.errors import StereotriaxError

__all__ = ["build_parser", "main"]


def _print_demo(summary: dict) -> None:
    p = summary["precision_relative_mm"]
    print(
        f"stereotriax {__version__} demo: front face, stereo pair {summary['cameras']}, "
        f"through the water-filled cell, scale {summary['scale']}"
    )
    print(f"  targets triangulated: {summary['targets_tracked']}")
    print("  precision, relative displacement of stationary targets (1 sd per frame):")
    print(f"    x {p['x'] * 1e3:.2f} um   y {p['y'] * 1e3:.2f} um   z {p['z'] * 1e3:.2f} um")
    for name, st in summary["stiffness"].items():
        print(
            f"  {name}: {st['frames']} frames to {st['max_strain_percent']:.3f} % axial strain;"
            f" stiffness error vs truth (above 0.01 %): median "
            f"{st['median_abs_stiffness_error_percent']:.2f} %, max "
            f"{st['max_abs_stiffness_error_percent']:.2f} %"
        )
    sec = summary["seconds"]
    print(f"  time: render {sec['render']} s, measure {sec['measure']} s, total {sec['total']} s")
    out = summary["out_dir"]
    print(f"  wrote {out}/results.nc, {out}/demo.png, {out}/summary.json and the images")


def _demo(args) -> int:
    from stereotriax.demo import DemoSettings, run_demo

    settings = DemoSettings.quick() if args.quick else DemoSettings()
    summary = run_demo(args.out, settings=settings)
    Path(args.out, "summary.json").write_text(json.dumps(summary, indent=2))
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
