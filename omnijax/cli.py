"""``omnijax``: sweep, validate, report, simulate.

    omnijax validate FILE
    omnijax sweep FILE [--out DIR] [--resume | --force] [--scheduler ADDRESS] [--quiet]
    omnijax report DIR [--table metrics|npcf|uif] [--no-figures]
    omnijax simulate ...              (omnijax.simulate.main)

Errors print one line on stderr and exit with status 2. The XLA host device count is set
to the number of CPU cores before jax is imported, so local runs use every core.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

EXIT_ERROR = 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnijax", description="Batch robustness studies of omniorientational drones.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    v = sub.add_parser("validate", help="check a sweep file and show what it expands to")
    v.add_argument("file")
    s = sub.add_parser("sweep", help="run a sweep file into a results folder")
    s.add_argument("file")
    s.add_argument("--out", help="results folder (default: the sweep's output, results/NAME)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue a sweep: skip the parts already written")
    g.add_argument("--force", action="store_true", help="replace the results in the folder")
    s.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (e.g. tcp://host:8786)")
    s.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    r = sub.add_parser("report", help="tables and figures of a results folder (no simulation)")
    r.add_argument("dir")
    r.add_argument("--table", help="metrics, npcf or uif (default: the sweep's report.table)")
    r.add_argument("--no-figures", action="store_true")
    sub.add_parser("simulate", help="one run with plots (omnijax.simulate)", add_help=False)
    return p


def _validate(args) -> int:
    from . import sweep

    sw = sweep.load(args.file)
    cells = sweep.cells(sw)
    sims = sweep.check_cells(sw, args.file, cells)
    print(f"{args.file}: valid")
    print(sweep.summary(sw, cells, sims))
    return 0


def _sweep(args) -> int:
    from . import report, sweep

    sw = sweep.load(args.file)
    executor = sweep.executors.make_executor(args.scheduler)
    t0 = time.monotonic()
    try:
        folder = sweep.run(sw, args.file, out=args.out, resume=args.resume, force=args.force, executor=executor,
                           progress=not args.quiet)
    finally:
        executor.close()
    wall = time.monotonic() - t0
    _, md = report.report(folder)
    if not args.quiet:
        print(md)
    print(f"results: {folder} ({wall:.1f} s)", file=sys.stderr)
    return 0


def _report(args) -> int:
    from . import report

    _, md = report.report(args.dir, table=args.table, figures=not args.no_figures)
    print(md)
    return 0


def _simulate(argv) -> int:
    try:
        from . import simulate
    except ImportError as err:
        raise ValueError(f"omnijax simulate is not available: {err}") from None
    return simulate.main(argv) or 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from .sweep.executors import host_device_flags

    host_device_flags()  # before jax is imported
    warnings.filterwarnings("ignore", message="Explicitly requested dtype float64")
    try:
        if argv and argv[0] == "simulate":
            return _simulate(argv[1:])
        args = _parser().parse_args(argv)
        return {"validate": _validate, "sweep": _sweep, "report": _report}[args.command](args)
    except BrokenPipeError:  # output piped into head & co.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print("omnijax: interrupted; the parts written so far are kept (continue with --resume)", file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:
        print(f"omnijax: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except Exception as err:  # one line, no traceback, unless asked for
        if os.environ.get("OMNIJAX_DEBUG"):
            raise
        print(f"omnijax: error: {type(err).__name__}: {err} (set OMNIJAX_DEBUG=1 for a traceback)", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
