"""The ``limb-mpc`` command line.

    limb-mpc --version
    limb-mpc list
    limb-mpc schema
    limb-mpc run NAME_OR_PATH [--out DIR] [--variant NAME]... [--set key.path=value]... [--jobs N]
                 [--progress | --no-progress]
    limb-mpc sweep SWEEP.yaml --out DIR [--scheduler local:N|tcp://HOST:PORT] [--jobs N] [--keep-runs]
    limb-mpc plot DIR
    limb-mpc animate DIR [--variant NAME] [--out FILE.gif | --html FILE.html] [--fps N]

Every command also takes ``--debug`` (a full traceback on an internal error). Exit codes: 0
success; 2 bad input, reported on one line starting ``error: `` and nothing run; 1 an internal
error (a short message; the traceback with ``--debug``); 2 also for a run folder that ``plot``
or ``animate`` cannot read (the file and what is wrong with it), a sweep whose engine cannot be
reached or whose folder is in use, and a sweep stopped because its first runs all failed alike
(the environment's fault); 3 the work is done and its folder written and complete, but its
report could not be written to standard output (a full disk, ``> /dev/full``, ``>&-``, a
device error);
128 + the signal's number when stopped by a signal: 130 for Ctrl-C (SIGINT), 143 for SIGTERM
(``kill``, ``timeout``), 129 for SIGHUP (the terminal closed). ``run`` and ``sweep`` check
``LIMB_MPC_KERNEL``, ``CC`` and ``LIMB_MPC_COMPILE_TIMEOUT`` first (exit 2 for a bad value,
naming it). A failed or stopped ``run`` (exit 1, 2 or 128 + N) leaves the previous output
folder untouched, no temporary folder and no worker process.

Standard output carries only the report (``run``'s table, ``list``, ``schema``, ``plot``'s
files): while a run or sweep simulates, file descriptor 1 points at standard error, so what the
solvers' C and Fortran libraries print (SNOPT's "XXX Singular basis") goes there, in this
process and in every worker it starts. Standard error carries only what may be lost (progress,
warnings, messages): one that is closed, full or a pipe whose reader has gone is given up on at
its first failure and changes no exit code (:func:`_optional_streams`).
"""

import argparse
import contextlib
import ctypes
import os
import sys
import traceback
from pathlib import Path

# What every command needs, and no more: a command imports the rest itself, so that `list` or
# `--version` loads no numpy or Drake, and `run` no Matplotlib until it draws.
from limb_mpc.scenarios import bundled_scenarios, bundled_sweeps
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.key_paths import parse_key_path
from limb_mpc.diagrams.stopping import exit_code, signal_name, stop_signals_raise
from limb_mpc.scenarios.yaml_io import parse_yaml_value, read_scenario_file

__all__ = ["main"]


class _UsageError(Exception):
    """Bad command-line arguments (exit 2)."""


class _ReportLost(Exception):
    """The work is done and written, but its report could not be written to stdout (exit 3)."""


@contextlib.contextmanager
def _solver_chatter_to_stderr():
    """Point file descriptor 1 at standard error for the block (see the module docstring): the
    solvers' libraries write to it directly, past Python's ``sys.stdout``. Workers started in
    the block inherit it. C's buffered output is flushed before it is pointed back."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no descriptor 1: nothing can reach it
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


def _report(text: str, written: str) -> None:
    """Print the report on stdout; raise :class:`_ReportLost` naming ``written`` if it cannot be
    (a reader gone, BrokenPipeError, is left to main)."""
    print(text)
    sys.stdout.flush()
    _check_stdout(f"{written}, but its report")


def _check_stdout(what: str) -> None:
    """Raise what became of standard output, if it failed: BrokenPipeError for a reader gone
    (left to main), else :class:`_ReportLost` saying ``what`` could not be written."""
    lost = getattr(sys.stdout, "lost", None)
    if isinstance(lost, BrokenPipeError):
        raise BrokenPipeError(*lost.args)
    if lost is not None:
        raise _ReportLost(f"{what} could not be written to standard output: "
                          f"{getattr(lost, 'strerror', None) or lost}")


def _to_devnull(fd: int) -> None:
    """Point ``fd`` at the null device, so that the solvers' libraries, processes started later
    and the interpreter's last flush find a descriptor that takes anything."""
    null = os.open(os.devnull, os.O_RDWR)
    if null != fd:
        os.dup2(null, fd)
        os.close(null)


