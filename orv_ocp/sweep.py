"""Sweeps: one task over a grid of designs, locally or on a Dask cluster, resumable.

A sweep file::

    base = "problem.toml"                     # relative to the sweep file, or absolute
    [grid]
    "supply.pressure" = ["0.4 MPa", "0.6 MPa"]
    system = ["orv", "mvs"]
    units = [2, 3]

The cases are the cartesian product of the grid. Loading a sweep builds every case's problem
(nothing is solved), so a bad grid key or value is one error before the first case runs. Each
finished case is appended to ``results.csv`` at once (flushed and fsynced), so an interrupted
sweep loses at most the cases in flight, and ``resume`` skips the cases already there. A failed
case is a row with its status. Local workers are processes that end with the sweep (even when
it is killed with SIGKILL); a Dask scheduler is reached before any file is written.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
import os
import signal
import socket
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable

from .errors import ProblemError, SolveError
from .physics.energy import ENERGY_KEYS
from .threads import single_threaded

RESULT_COLUMNS = ("status", "success", "objective", "tracking_rmse",
                  *ENERGY_KEYS, "throttling", "replay_supply", "replay_throttling",
                  "metering_fraction", "solve_time_s")


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base problem table, the folder it is relative to, the grid."""

    base: dict
    base_dir: Path
    grid: dict[str, list]

    @property
    def columns(self) -> list[str]:
        keys = list(self.grid)
        return ["case", *keys, *([] if "system" in keys else ["system"]), *RESULT_COLUMNS]

    @property
    def fingerprint(self) -> str:
        """SHA-1 of the base problem's table, the grid (sorted JSON) and the contents of the CSV
        files its references read: what the case ids, which name only a case's grid values,
        leave out (an edited reference file is another sweep too)."""
        text = json.dumps({"base": self.base, "grid": self.grid, "files": self._files()},
                          sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()

    def _files(self) -> dict[str, str]:
        """{path as written: SHA-1 of its bytes} of every ``{kind = "csv", path = ...}`` a case
        reads (the base's, and those its grid values name)."""
        out = {}

        def walk(node):
            if isinstance(node, dict):
                if node.get("kind") == "csv" and isinstance(node.get("path"), str):
                    path = Path(node["path"])
                    path = path if path.is_absolute() else self.base_dir / path
                    try:
                        out[node["path"]] = hashlib.sha1(path.read_bytes()).hexdigest()
                    except OSError:
                        out[node["path"]] = "unreadable"
                for value in node.values():
                    walk(value)
            elif isinstance(node, list):
                for value in node:
                    walk(value)

        for _, params in self.cases():         # (a grid value may name a file too)
            walk(apply(self.base, params))
        return out

    def problem(self, params: dict):
        """The :class:`~orv_ocp.problem.Problem` of one case (validated, not solved)."""
        return case_problem(self.base, self.base_dir, params)

    def check(self) -> None:
        """Build every case's problem: a bad key or value anywhere in the grid is a
        :class:`ProblemError` naming the grid key and value (or the case) and the rule."""
        for _, params in self.cases():
            try:
                problem = self.problem(params)
            except ProblemError as exc:
                message = str(exc)
                if message.startswith("[grid]"):
                    raise
                raise ProblemError(f"[grid] {self._culprit(params, message)}: {message}") from None
            if problem.ocp is None:
                raise ProblemError("[ocp] is required in the base problem (missing): a sweep "
                                   "solves each case's [ocp] task")

    def _culprit(self, params: dict, message: str) -> str:
        """The one grid value that alone gives ``message`` on the base, else the whole case;
        the base itself when it gives ``message`` alone."""
        try:
            self.problem({})
        except ProblemError as exc:
            if str(exc) == message:
                return "the base problem"
        for key, value in params.items():
            try:
                self.problem({key: value})
            except ProblemError as exc:
                if str(exc) == message:
                    return f"{key} = {value!r}"
        return "case " + ", ".join(f"{k} = {v!r}" for k, v in params.items())

    def cases(self) -> list[tuple[str, dict]]:
        """(case id, {dotted key: value}) for every point of the grid, in grid order."""
        keys = list(self.grid)
        out = []
        for values in itertools.product(*(self.grid[k] for k in keys)):
            params = dict(zip(keys, values))
            out.append((case_id(params), params))
        return out


def case_problem(base: dict, base_dir: str | Path, params: dict):
    """The problem of the case ``params`` of the base table (relative paths in it resolve in
    ``base_dir``, the base file's folder)."""
    from .problem import from_dict

    return from_dict(apply(base, params), source=Path(base_dir) / "base.toml")


def case_id(params: dict) -> str:
    """A stable id from a case's parameters (the same on every machine and run)."""
    text = json.dumps(params, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file: its keys, the base problem, and every case of the grid."""
    from .problem import read_toml

    path = Path(path)
    table = read_toml(path, f"sweep file {str(path)!r}")
    unknown = sorted(set(table) - {"base", "grid"})
    if unknown:
        raise ProblemError(f"sweep file has an unknown key {unknown[0]!r} (known: base, grid)")
    base = table.get("base")
    if not isinstance(base, str):
        raise ProblemError(f"base must be the path of a problem file (got {base!r})")
    base_path = Path(base) if Path(base).is_absolute() else path.parent / base
    base_table = read_toml(base_path, f"base {base!r}")
    grid = table.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise ProblemError(f"[grid] must be a table of dotted problem keys to value lists (got {grid!r})")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ProblemError(f"[grid] {key} must be a non-empty list of values (got {values!r})")
        if any(isinstance(v, (dict, list)) for v in values):
            raise ProblemError(f"[grid] {key} values must be numbers, strings or booleans (got {values!r})")
        # (of one type: 0 and false are two values, though Python's == says they are one)
        repeated = [v for i, v in enumerate(values)
                    if any(type(u) is type(v) and u == v for u in values[:i])]
        if repeated:
            raise ProblemError(f"[grid] {key} values must differ (got {repeated[0]!r} twice)")
    # (absolute: a Dask worker resolves the base's relative paths in its own working folder)
    sweep = Sweep(base_table, base_path.parent.resolve(), grid)
    sweep.check()
    return sweep


def apply(base: dict, params: dict, where: str = "grid", of: str = "the base problem") -> dict:
    """The base problem table with ``params`` (dotted keys) set; an MVS case drops the ORV-only
    ``valve.crossflow``. ``where`` names the table of ``params`` in errors, ``of`` the base."""
    raw = copy.deepcopy(base)
    for dotted, value in params.items():
        parts = dotted.split(".")
        node = raw
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ProblemError(f"[{where}] {dotted}: {part} is not a table in {of}")
        node[parts[-1]] = value
    if raw.get("system") == "mvs" and isinstance(raw.get("valve"), dict):
        raw["valve"].pop("crossflow", None)
    return raw


def run_case(base: dict, base_dir: str, case: str, params: dict) -> dict:
    """Solve one case; never raises: a failure is a row with its status."""
    from .solve import solve

    start = time.perf_counter()
    row: dict[str, Any] = {"case": case, **params}
    try:
        problem = case_problem(base, base_dir, params)
        row["system"] = problem.system
        sol = solve(problem)
        e = sol.energy_summary()
        row.update(status=sol.status, success=sol.success, objective=sol.objective,
                   tracking_rmse=sol.tracking_rmse, **{k: e[k] for k in ENERGY_KEYS},
                   throttling=e["throttling"])
        replay = sol.replay_energy_summary() or {}
        row.update(replay_supply=replay.get("supply"), replay_throttling=replay.get("throttling"),
                   metering_fraction=sol.sizing.metering_fraction if sol.sizing else None)
    except Exception as exc:     # a case's failure is data, not the sweep's end
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        row.update(status=f"error: {reason}", success=False)
    row["solve_time_s"] = time.perf_counter() - start
    return row


#: Beside results.csv: the fingerprint of the sweep that wrote it (its base problem and grid).
SWEEP_RECORD = "sweep.json"


def _same_sweep(record: Path, sweep: Sweep) -> None:
    """Refuse to resume a results file another sweep wrote: the case ids name the grid values
    only, so a changed base problem would otherwise skip every case as done."""
    if not record.exists():
        raise ProblemError(f"{record.parent / 'results.csv'} has no {SWEEP_RECORD} beside it, so "
                           f"which sweep wrote it is unknown; choose another --out")
    try:
        written = json.loads(record.read_text()).get("fingerprint")
    except (OSError, ValueError, AttributeError):
        written = None
    if written != sweep.fingerprint:
        raise ProblemError(f"{record.parent / 'results.csv'} was written by another sweep (its base "
                           f"problem, its grid or a CSV file they read differs: fingerprint {str(written)[:12]} against "
                           f"{sweep.fingerprint[:12]}); choose another --out")


def _record(record: Path, sweep: Sweep) -> None:
    from .results import write_json
    write_json(record, {"fingerprint": sweep.fingerprint, "grid": sweep.grid})


class ResultsFile:
    """``results.csv``: one row per finished case, each flushed and fsynced as it comes.
    Opening it reads and checks an existing file, changing nothing (a row torn by a kill is
    not counted); :meth:`create`, once every check has passed, drops that torn row or writes
    the header of a new file."""

    def __init__(self, path: Path, columns: list[str], *, resume: bool):
        self.path, self.columns = path, columns
        self.done: set[str] = set()
        if path.exists():
            if not resume:
                raise ProblemError(f"{path} exists: pass --resume to continue it, or choose "
                                   "another --out")
            self._read()

    def create(self) -> None:
        """Write the header of a new file; in a resumed one, drop a row torn by a kill."""
        if self.path.exists():
            data = self.path.read_bytes()
            if data and not data.endswith(b"\n"):
                with open(self.path, "r+b") as fh:
                    fh.truncate(data.rfind(b"\n") + 1)
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w", newline="") as fh:
            csv.writer(fh).writerow(self.columns)
            fh.flush()
            os.fsync(fh.fileno())

    def _read(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):        # a row torn by a kill: not done
            data = data[:data.rfind(b"\n") + 1]
        with io.StringIO(data.decode(errors="replace"), newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header != self.columns:
                raise ProblemError(f"{self.path} holds other columns than this sweep's "
                                   f"({header}); choose another --out")
            for row in reader:
                if len(row) == len(self.columns):
                    self.done.add(row[0])

    def append(self, row: dict) -> None:
        with open(self.path, "a", newline="") as fh:
            csv.writer(fh).writerow(["" if row.get(c) is None else row.get(c) for c in self.columns])
            fh.flush()
            os.fsync(fh.fileno())
        self.done.add(row["case"])

    def rows(self) -> list[dict]:
        with open(self.path, newline="") as fh:
            return list(csv.DictReader(fh))


PR_SET_PDEATHSIG = 1        # linux/prctl.h
PARENT_CHECK_S = 0.5


def _worker_start(parent: int) -> None:
    """A local worker ends with its sweep. On Linux the kernel kills it when the sweep dies
    (prctl PR_SET_PDEATHSIG, even while a solve holds the interpreter); elsewhere a thread
    checks the parent every PARENT_CHECK_S. Ctrl-C is the sweep's to handle, not the workers'.
    It solves single-threaded (:func:`~orv_ocp.threads.single_threaded`)."""
    single_threaded()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:      # the sweep died before the line above
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent:
            os._exit(1)


@contextmanager
def _interruptible():
    """Ctrl-C as Python's KeyboardInterrupt while this process only waits for its workers (a
    caller such as the command line may have a handler of its own for solves running here):
    the pool is then shut down in order and its semaphores released."""
    try:
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:          # not the main thread: signals are not ours to set
        previous = None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


@contextmanager
def _interrupt_blocked():
    """SIGINT held back (where the platform can) while workers are started: they inherit the
    mask, so a Ctrl-C reaching a worker that is still importing prints no traceback. The sweep
    handles it, and its workers end with it."""
    masked = hasattr(signal, "pthread_sigmask")
    if masked:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        if masked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _local(jobs, workers: int) -> Iterable[dict]:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield run_case(*job)
        return
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=get_context("spawn"),
                               initializer=_worker_start, initargs=(os.getpid(),))
    try:
        with _interruptible():
            with _interrupt_blocked():
                futures = [pool.submit(run_case, *job) for job in jobs]   # workers start here
            for fut in as_completed(futures):
                yield fut.result()
            pool.shutdown()
    except BaseException:       # an error, an interrupt, or the caller stopped: no case left running
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.kill()
            proc.join(5)
        raise


def connect(address: str, timeout: float = 10.0):
    """A Dask client of the scheduler at ``address``, or a ProblemError saying why not. A TCP
    address is tried with a plain socket first, so a refused connection fails at once."""
    try:
        from distributed import Client
        from distributed.comm import parse_address, parse_host_port
    except ImportError:
        raise ProblemError("--scheduler needs dask.distributed: pip install 'orv-ocp[test]' "
                           "(or distributed)") from None
    try:
        scheme, location = parse_address(address)
        if scheme == "tcp":
            host, port = parse_host_port(location)
            socket.create_connection((host, port), timeout=timeout).close()
        client = Client(address, timeout=f"{timeout}s")
    except Exception as exc:
        text = str(exc).strip()
        reason = getattr(exc, "strerror", None) or (text.splitlines()[0] if text else type(exc).__name__)
        raise ProblemError(f"--scheduler {address!r} cannot be reached ({reason})") from None
    try:            # (a scheduler without workers would take the cases and never run them)
        client.wait_for_workers(1, timeout=WORKER_WAIT)
    except Exception:
        client.close()
        raise ProblemError(f"--scheduler {address!r} has no workers (waited {WORKER_WAIT:g} s for "
                           f"one): start dask workers on it, or run without --scheduler") from None
    return client


#: How long [s] a sweep waits for a Dask scheduler's first worker.
WORKER_WAIT = 30.0


def _worker_case(*job) -> dict:
    """:func:`run_case` on a Dask worker, single-threaded
    (:func:`~orv_ocp.threads.single_threaded`)."""
    single_threaded()
    return run_case(*job)


def _dask(jobs, client) -> Iterable[dict]:
    from distributed import as_completed as dask_completed

    futures = [client.submit(_worker_case, *job, pure=False) for job in jobs]
    try:
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        client.cancel(futures)


class _Progress:
    """A tqdm bar when stderr is a terminal; otherwise one plain line per case (no carriage
    returns in a log)."""

    def __init__(self, total: int, keys: list[str]):
        self.total, self.keys, self.count, self.failed = total, keys, 0, 0
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="case", desc="sweep", dynamic_ncols=True)

    def update(self, row: dict) -> None:
        self.count += 1
        self.failed += not row["success"]
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(failed=self.failed)
            return
        params = ", ".join(f"{k} = {row.get(k)}" for k in self.keys)
        print(f"sweep: case {self.count}/{self.total} ({params}): {row['status']} "
              f"({row['solve_time_s']:.1f} s)", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_sweep(sweep: Sweep, out: Path, *, workers: int = 1, scheduler: str | None = None,
              resume: bool = False, progress: bool = True,
              on_row: Callable[[dict], None] | None = None) -> ResultsFile:
    """Run every case not yet in ``out/results.csv``; returns the results file. ``progress``:
    a bar on a terminal, a line per case otherwise. Nothing is written before the workers (or
    the Dask scheduler) can be had."""
    results = ResultsFile(Path(out) / "results.csv", sweep.columns, resume=resume)
    written = len(results.done)
    if results.path.exists():     # (checked before anything is written: a refusal changes nothing)
        _same_sweep(Path(out) / SWEEP_RECORD, sweep)
    todo = [(sweep.base, str(sweep.base_dir), cid, params) for cid, params in sweep.cases()
            if cid not in results.done]
    client = connect(scheduler) if scheduler else None
    report = _Progress(len(todo), list(sweep.grid)) if progress else None
    try:
        results.create()
        _record(Path(out) / SWEEP_RECORD, sweep)
        stream = _dask(todo, client) if client else _local(todo, workers)
        try:
            for row in stream:
                results.append(row)
                written += 1
                if report is not None:
                    report.update(row)
                if on_row is not None:
                    on_row(row)
        except BrokenProcessPool:
            # (a worker killed from outside, out of memory or crashed in native code: which
            # case it was solving is not known, so no case gets its row)
            raise SolveError(f"a worker process ended abruptly (killed, out of memory, or a crash "
                             f"in native code): {written} of {len(sweep.cases())} cases are in "
                             f"{results.path}; --resume runs the rest") from None
        finally:
            stream.close()          # on an error or an interrupt: the workers stop now
    finally:
        if report is not None:
            report.close()
        if client is not None:
            client.close()
    return results
