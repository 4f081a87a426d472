"""The ``orv-ocp`` command. Bad input: one line naming the key, exit code 2, no traceback.
A failed run: exit code 1, with the failure written to the result file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from .errors import ProblemError, SolveError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise ProblemError(f"{self.prog}: {message}")


def _out_dir(value: str) -> Path:
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"--out must be a folder (got {value!r}, a file)")
    return path


def _cmd_simulate(args) -> int:
    from .plots import plot_run
    from .results import write_json
    from .simulate import simulate

    problem = _load(args.problem)
    try:
        run = simulate(problem)
    except SolveError as exc:
        write_json(args.out / "result.json", {
            "problem": problem.name, "system": problem.system, "units": problem.units,
            "command": "simulate", "status": str(exc), "success": False,
            "solver": {"name": "cvodes", "return_status": str(exc)},
            "parameters": problem.parameters()})
        print(f"orv-ocp: simulation failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    path = write_json(args.out / "result.json", run.to_json())
    if not args.no_plots:
        plot_run(run, args.out, title=problem.name)
    e = run.energy_summary()
    print(f"{problem.name}: simulated {run.t[-1]:g} s ({problem.system}, {problem.units} units) "
          f"in {run.wall_time:.3f} s; supply {e['supply']:.4g} J, throttling "
          f"{e['throttling']:.4g} J, work {e['work']:.4g} J; wrote {path}")
    return EXIT_OK


def _cmd_solve(args) -> int:
    from .results import write_json
    from .solve import solve

    problem = _load(args.problem)
    sol = solve(problem)
    path = write_json(args.out / "result.json", sol.to_json())
    if not args.no_plots:
        sol.plot(args.out)
    e = sol.energy_summary()
    st = sol.stats
    line = (f"{problem.name}: {sol.status} in {st['iterations']} iterations, IPOPT "
            f"{st['time_s']:.2f} s; objective {sol.objective:.4g}, tracking RMSE "
            f"{sol.tracking_rmse:.3g} N, supply {e['supply']:.4g} J, throttling "
            f"{e['throttling']:.4g} J; replay deviation {sol.verification.get('max_deviation', float('nan')):.3g}; "
            f"wrote {path}")
    if not sol.success:
        print(f"orv-ocp: solve failed: {sol.status}", file=sys.stderr)
        return EXIT_FAILED
    print(line)
    return EXIT_OK


def _load(path: str):
    from .problem import load

    return load(path)


COMMANDS: dict[str, Callable] = {"simulate": _cmd_simulate, "solve": _cmd_solve}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="orv-ocp", description=(
        "Optimal control of FAM bundles driven by an orderly recruitment valve (ORV) or a "
        "multi-valve system (MVS)."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", help="integrate a problem's prescribed spool trajectory")
    sim.add_argument("problem", help="problem file (TOML)")
    sim.add_argument("--out", type=_out_dir, required=True, help="output folder")
    sim.add_argument("--no-plots", action="store_true", help="write result.json only")
    sol = sub.add_parser("solve", help="solve a problem's [ocp] optimal control task")
    sol.add_argument("problem", help="problem file (TOML)")
    sol.add_argument("--out", type=_out_dir, required=True, help="output folder")
    sol.add_argument("--no-plots", action="store_true", help="write result.json only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except ProblemError as exc:
        print(f"orv-ocp: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("orv-ocp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
