"""The ``orv-ocp`` command. Bad input: one line naming the key, exit code 2, no traceback.
A failed run: exit code 1, with the failure written to the result file. Ctrl-C: one line,
exit code 130. Every error line starts with ``orv-ocp: ``."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

import numpy as np
from pathlib import Path
from typing import Callable, Sequence

from .errors import ProblemError, SolveError
from .threads import single_threaded

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "orv-ocp"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block; main adds "orv-ocp: "
        verb = self.prog.removeprefix(PROG).strip()
        raise ProblemError(f"{verb}: {message}" if verb else message)


def version() -> str:
    """orv-ocp's version: the installed distribution's, else the package's own."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("orv-ocp")
    except PackageNotFoundError:
        from . import __version__

        return __version__


class _Version(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{PROG} {version()}")
        parser.exit()


def _interrupted(signum, frame):
    """Ctrl-C: one line and exit 130, at once. Raising KeyboardInterrupt instead would reach
    CasADi first, which prints its warnings and returns a failed solve. Result files are
    written atomically, so none is left half-written."""
    sys.stdout.flush()
    print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


def show_attempts(stream=None) -> bool:
    """On a terminal (``stream``, stderr by default), each attempt of the solve strategy as it
    ends, one ``orv-ocp: attempt ...`` line (:data:`orv_ocp.strategy.LOG`): a long solve says
    what it is doing. Piped or redirected, nothing (the output stays the result's lines).
    Returns whether the lines are shown."""
    stream = sys.stderr if stream is None else stream
    if not (hasattr(stream, "isatty") and stream.isatty()):
        return False
    log = logging.getLogger("orv_ocp.strategy")
    if not any(h.get_name() == "orv-ocp attempts" for h in log.handlers):
        handler = logging.StreamHandler(stream)
        handler.set_name("orv-ocp attempts")
        handler.setFormatter(logging.Formatter(f"{PROG}: %(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)
    return True


def _out_dir(value: str) -> Path:
    """An output folder that exists or can be made: checked before any work is done."""
    if not value.strip():
        raise argparse.ArgumentTypeError(f"--out must name a folder (got {value!r})")
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"--out must be a folder (got {value!r}, a file)")
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise argparse.ArgumentTypeError(f"--out must be a folder that can be made (got {value!r}: "
                                         f"{str(ancestor)!r} is a file)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"--out must be a folder that can be written (got "
                                         f"{value!r}: {str(ancestor)!r} is not writable)")
    return path


def _all_attempts(stats: dict) -> str:
    """'; 4 attempts in 15.3 s' where the strategy made more than one (the line's other times
    are the returned attempt's)."""
    strategy = stats.get("strategy") or {}
    attempts = strategy.get("attempts") or []
    if len(attempts) <= 1 or "time_s" not in strategy:
        return ""
    return f"; {len(attempts)} attempts in {strategy['time_s']:.3g} s"


def _warn(lines: Sequence[str], prefix: str = "") -> None:
    """Physical-validity and sizing warnings, one line each on stderr."""
    for line in lines:
        print(f"orv-ocp: warning: {prefix}{line}", file=sys.stderr)


def _cmd_simulate(args) -> int:
    from .plots import BackgroundPlots, plot_run
    from .results import write_json
    from .simulate import integrator_plugin, simulate

    problem = _load(args.problem)
    with BackgroundPlots(not args.no_plots) as plots:    # loads matplotlib meanwhile
        try:
            run = simulate(problem)
        except SolveError as exc:
            write_json(args.out / "result.json", {
                "problem": problem.name, "system": problem.system, "units": problem.units,
                "command": "simulate", "status": str(exc), "success": False,
                "solver": {"name": integrator_plugin(problem.model()),
                           "return_status": str(exc)},
                "parameters": problem.parameters()})
            print(f"{PROG}: simulation failed: {exc}", file=sys.stderr)
            return EXIT_FAILED
        path = write_json(args.out / "result.json", run.to_json())
        if not args.no_plots:
            plots.draw(plot_run, run, args.out, problem.name)
    e = run.energy_summary()
    print(f"{problem.name}: simulated {run.t[-1]:g} s ({problem.system}, {problem.units} units) "
          f"in {run.wall_time:.3f} s; supply {e['supply']:.4g} J, throttling "
          f"{e['throttling']:.4g} J, work {e['work']:.4g} J; wrote {path}")
    _warn(run.warnings)
    return EXIT_OK


def _cmd_solve(args) -> int:
    from .plots import BackgroundPlots, plot_solution
    from .results import write_json
    from .solve import solve

    problem = _load(args.problem)
    show_attempts()
    with BackgroundPlots(not args.no_plots) as plots:    # loads matplotlib meanwhile
        sol = solve(problem)
        path = write_json(args.out / "result.json", sol.to_json())
        if not args.no_plots:
            plots.draw(plot_solution, sol, args.out, sol.plot_title)
    e = sol.energy_summary()
    st = sol.stats
    line = (f"{problem.name}: {sol.status} in {st['iterations']} iterations; IPOPT "
            f"{st['ipopt_time_s']:.2f} s of {st['total_time_s']:.2f} s solving (build "
            f"{st['build_time_s']:.2f}, guess {st['guess_time_s']:.2f}, replay "
            f"{st['verify_time_s']:.2f}); objective {sol.objective:.4g}, tracking RMSE "
            f"{sol.tracking_rmse:.3g} N, supply {e['supply']:.4g} J, throttling "
            f"{e['throttling']:.4g} J; replay deviation {sol.verification.get('max_deviation', float('nan')):.3g}"
            f"{_all_attempts(st)}; wrote {path}")
    print(line)        # (a failed solve's too: its status leads the line)
    if sol.sizing is not None:
        print(sol.sizing.line())
    _warn(sol.warnings)
    if not sol.success:
        print(f"{PROG}: solve failed: {sol.status}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _cmd_compare(args) -> int:
    from .compare import compare
    from .plots import plot_comparison
    from .problem import shipped
    from .results import write_atomic, write_json

    problem = _load(args.problem or str(shipped("problems") / "compare_default.toml"))
    show_attempts()
    result = compare(problem, semu=args.semu)
    write_json(args.out / "compare.json", result.to_json())
    write_atomic(args.out / "compare.md", result.markdown())
    write_atomic(args.out / "compare.csv", result.csv_text())
    if not args.no_plots:
        plot_comparison(result.solutions, args.out, title=problem.name)
    print(result.markdown(), end="")
    for name, sol in result.solutions.items():
        if sol.sizing is not None:
            print(f"{name} {sol.sizing.line()}")
        _warn(sol.warnings, f"{name}: ")
    print(f"wrote {args.out / 'compare.json'}, compare.md, compare.csv"
          + ("" if args.no_plots else " and plots"))
    if not result.success:
        failed = [f"{k}: {s.status}" for k, s in result.solutions.items() if not s.success]
        print(f"{PROG}: compare failed: {'; '.join(failed)}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from .plots import plot_sweep
    from .sweep import load_sweep, run_sweep

    sweep = load_sweep(args.sweep)          # every case's problem built: a bad grid stops here
    if args.scheduler and args.workers is not None:
        _warn([f"--workers {args.workers} is ignored with --scheduler: the cluster's workers run "
               f"the cases"])
    workers = args.workers or os.cpu_count() or 1
    results = run_sweep(sweep, args.out, workers=workers, scheduler=args.scheduler,
                        resume=args.resume, progress=not args.no_progress)
    rows = results.rows()
    if not args.no_plots:
        plot_sweep(rows, sweep.grid, args.out)
    failed = [r for r in rows if r["success"] != "True"]
    print(f"{len(rows)} cases in {results.path} ({len(failed)} failed)")
    if failed:
        print(f"{PROG}: sweep failed: {len(failed)} of {len(rows)} cases (first: case "
              f"{failed[0]['case']}: {failed[0]['status']}); their rows are in {results.path}",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _cmd_mpc(args) -> int:
    from .mpc.controller import run_closed_loop
    from .plots import plot_mpc
    from .results import write_json

    problem = _load(args.problem)
    try:
        run = run_closed_loop(problem, solver=args.solver)
    except SolveError as exc:      # the plant's integrator failed: a failed run, written as one
        write_json(args.out / "result.json", {
            "problem": problem.name, "system": problem.system, "units": problem.units,
            "command": "mpc", "status": str(exc), "success": False,
            "solver": {"name": args.solver or problem.mpc.solver, "return_status": str(exc)},
            "parameters": problem.parameters()})
        print(f"{PROG}: mpc failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    path = write_json(args.out / "result.json", run.to_json())
    if not args.no_plots:
        plot_mpc(run, args.out, title=f"{problem.name} ({run.solver})")
    st = run.step_times
    print(f"{problem.name}: closed loop {run.t[-1]:g} s, {len(st)} steps ({run.solver}), tracking "
          f"RMSE {run.tracking_rmse:.3g} N; step median {1e3 * np.median(st):.3g} ms, p95 "
          f"{1e3 * np.percentile(st, 95):.3g} ms, {run.qp_failures} fallbacks; wrote {path}")
    print(run.sizing.line())
    _warn(run.warnings)
    if not run.success:
        print(f"{PROG}: mpc failed: {run.status}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _cmd_codegen(args) -> int:
    from .mpc.codegen import generate
    from .mpc.controller import MPC

    problem = _load(args.problem)
    mpc = MPC(problem, solver="rti")
    x0 = mpc.initial_state()
    # the example: the first sample at which the reference moves (so the step does something)
    ts = np.arange(0.0, mpc.settings.duration, mpc.settings.rti.sample_time)
    moved = np.abs(mpc.settings.reference(ts) - mpc.settings.reference(0.0)) > 0.05 * mpc.settings.rti.force_scale
    t0 = ts[np.argmax(moved)] - mpc.settings.rti.horizon * mpc.settings.rti.sample_time / 2 if moved.any() else 0.0
    ref = np.asarray(mpc.settings.reference(max(t0, 0.0) + mpc.horizon_times), float)
    w = np.zeros(mpc.settings.rti.horizon * len(mpc.model.controls))
    paths = generate(mpc.step_function, {"x": x0, "ref": ref, "w": w}, args.out,
                     compile=not args.no_compile, model=mpc.model,
                     sample_time=mpc.settings.rti.sample_time, cflags=args.cflags)
    print(f"{problem.name}: wrote " + ", ".join(p.name for p in paths.values()) + f" in {args.out}")
    return EXIT_OK


def _workers(value: str) -> int:
    try:
        k = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be a whole number >= 1 (got {value!r})") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"--workers must be a whole number >= 1 (got {value!r})")
    return k


def _load(path: str):
    from .problem import load

    return load(path)


COMMANDS: dict[str, Callable] = {"simulate": _cmd_simulate, "solve": _cmd_solve,
                                 "compare": _cmd_compare, "sweep": _cmd_sweep, "mpc": _cmd_mpc,
                                 "codegen": _cmd_codegen}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description=(
        "Optimal control of FAM bundles driven by an orderly recruitment valve (ORV) or a "
        "multi-valve system (MVS)."))
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sim = sub.add_parser("simulate", help="integrate a problem's prescribed spool trajectory")
    sim.add_argument("problem", help="problem file (TOML)")
    sim.add_argument("--out", type=_out_dir, required=True, help="output folder")
    sim.add_argument("--no-plots", action="store_true", help="write result.json only")
    sol = sub.add_parser("solve", help="solve a problem's [ocp] optimal control task")
    sol.add_argument("problem", help="problem file (TOML)")
    sol.add_argument("--out", type=_out_dir, required=True, help="output folder")
    sol.add_argument("--no-plots", action="store_true", help="write result.json only")
    cmp_ = sub.add_parser("compare", help="solve one task for the ORV and the MVS and compare")
    cmp_.add_argument("problem", nargs="?", help="problem file (default: the built-in "
                      "problems/compare_default.toml)")
    cmp_.add_argument("--out", type=_out_dir, required=True, help="output folder")
    cmp_.add_argument("--semu", action="store_true", help="add a single equivalent motor unit")
    cmp_.add_argument("--no-plots", action="store_true", help="tables only")
    swp = sub.add_parser("sweep", help="solve a grid of cases, locally or on a Dask cluster")
    swp.add_argument("sweep", help="sweep file (TOML: base, [grid])")
    swp.add_argument("--out", type=_out_dir, required=True, help="output folder")
    swp.add_argument("--workers", type=_workers, default=None,
                     help="local worker processes (default: the cores)")
    swp.add_argument("--scheduler", help="Dask scheduler address, tcp://HOST:PORT")
    swp.add_argument("--resume", action="store_true", help="skip the cases already in results.csv")
    swp.add_argument("--no-progress", action="store_true",
                     help="no progress (a bar on a terminal, else a line per case on stderr)")
    swp.add_argument("--no-plots", action="store_true", help="results.csv only")
    mpc = sub.add_parser("mpc", help="run the [mpc] controller in closed loop against the plant")
    mpc.add_argument("problem", help="problem file (TOML) with an [mpc] table")
    mpc.add_argument("--out", type=_out_dir, required=True, help="output folder")
    mpc.add_argument("--solver", choices=("rti", "ipopt"), help="override [mpc] solver")
    mpc.add_argument("--no-plots", action="store_true", help="write result.json only")
    cg = sub.add_parser("codegen", help="generate standalone C for the MPC step")
    cg.add_argument("problem", help="problem file (TOML) with an [mpc] table")
    cg.add_argument("--out", type=_out_dir, required=True, help="output folder")
    cg.add_argument("--no-compile", action="store_true", help="do not build libmpc_step.so")
    cg.add_argument("--cflags", choices=("default", "fast"), default="default",
                    help="gcc flags for libmpc_step.so and the Makefile: default -O2; fast adds "
                         "-fno-math-errno -funsafe-math-optimizations (about a third less time)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:        # the quiet Ctrl-C is the command's; main() called from a thread keeps Python's
        previous = signal.signal(signal.SIGINT, _interrupted)
    except ValueError:
        previous = None
    single_threaded()
    try:
        args = build_parser().parse_args(argv)
        if args.command is None:
            raise ProblemError(f"a command is required: {', '.join(COMMANDS)} "
                               f"(see {PROG} --help)")
        return COMMANDS[args.command](args)
    except ProblemError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SolveError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


if __name__ == "__main__":
    sys.exit(main())