def _fileno(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def _is_open(fd: int) -> bool:
    try:
        os.fstat(fd)
    except OSError:
        return False
    return True


@contextlib.contextmanager
def _optional_streams():
    """Standard output and error as :class:`~limb_mpc.diagrams.progress.OptionalStream`: one that
    fails (closed, full, a reader gone) is given up on once and its descriptor pointed at the
    null device, and nothing written to it raises. What became of standard output decides the
    exit code (:func:`_check_stdout`); standard error carries only what may be lost (progress,
    warnings, the messages of a failure, which the exit code says too).

    A descriptor 0, 1 or 2 closed at the start is opened on the null device first: else the
    next file opened would take its number, and the solvers' chatter would be written into it.
    """
    from limb_mpc.diagrams.progress import OptionalStream

    closed = {fd: not _is_open(fd) for fd in (0, 1, 2)}
    for fd, is_closed in closed.items():
        if is_closed:
            _to_devnull(fd)
    given = sys.stdout, sys.stderr

    def optional(stream, fd: int, name: str) -> OptionalStream:
        # Only a stream on the descriptor itself (not a caller's StringIO) takes it with it.
        on_fd = _fileno(stream) == fd
        return OptionalStream(None if closed[fd] else stream, name=name,
                              on_lost=(lambda error: _to_devnull(fd)) if on_fd else None)

    sys.stdout = optional(sys.stdout, 1, "standard output")
    sys.stderr = optional(sys.stderr, 2, "standard error")
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        sys.stdout, sys.stderr = given


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse would print the usage and exit; we report one line
        raise _UsageError(f"{self.prog}: {message}")


class _Version(argparse.Action):
    """``--version``: the installed package's version, read from its metadata only when asked
    (``importlib.metadata`` costs more than the rest of ``limb-mpc list``)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show the version and exit"):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        import limb_mpc

        print(f"limb-mpc {limb_mpc.__version__}")
        parser.exit()


def _bad_input_kinds() -> tuple[type, ...]:
    """The errors reported as bad input (exit 2). Those of modules a command may never import
    are looked up among the imported ones: an error of a module never imported was not raised."""
    kinds = [_UsageError, ScenarioError]
    for module, name in (("limb_mpc.diagrams.run_folder", "RunFolderError"),
                         ("limb_mpc.systems.codegen.kernel_build", "KernelEnvironmentError")):
        if module in sys.modules:
            kinds.append(getattr(sys.modules[module], name))
    return tuple(kinds)


def _parse_set(text: str):
    """A ``--set`` argument as the loader's :class:`~limb_mpc.scenarios.loading.SetArgument`."""
    from limb_mpc.scenarios.loading import SetArgument

    path, sep, value = text.partition("=")
    path = path.strip()
    if not sep or not path:
        raise ScenarioError(f"--set: must be key.path=value, got {text!r}")
    parse_key_path(path, where=f"--set {text}")
    return SetArgument(path, parse_yaml_value(value, where=f"--set {path}"), text=text)


def _build_parser() -> _Parser:
    common = _Parser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="print the full traceback of an internal error")
    parser = _Parser(prog="limb-mpc", parents=[common],
                     description="Simulate the thesis's MPC-steered upper limb "
                                 "(Sheth 2010, ch. 4).")
    parser.add_argument("--version", action=_Version)
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    commands.add_parser("list", parents=[common], help="the bundled scenarios and sweeps")
    commands.add_parser("schema", parents=[common],
                        help="every scenario key with its type, unit, default and allowed values")

    run = commands.add_parser("run", parents=[common], help="simulate a scenario's variants",
                              description="Validate a scenario, simulate its variants and write "
                                          "metrics.json, timeseries.npz, scenario.yaml and "
                                          "figures into DIR.")
    run.add_argument("scenario", metavar="NAME_OR_PATH",
                     help="a bundled scenario (see 'limb-mpc list') or a YAML file")
    run.add_argument("--out", metavar="DIR", type=Path,
                     help="output folder (default runs/<scenario>); replaced only on success; "
                          "a symbolic link is followed: the folder it points at is replaced "
                          "and the link kept; never a folder that holds the current one")
    run.add_argument("--variant", metavar="NAME", action="append", dest="variants",
                     help="run only this variant (repeatable; default all)")
    run.add_argument("--set", metavar="KEY.PATH=VALUE", action="append", dest="sets",
                     default=[], help="override a value in every variant, e.g. duration=0.3 or "
                                      "controller.w2=[20] (the value is YAML; repeatable)")
    run.add_argument("--force", action="store_true",
                     help="run past the work caps (controller updates, integrator steps, logged "
                          "samples, joint speed, paced wall time; see the README)")
    run.add_argument("--jobs", metavar="N", type=int,
                     help="parallel processes (default one per variant, at most one per core; "
                          "1 runs in this process)")
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="a line per running variant on standard error, with the simulated "
                          "time, the real-time factor and the time left (default: only when "
                          "standard error is a terminal)")
    run.add_argument("--no-figures", action="store_true",
                     help="write no figures (redraw them later with 'limb-mpc plot DIR')")

    sweep = commands.add_parser("sweep", parents=[common], help="run a sweep of a scenario",
                                description="Validate every point of a sweep file, run those "
                                            "not yet recorded in DIR and write results.csv.")
    sweep.add_argument("spec", metavar="SWEEP.yaml", help="a sweep file or a bundled sweep's name")
    sweep.add_argument("--out", metavar="DIR", type=Path, required=True,
                       help="the sweep folder; a rerun into it resumes")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="local:N (a Dask LocalCluster of N workers on localhost) or "
                            "tcp://HOST:PORT / tls://HOST:PORT (a running Dask cluster, which "
                            "runs this sweep's code); needs limb-mpc[cluster]")
    sweep.add_argument("--jobs", metavar="N", type=int,
                       help="local pool processes without --scheduler (default one per core; "
                            "1 runs in this process)")
    sweep.add_argument("--keep-runs", action="store_true",
                       help="keep each point's run folder under DIR/runs")
    sweep.add_argument("--force", action="store_true",
                       help="run points past the work caps; start more local:N workers than "
                            "cores")

    plot = commands.add_parser("plot", parents=[common], help="redraw a run's figures")
    plot.add_argument("run_dir", metavar="DIR", type=Path)

    animate = commands.add_parser("animate", parents=[common],
                                  help="a GIF of the arm with its force arrows")
    animate.add_argument("run_dir", metavar="DIR", type=Path)
    animate.add_argument("--variant", metavar="NAME", help="default: the first variant")
    written = animate.add_mutually_exclusive_group()
    written.add_argument("--out", metavar="FILE", type=Path,
                         help="default: DIR.animations/<variant>.gif, beside the run folder")
    written.add_argument("--html", metavar="FILE", type=Path,
                         help="write instead one self-contained HTML page: the arm in 3-D, to "
                              "turn around, with a time slider and play/pause (needs "
                              "limb-mpc[viewer])")
    animate.add_argument("--fps", type=int, default=20, help="frames per second (default 20)")
    animate.add_argument("--force", action="store_true",
                         help="draw past the cap of frames (see the README)")
    return parser


