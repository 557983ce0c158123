# PYTHON_ARGCOMPLETE_OK
"""``omnijax``: sweep, validate, report, simulate, schema.

    omnijax validate FILE [--set KEY=VALUE ...] [--json]
    omnijax sweep FILE [--out DIR] [--resume | --force] [--set KEY=VALUE ...] [--shard I/N]
                  [--scheduler ADDRESS | --scheduler-file FILE] [--retries N] [--quiet] [--json]
    omnijax report DIR [--table metrics|npcf|uif] [--no-figures] [--json]
    omnijax simulate [...] | --from DIR --cell ID --draw N      (omnijax.simulate)
    omnijax schema                                              (JSON Schema of sweep files)
    omnijax --version

Exit status: 0 done, 1 the command failed (an invalid sweep file, a refused folder, a failed
run), 2 the command line is wrong (usage), 130 interrupted (Ctrl-C; the parts written are
kept). Errors are one line on stderr (with ``--json``, also ``{"ok": false, ...}`` on stdout).
The XLA host device count is set to the usable CPU cores before jax is imported, so local
runs use every core. Shell completion: ``eval "$(register-python-argcomplete omnijax)"``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
CLI_NAMES = {"out": "--out", "resume": "--resume", "force": "--force"}


class UsageError(ValueError):
    """A wrong command line (exit status 2)."""


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from . import __version__

    try:
        jax_version = version("jax")
    except PackageNotFoundError:
        jax_version = "not installed"
    return f"omnijax {__version__} (jax {jax_version}, Python {sys.version.split()[0]})"


def _completer(kind):
    try:
        import argcomplete.completers as c
    except ImportError:
        return None
    return c.FilesCompleter(("yaml", "yml")) if kind == "yaml" else c.DirectoriesCompleter()


def _parser() -> argparse.ArgumentParser:
    from . import simulate

    p = argparse.ArgumentParser(prog="omnijax", description="Batch robustness studies of omniorientational drones.")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    json_opt = argparse.ArgumentParser(add_help=False)
    json_opt.add_argument("--json", action="store_true", help="print a machine-readable JSON summary on stdout")
    set_opt = argparse.ArgumentParser(add_help=False)
    set_opt.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                         help="override a sweep setting (value parsed as YAML, validated like the file), e.g. "
                              "--set sim.duration=5 --set draws=16 (repeatable)")

    v = sub.add_parser("validate", parents=[set_opt, json_opt], help="check a sweep file and show what it expands to")
    v.add_argument("file").completer = _completer("yaml")

    s = sub.add_parser("sweep", parents=[set_opt, json_opt], help="run a sweep file into a results folder")
    s.add_argument("file").completer = _completer("yaml")
    s.add_argument("--out", help="results folder, anywhere (default: the sweep's output, which must lie inside the "
                                 "working directory)").completer = _completer("dir")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue a sweep: skip the parts already written")
    g.add_argument("--force", action="store_true", help="replace the results in the folder")
    s.add_argument("--shard", metavar="I/N", help="run only the I-th (1-based) of N disjoint blocks of parts; N "
                                                 "shards fill one folder (e.g. a job array)")
    d = s.add_mutually_exclusive_group()
    d.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (e.g. tcp://host:8786)")
    d.add_argument("--scheduler-file", metavar="FILE", help="run on the Dask scheduler of this scheduler file")
    s.add_argument("--retries", type=int, default=2, help="Dask: retries of a failed part (default 2)")
    s.add_argument("--quiet", action="store_true", help="no progress bar and no table")

    r = sub.add_parser("report", parents=[json_opt], help="tables and figures of a results folder (no simulation)")
    r.add_argument("dir").completer = _completer("dir")
    r.add_argument("--table", help="metrics, npcf or uif (default: the sweep's report.table)")
    r.add_argument("--no-figures", action="store_true")

    m = sub.add_parser("simulate", help="one flight with its time series and figures, or the replay of a row")
    simulate.add_arguments(m)
    sub.add_parser("schema", help="print the JSON Schema of sweep files (for editors)")
    return p


def _sets(args) -> dict:
    from .api import parse_set
    from .sweep.schema import SweepError

    try:
        return parse_set(getattr(args, "set", []))
    except SweepError as err:
        raise UsageError(str(err)) from None


def _table_records(table) -> list:
    return json.loads(table.to_json(orient="records", double_precision=15))


def _validate(args) -> dict:
    from . import api
    from .sweep import expand
    from .sweep.run import confine
    from .sweep.schema import SweepError

    sw, source = api.normalize(args.file, _sets(args))
    cells = expand.cells(sw)
    sims = expand.check_cells(sw, source, cells)
    parts = len(cells) * -(-sw["draws"] // sw["chunk"])
    text = f"{args.file}: valid\n{expand.summary(sw, cells, sims)}"
    try:
        confine(sw["output"], source)
    except SweepError as err:
        text += f"\nnote: {err}"
    return dict(command="validate", file=args.file, cells=len(cells), draws=sw["draws"], parts=parts,
                labels=expand.label_columns(sw), sweep=sw, text=text)


def _sweep(args) -> dict:
    from . import api, report
    from .sweep import io
    from .sweep.executors import check_local_devices, make_executor
    from .sweep.run import parse_shard, run
    from .sweep.schema import SweepError

    overrides = _sets(args)
    try:
        shard = parse_shard(args.shard) if args.shard else None
    except SweepError as err:
        raise UsageError(str(err)) from None
    if args.retries < 0:
        raise UsageError(f"--retries: expected a number >= 0, got {args.retries}")
    sw, source = api.normalize(args.file, overrides)
    report.preload()  # while the parts fly
    t0 = time.monotonic()
    executor = make_executor(args.scheduler, scheduler_file=args.scheduler_file, retries=args.retries)
    stats: dict = {}
    try:
        if executor.name == "local":
            check_local_devices()
        folder = run(sw, source, out=args.out, resume=args.resume, force=args.force, executor=executor,
                     progress=not args.quiet, shard=shard, names=CLI_NAMES, stats=stats)
    finally:
        executor.close()
    wall = time.monotonic() - t0
    man = io.read_manifest(folder) or {}
    info = dict(command="sweep", file=args.file, folder=str(folder), wall_s=round(wall, 3), complete=man.get(
        "complete", False), shard=None if shard is None else f"{shard[0]}/{shard[1]}", **stats)
    text = ""
    if info["complete"]:
        table, md = report.report(folder)
        df = io.read(folder)
        info.update(rows=len(df), cells=int(df["cell_id"].nunique()), labels=man.get("labels"),
                    status={str(k): int(v) for k, v in df["status_name"].value_counts(sort=False).items()},
                    table=_table_records(table))
        text = "" if args.quiet else md
    else:
        text = (f"shard {info['shard']}: {stats.get('parts_run', 0)} parts run; {stats.get('parts_present', 0)} of "
                f"{stats.get('parts_total', 0)} parts in {folder} (the report follows when the last shard ends)")
    info["text"] = text
    t = stats.get("timing")
    built = f"; {t['programs']} programs built in {t['compile_s']:.1f} s, flown in {t['flying_s']:.1f} s" if t else ""
    info["stderr"] = f"results: {folder} ({wall:.1f} s{built})"
    return info


def _report(args) -> dict:
    from . import report

    table, md = report.report(args.dir, table=args.table, figures=not args.no_figures)
    return dict(command="report", folder=str(args.dir), table=_table_records(table), text=md)


def _simulate(args) -> dict:
    from . import simulate

    try:
        return simulate.run_args(args, _sets(args))
    except simulate.UsageError as err:
        raise UsageError(str(err)) from None


def _schema(args) -> dict:
    from .sweep import json_schema

    schema = json_schema.schema()
    return dict(command="schema", schema=schema, text=json.dumps(schema, indent=2), raw=True)


def _strict(obj):
    """JSON-able with NaN and inf as null (strict JSON), numpy scalars as numbers."""
    import math

    if isinstance(obj, dict):
        return {str(k): _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj if isinstance(obj, (int, float, str, bool, type(None))) else str(obj)


def _emit(info: dict, as_json: bool) -> None:
    stderr = info.pop("stderr", None)
    text = info.pop("text", "")
    if info.pop("raw", False):  # the schema: JSON either way
        print(text)
    elif as_json:
        print(json.dumps(_strict({"ok": True, **info}), allow_nan=False))
    elif text:
        print(text)
    if stderr:
        print(stderr, file=sys.stderr)


def _fail(message: str, code: int, as_json: bool) -> int:
    print(f"omnijax: error: {message}", file=sys.stderr)
    if as_json:
        print(json.dumps({"ok": False, "error": message, "exit": code}))
    return code


def _show_warning(message, category, filename, lineno, file=None, line=None, _plain=warnings.showwarning):
    """A sweep's warnings as one line on stderr (``omnijax: warning: ...``); others as Python shows them."""
    from .sweep.schema import SweepWarning

    if issubclass(category, SweepWarning):
        print(f"omnijax: warning: {message}", file=sys.stderr if file is None else file)
    else:
        _plain(message, category, filename, lineno, file, line)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from .sweep.executors import host_device_flags

    host_device_flags()  # before jax is imported
    warnings.filterwarnings("ignore", message="Explicitly requested dtype float64")
    warnings.showwarning = _show_warning
    parser = _parser()
    try:
        import argcomplete

        argcomplete.autocomplete(parser)
    except ImportError:
        pass
    args = parser.parse_args(argv)  # usage errors exit 2 here (argparse)
    as_json = bool(getattr(args, "json", False))
    try:
        info = {"validate": _validate, "sweep": _sweep, "report": _report, "simulate": _simulate,
                "schema": _schema}[args.command](args)
        _emit(info, as_json)
        return EXIT_OK
    except BrokenPipeError:  # output piped into head & co.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return _fail("interrupted; the parts written so far are kept (continue with --resume)", EXIT_INTERRUPTED,
                     as_json)
    except UsageError as err:
        return _fail(f"{err} (see omnijax {args.command} --help)", EXIT_USAGE, as_json)
    except (ValueError, OSError) as err:
        return _fail(str(err), EXIT_FAILURE, as_json)
    except Exception as err:  # one line, no traceback, unless asked for
        if os.environ.get("OMNIJAX_DEBUG"):
            raise
        return _fail(f"{type(err).__name__}: {err} (set OMNIJAX_DEBUG=1 for a traceback)", EXIT_FAILURE, as_json)


def entry() -> None:
    """The ``omnijax`` console script: ``main()``, its exit handlers (``atexit``) and output flushed,
    then an immediate exit. Everything a command writes is closed by then; what the interpreter's
    teardown would still do (freeing XLA's client and compiled code: ~0.4 s on the 2-core EPYC, a
    tenth of a warm ``sweeps/quick.yaml``) is left to the operating system."""
    import atexit

    try:
        code = main()
    except SystemExit as stop:  # argparse: --help, --version, a usage error (already printed)
        code = stop.code
    if not isinstance(code, int):
        if code is not None:
            print(code, file=sys.stderr)
        code = EXIT_OK if code is None else EXIT_FAILURE
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a broken pipe
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()