# ---------------------------------------------------------------------------------- commands
def _first_line(text) -> str:
    lines = str(text or "").strip().splitlines()
    return lines[0] if lines else ""


def _check_name_lengths(**options) -> None:
    """Refuse, before anything runs, an output path (``--out``, ``--html``) with a part longer
    than a file name can be."""
    from limb_mpc.diagrams.run_folder import check_name_lengths

    for option, path in options.items():
        if path is not None:
            check_name_lengths(path, f"--{option}")


def _list(args) -> int:
    sections = {"scenarios (limb-mpc run NAME):": bundled_scenarios(),
                "sweeps (limb-mpc sweep NAME --out DIR):": bundled_sweeps()}
    width = max(len(name) for bundled in sections.values() for name in bundled)
    for number, (heading, bundled) in enumerate(sections.items()):
        print(("\n" if number else "") + heading)
        for name, path in bundled.items():
            try:
                description = _first_line(read_scenario_file(path).get("description"))
            except ScenarioError as error:
                description = f"(unreadable: {error})"
            print(f"  {name:<{width}}  {description}")
    return 0


def _schema(args) -> int:
    from limb_mpc.scenarios.reference import schema_reference

    print(schema_reference(), end="")
    return 0


def _format_table(metrics: dict) -> str:
    """The main metrics per variant, one row each."""
    variants = metrics["variants"]
    n = max((len(entry.get("rms_angle_error") or []) for entry in variants.values()), default=0)

    def number(value, spec):
        return "-" if value is None else format(value, spec)

    header = (["variant"] + [f"rms e{j + 1} rad" for j in range(n)]
              + [f"peak|tau{j + 1}| Nm" for j in range(n)]
              + ["settle s", "fails", "solve ms", "note"])
    rows = []
    for name, entry in variants.items():
        rms = entry.get("rms_angle_error") or [None] * n
        peak = entry.get("peak_abs_torque") or [None] * n
        note = (f"diverged at {entry['diverged_at']:.3f} s" if entry.get("diverged_at") is not None
                else "")
        rows.append([name] + [number(x, ".4f") for x in rms] + [number(x, ".2f") for x in peak]
                    + [number(entry.get("settling_time"), ".2f"),
                       str(entry.get("solver_failures", "-")),
                       number(entry.get("solve_time_ms_median"), ".1f"), note])
    widths = [max(len(row[i]) for row in [header] + rows) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) if i in (0, len(header) - 1) else cell.rjust(w)
                       for i, (cell, w) in enumerate(zip(row, widths))).rstrip()
             for row in [header] + rows]
    return "\n".join(lines)


def _run(args) -> int:
    from limb_mpc.diagrams.pool import check_jobs
    from limb_mpc.diagrams.progress import RunProgress
    from limb_mpc.diagrams.runner import prepare_run, run_scenario
    from limb_mpc.systems.codegen.kernels import check_environment

    check_environment()
    _check_name_lengths(out=args.out)
    sets = [_parse_set(text) for text in args.sets]
    if args.jobs is not None:
        check_jobs(args.jobs)  # before the scenario's warnings are printed
    prepared = prepare_run(args.scenario, args.out, args.variants, sets, force=args.force)
    for warning in dict.fromkeys(w for ws in prepared.warnings.values() for w in ws):
        print(f"warning: {warning}", file=sys.stderr)
    live = sys.stderr.isatty() if args.progress is None else args.progress
    progress = RunProgress(prepared.name, {name: s.duration for name, s in prepared.variants},
                           live=live)
    try:
        with _solver_chatter_to_stderr():
            summary = run_scenario(None, jobs=args.jobs, progress=progress.finished,
                                   variant_progress=progress.running if live else None,
                                   prepared=prepared, plots=not args.no_figures)
    except KeyboardInterrupt as error:
        progress.close()
        print(f"interrupted ({signal_name(error)}): nothing written, {prepared.out} left "
              f"unchanged", file=sys.stderr)
        return exit_code(error)
    except Exception as error:
        progress.close()
        error.add_note(f"{prepared.out} left unchanged")
        raise
    progress.close()
    shown = set(w for ws in prepared.warnings.values() for w in ws)
    for warning in summary.metrics["warnings"]:  # what the results turned out to mean
        if warning not in shown:
            print(f"warning: {warning}", file=sys.stderr)
    link = f", through the link {prepared.link}, kept" if prepared.link is not None else ""
    print(f"wrote {summary.out}/ (metrics.json, timeseries.npz, scenario.yaml"
          f"{''.join(', ' + p.name for p in summary.figures)}{link})", file=sys.stderr)
    _report(_format_table(summary.metrics), f"{summary.out}/ is written and complete")
    return 0


def _sweep(args) -> int:
    from limb_mpc.diagrams.pool import check_jobs, default_jobs
    from limb_mpc.diagrams.sweep import ProgressLine, prepare_sweep, run_sweep
    from limb_mpc.diagrams.sweep_engines import check_scheduler
    from limb_mpc.systems.codegen.kernels import check_environment

    check_environment()
    _check_name_lengths(out=args.out)
    if args.jobs is not None:
        check_jobs(args.jobs)  # before the points' values are validated
    check_scheduler(args.scheduler, args.force)  # a bad address before the points' validation
    prepared = prepare_sweep(args.spec, args.out, force=args.force)
    rows = sum(len(point.variants) for point in prepared.points)
    jobs = args.jobs if args.jobs is not None else default_jobs(rows)
    try:
        with _solver_chatter_to_stderr():
            summary = run_sweep(scheduler=args.scheduler, jobs=jobs, keep_runs=args.keep_runs,
                                force=args.force, progress=ProgressLine(), prepared=prepared)
    except KeyboardInterrupt as error:
        print(f"interrupted ({signal_name(error)}): the finished points are in "
              f"{prepared.out}/results.csv; rerun the same command to resume", file=sys.stderr)
        return exit_code(error)
    redone = f" ({summary.redone} of them again, their records damaged)" if summary.redone else ""
    print(f"{len(prepared.points)} points, {summary.rows} runs: {summary.skipped} skipped "
          f"(done before), {summary.ran} ran{redone}, {summary.failed} failed or diverged, "
          f"{summary.lost} lost; wrote {summary.out}/results.csv", file=sys.stderr)
    return 0


def _plot(args) -> int:
    from limb_mpc.diagrams.plots import plot_run
    from limb_mpc.diagrams.run_folder import RunFolderError

    try:
        paths = plot_run(args.run_dir)
    except RunFolderError:
        # Not a run folder (a sweep folder holds no timeseries.npz of its own): the sweeps'
        # module, which loads Drake through the scenarios, is imported only then.
        from limb_mpc.diagrams.sweep import is_sweep_folder, plot_sweep_folder

        if not is_sweep_folder(args.run_dir):
            raise
        paths = plot_sweep_folder(args.run_dir)
    for path in paths:
        print(path)
    return 0


def _animate(args) -> int:
    from limb_mpc.diagrams.animation import animate_run
    from limb_mpc.diagrams.run_folder import load_run
    from limb_mpc.scenarios.work import CAPS, check_frames

    if args.fps < 1:
        raise ScenarioError(f"--fps: must be >= 1, got {args.fps}")
    _check_name_lengths(out=args.out, html=args.html)
    saved = load_run(args.run_dir)  # a damaged folder is named before anything is drawn
    names = list(saved.variants)
    if args.variant is not None and args.variant not in names:
        raise ScenarioError(f"{args.run_dir}: --variant: no variant named {args.variant!r} "
                            f"(the run has {', '.join(names)}), got {args.variant!r}")
    t = saved.variants[args.variant or names[0]]["t"]
    check_frames(float(t[-1] - t[0]), args.fps, str(args.run_dir),
                 caps=None if args.force else CAPS)
    if args.html is not None:
        from limb_mpc.diagrams.replay import MissingViewerError, write_replay

        try:
            print(write_replay(args.run_dir, args.html, variant=args.variant, fps=args.fps))
        except MissingViewerError as error:  # an install to make, not a failure of ours
            raise ScenarioError(f"--html: {error}") from None
        return 0
    print(animate_run(args.run_dir, variant=args.variant, out=args.out, fps=args.fps))
    return 0


_COMMANDS = {"list": _list, "schema": _schema, "run": _run, "sweep": _sweep, "plot": _plot,
             "animate": _animate}


def main(argv=None) -> int:
    """Run the command line; return the exit code (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with _optional_streams():
        return _main(argv)


def _main(argv: list) -> int:
    debug = "--debug" in argv
    try:
        with stop_signals_raise():
            args = _build_parser().parse_args(argv)
            code = _COMMANDS[args.command](args)
            # Output to a pipe is buffered: a reader already gone fails this flush.
            sys.stdout.flush()
            _check_stdout(f"{args.command} is done, but its output")
        return code
    except _ReportLost as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    except SystemExit as exit_:  # --help
        return exit_.code if isinstance(exit_.code, int) else 0
    except KeyboardInterrupt as error:
        print(f"interrupted ({signal_name(error)})", file=sys.stderr)
        return exit_code(error)
    except BrokenPipeError:
        # The reader went away (`limb-mpc list | head`): not an error of ours.
        return 0
    except Exception as error:
        if isinstance(error, _bad_input_kinds()):
            print(f"error: {' '.join(str(error).split())}", file=sys.stderr)
            return 2
        if debug:
            traceback.print_exc()
        else:
            notes = "; ".join(getattr(error, "__notes__", []))
            print(f"internal error: {type(error).__name__}: {' '.join(str(error).split())}"
                  f"{'; ' + notes if notes else ''} (rerun with --debug for the traceback)",
                  file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
