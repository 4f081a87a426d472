"""Sweeps: every case exactly once, books closing, failures kept, kill -9 and resume, Dask."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orv_ocp import sweep
from orv_ocp.errors import ProblemError
from orv_ocp.sweep import load_sweep, run_sweep

from conftest import PROBLEMS

from orv_ocp.physics.energy import ENERGY_KEYS as ENERGY


def _write_sweep(tmp_path, grid_lines):
    base = (PROBLEMS / "orv_force_tracking.toml").read_text().replace(
        "intervals = 100", "intervals = 20").replace('horizon = "2 s"', 'horizon = "1 s"')
    (tmp_path / "base.toml").write_text(base)
    path = tmp_path / "sweep.toml"
    path.write_text('base = "base.toml"\n[grid]\n' + "\n".join(grid_lines) + "\n")
    return path


def _rows(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], rows[1:]
    assert all(len(r) == len(header) for r in data)          # well formed
    return [dict(zip(header, r)) for r in data]


def _sweep_cmd(path, out, *extra):
    return [sys.executable, "-m", "orv_ocp.cli", "sweep", str(path), "--out", str(out), *extra]


# a case that fails in IPOPT (not in its problem file): two iterations are not enough
FAILING = '"ocp.solver.max_iter" = [2, 500]'


def test_every_case_once_books_close_and_failures_are_rows_marked_in_the_plot(tmp_path, monkeypatch):
    path = _write_sweep(tmp_path, [FAILING, 'system = ["orv", "mvs"]'])
    sweep = load_sweep(path)
    run_sweep(sweep, tmp_path / "out", workers=1, progress=False)
    rows = _rows(tmp_path / "out" / "results.csv")
    assert sorted(r["case"] for r in rows) == sorted(c for c, _ in sweep.cases())
    assert len(rows) == 4
    bad = [r for r in rows if r["ocp.solver.max_iter"] == "2"]
    assert len(bad) == 2 and all(r["success"] == "False" and
                                 r["status"] == "Maximum_Iterations_Exceeded" for r in bad)
    good = [r for r in rows if r["ocp.solver.max_iter"] == "500"]
    assert all(r["success"] == "True" for r in good)
    for r in good:
        e = {k: float(r[k]) for k in ENERGY}
        residual = e["supply"] - e["tank_return"] - sum(e[k] for k in ("meter_in", "exhaust", "crossflow", "backflow", "work", "compression"))
        assert abs(residual) <= 1e-6 * e["supply"]
        # the replay's books beside the NLP's (what a rig would measure)
        assert abs(float(r["replay_supply"]) - e["supply"]) < 0.03 * abs(e["supply"]) + 1e-3
        assert float(r["replay_throttling"]) > 0

    from orv_ocp import plots
    figures = []
    save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, p: (figures.append(fig), save(fig, p))[1])
    pngs = plots.plot_sweep(rows, sweep.grid, tmp_path / "out")
    assert [p.name for p in pngs] == ["sweep_ocp_solver_max_iter.png"]
    assert pngs[0].stat().st_size > 5000
    for ax in figures[0].axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for system in ("orv", "mvs"):
            colour = plots.SYSTEM_COLOURS[system]
            assert lines[system].get_color() == colour            # the compare plots' colours
            cross = lines[f"{system}: failed"]
            assert cross.get_marker() == "x" and cross.get_color() == colour
            assert list(cross.get_xdata()) == [0]                 # at max_iter = 2, the failed value
            assert np.isnan(lines[system].get_ydata()[0]) and np.isfinite(lines[system].get_ydata()[1])
        assert {"orv: failed", "mvs: failed"} <= {t.get_text() for t in ax.get_legend().get_texts()}


@pytest.mark.parametrize("grid, message", [
    (['"supply.presure" = ["0.5 MPa", "0.6 MPa"]', 'system = ["orv", "mvs"]'],
     "orv-ocp: [grid] supply.presure = '0.5 MPa': [supply] unknown key 'presure' (did you mean 'pressure'?)"),
    (['system = ["orv", "mvs"]', "units = [2, 0]"],
     "orv-ocp: [grid] units = 0: units must be at least 1 (got 0)"),
    (['system = ["orv", "mvs"]', '"ocp.objective" = ["force-tracking", "min-energi"]'],
     "orv-ocp: [grid] ocp.objective = 'min-energi': [ocp] objective must be one of"),
    (['"load.kind" = ["mass-spring", "free"]'],
     "orv-ocp: [grid] load.kind = 'free': [load] damping does not apply here"),
    (['system = ["orv", "orv"]'], "orv-ocp: [grid] system values must differ (got 'orv' twice)"),
    (['"ocp.solver.bogus" = [1, 2]'],
     "orv-ocp: [grid] ocp.solver.bogus = 1: [ocp.solver] bogus = 1 is refused by IPOPT"),
])
def test_a_bad_grid_is_one_line_exit_2_before_any_case(tmp_path, grid, message):
    path = _write_sweep(tmp_path, grid)
    start = time.perf_counter()
    proc = subprocess.run(_sweep_cmd(path, tmp_path / "out"), capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(message) and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "out").exists()           # nothing written, no case run
    assert time.perf_counter() - start < 15


def test_failed_cases_exit_1_rows_kept_and_a_line_per_case_off_a_terminal(tmp_path):
    path = _write_sweep(tmp_path, [FAILING])
    proc = subprocess.run(_sweep_cmd(path, tmp_path / "out", "--workers", "1", "--no-plots"),
                          capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr
    rows = _rows(tmp_path / "out" / "results.csv")
    assert sorted(r["success"] for r in rows) == ["False", "True"]
    assert "\r" not in proc.stderr                   # stderr is a pipe: no progress bar
    lines = proc.stderr.splitlines()
    progress = [ln for ln in lines if ln.startswith("sweep: case ")]
    assert [ln.split()[2] for ln in progress] == ["1/2", "2/2"]
    assert any("ocp.solver.max_iter = 2): Maximum_Iterations_Exceeded" in ln for ln in progress)
    errors = [ln for ln in lines if not ln.startswith("sweep: case ")]
    assert len(errors) == 1 and errors[0].startswith("orv-ocp: sweep failed: 1 of 2 cases")
    assert "2 cases in" in proc.stdout and "(1 failed)" in proc.stdout


def test_unreachable_scheduler_writes_nothing(tmp_path):
    pytest.importorskip("distributed")
    import socket
    with socket.socket() as sock:                    # a port with nobody listening
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    path = _write_sweep(tmp_path, ['system = ["orv"]'])
    out = tmp_path / "out"
    proc = subprocess.run(_sweep_cmd(path, out, "--scheduler", f"tcp://127.0.0.1:{port}"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith(f"orv-ocp: --scheduler 'tcp://127.0.0.1:{port}' cannot be reached")
    assert not out.exists()


def _cmdline(pid) -> bytes:
    try:
        return open(f"/proc/{pid}/cmdline", "rb").read()
    except OSError:
        return b""


def _children(pid):
    """Processes whose parent is ``pid`` (from /proc)."""
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat[stat.rindex(")") + 2:].split()[1]) == pid:
                kids.append(int(entry))
    return kids


def _running(pid):
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"           # a zombie has ended


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_kill_9_of_a_sweep_ends_its_workers(tmp_path):
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.5 MPa", "0.55 MPa", "0.6 MPa"]',
                                   'system = ["orv", "mvs"]'])
    proc = subprocess.Popen(_sweep_cmd(path, tmp_path / "out", "--workers", "2", "--no-plots"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(_children(proc.pid)) < 2 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)                                  # the workers are solving
    workers = _children(proc.pid)
    assert len(workers) >= 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 5
    while any(_running(w) for w in workers) and time.time() < deadline:
        time.sleep(0.05)
    left = [w for w in workers if _running(w)]
    for w in left:                                   # do not leave them to the next test
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their sweep"


def test_a_killed_worker_is_one_line_exit_1_and_resume_finishes(tmp_path):
    # a worker killed from outside (out of memory, say) broke the pool: a raw BrokenProcessPool
    # traceback
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.5 MPa", "0.55 MPa", "0.6 MPa"]',
                                   'system = ["orv", "mvs"]'])
    proc = subprocess.Popen(_sweep_cmd(path, tmp_path / "out", "--workers", "2", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def workers():          # (not the resource tracker: the pool's spawned processes)
        return [c for c in _children(proc.pid) if b"spawn_main" in _cmdline(c)]

    deadline = time.time() + 60
    while not workers() and time.time() < deadline:
        time.sleep(0.02)
    os.kill(workers()[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("orv-ocp: a worker process ended abruptly") and "--resume runs the rest" in line
    done = subprocess.run(_sweep_cmd(path, tmp_path / "out", "--resume", "--no-plots"),
                          capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr
    rows = _rows(tmp_path / "out" / "results.csv")
    assert len(rows) == 6 and len({r["case"] for r in rows}) == 6


def test_kill_9_then_resume_gives_every_case_exactly_once(tmp_path):
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.5 MPa", "0.55 MPa", "0.6 MPa"]',
                                   'system = ["orv", "mvs"]'])
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "orv_ocp.cli", "sweep", str(path), "--out", str(out),
           "--workers", "1", "--no-plots", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results.csv"
    deadline = time.time() + 120
    while time.time() < deadline:
        if results.exists() and len(results.read_text().splitlines()) >= 3:   # 2 cases done
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(_rows(results))
    assert 2 <= done_before < 6
    again = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-1000:]
    rows = _rows(results)
    ids = [r["case"] for r in rows]
    assert len(ids) == 6 and len(set(ids)) == 6
    # a second resume has nothing left to do
    third = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert third.returncode == 0 and len(_rows(results)) == 6


def test_torn_last_row_is_dropped_on_resume(tmp_path):
    path = _write_sweep(tmp_path, ['system = ["orv", "mvs"]'])
    sweep = load_sweep(path)
    run_sweep(sweep, tmp_path / "out", workers=1, progress=False)
    results = tmp_path / "out" / "results.csv"
    lines = results.read_text().splitlines(keepends=True)
    results.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])   # torn write
    run_sweep(sweep, tmp_path / "out", workers=1, progress=False, resume=True)
    assert sorted(r["case"] for r in _rows(results)) == sorted(c for c, _ in sweep.cases())


def test_resume_refuses_results_another_sweep_wrote(tmp_path):
    # the case ids name the grid values only: after an edit of the base problem, --resume would
    # have skipped every case as done and kept the old rows
    path = _write_sweep(tmp_path, ['system = ["orv"]'])
    out = tmp_path / "out"
    run_sweep(load_sweep(path), out, workers=1, progress=False)
    before = (out / "results.csv").read_text()
    run_sweep(load_sweep(path), out, workers=1, progress=False, resume=True)    # the same: fine
    assert (out / "results.csv").read_text() == before
    base = tmp_path / "base.toml"
    base.write_text(base.read_text().replace('amplitude = "100 N"', 'amplitude = "50 N"'))
    assert 'amplitude = "50 N"' in base.read_text()
    with pytest.raises(ProblemError, match=r"results.csv was written by another sweep \(its base "
                                            r"problem, its grid or a CSV file they read differs"):
        run_sweep(load_sweep(path), out, workers=1, progress=False, resume=True)
    assert (out / "results.csv").read_text() == before


def test_existing_results_need_resume_and_bad_files_exit_2(tmp_path):
    path = _write_sweep(tmp_path, ['system = ["orv"]'])
    cmd = [sys.executable, "-m", "orv_ocp.cli", "sweep", str(path), "--out", str(tmp_path / "o"),
           "--workers", "1", "--no-plots", "--no-progress"]
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 2 and "pass --resume" in proc.stderr and proc.stderr.count("\n") == 1
    (tmp_path / "bad.toml").write_text('base = "nope.toml"\n[grid]\nunits = [2]\n')
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "sweep", str(tmp_path / "bad.toml"),
                           "--out", str(tmp_path / "o2")], capture_output=True, text=True)
    assert proc.returncode == 2 and "base 'nope.toml' cannot be read" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "orv_ocp.cli", "sweep", str(path), "--out",
                           str(tmp_path / "o3"), "--workers", "0"], capture_output=True, text=True)
    assert proc.returncode == 2 and "--workers must be a whole number >= 1" in proc.stderr


def test_dask_and_local_runs_agree(tmp_path):
    distributed = pytest.importorskip("distributed")
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.55 MPa", "0.6 MPa"]', 'system = ["orv"]'])
    sweep = load_sweep(path)
    run_sweep(sweep, tmp_path / "local", workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        run_sweep(sweep, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    local = {r["case"]: r for r in _rows(tmp_path / "local" / "results.csv")}
    dask = {r["case"]: r for r in _rows(tmp_path / "dask" / "results.csv")}
    assert set(local) == set(dask) and len(local) == 2
    for case, row in local.items():
        for key in ("status", "objective", "tracking_rmse", *ENERGY):
            assert dask[case][key] == row[key], (case, key)


def test_a_scheduler_without_workers_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    # a LocalCluster of no workers took the cases and the sweep hung, saying nothing
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(sweep, "WORKER_WAIT", 1.0)
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.55 MPa", "0.6 MPa"]'])
    with distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with pytest.raises(ProblemError, match=r"--scheduler '.*' has no workers \(waited 1 s"):
            run_sweep(load_sweep(path), tmp_path / "out", scheduler=cluster.scheduler_address,
                      progress=False)
    assert not (tmp_path / "out" / "results.csv").exists()


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_ctrl_c_of_a_sweep_is_one_line_exit_130_and_ends_its_workers(tmp_path):
    path = _write_sweep(tmp_path, ['"supply.pressure" = ["0.5 MPa", "0.55 MPa", "0.6 MPa"]',
                                   'system = ["orv", "mvs"]'])
    proc = subprocess.Popen(_sweep_cmd(path, tmp_path / "out", "--workers", "2", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)      # Ctrl-C reaches the group, as from a terminal
    deadline = time.time() + 60
    while len(_children(proc.pid)) < 2 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    workers = _children(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr
    lines = [ln for ln in stderr.splitlines() if not ln.startswith("sweep: case ")]
    assert lines == ["orv-ocp: interrupted"], stderr      # no traceback from a worker, no warning
    deadline = time.time() + 5
    while any(_running(w) for w in workers) and time.time() < deadline:
        time.sleep(0.05)
    left = [w for w in workers if _running(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left
    rows = _rows(tmp_path / "out" / "results.csv")        # what finished is kept, each row whole
    assert len(rows) < 6


def test_a_local_worker_solves_single_threaded_unless_told_otherwise(omp_threads):
    # MUMPS's OpenMP threads only spin against the other workers: each worker caps them at one
    # before IPOPT's library loads, and a user's own setting stands
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(1, mp_context=get_context("spawn"), initializer=sweep._worker_start,
                             initargs=(os.getpid(),)) as pool:
        assert pool.submit(os.getenv, "OMP_NUM_THREADS").result() == (omp_threads or "1")
    assert os.getenv("OMP_NUM_THREADS") == omp_threads     # the sweep's own process is untouched


def test_a_base_without_ocp_is_refused_before_any_case(tmp_path):
    base = tmp_path / "base.toml"
    text = (PROBLEMS / "orv_force_tracking.toml").read_text()
    base.write_text(text[:text.index("[ocp]")])
    path = tmp_path / "sweep.toml"
    path.write_text('base = "base.toml"\n[grid]\nsystem = ["orv", "mvs"]\n')
    proc = subprocess.run(_sweep_cmd(path, tmp_path / "out"), capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith("orv-ocp: [ocp] is required in the base problem (missing)")
    assert not (tmp_path / "out").exists()


def test_sweep_plots_order_the_values_by_size():
    from orv_ocp.plots import _ordered
    assert _ordered(["6 bar", "0.5 MPa", "550 kPa"]) == ["0.5 MPa", "550 kPa", "6 bar"]
    assert _ordered([1e-4, 1e-6, 1e-5]) == [1e-6, 1e-5, 1e-4] and _ordered(["orv", "mvs"]) == ["orv", "mvs"]


def _csv_sweep(tmp_path, grid_lines):
    """A sweep whose base reads its reference from ref.csv (100 to 150 N over 2 s)."""
    (tmp_path / "ref.csv").write_text("t,force\n0,100\n2,150\n")
    path = _write_sweep(tmp_path, grid_lines)
    base = tmp_path / "base.toml"
    text = base.read_text()
    start = text.index("reference = ")
    base.write_text(text[:start] + 'reference = { kind = "csv", path = "ref.csv" }\n'
                    + text[text.index("\n", start) + 1:])
    return path


def test_an_edited_csv_reference_is_another_sweep(tmp_path):
    path = _csv_sweep(tmp_path, ['system = ["orv"]'])
    before = load_sweep(path).fingerprint
    assert load_sweep(path).fingerprint == before
    (tmp_path / "ref.csv").write_text("t,force\n0,100\n2,160\n")
    assert load_sweep(path).fingerprint != before


def test_a_refused_resume_changes_nothing_and_results_of_unknown_origin_are_refused(tmp_path):
    path = _write_sweep(tmp_path, ['system = ["orv"]'])
    out = tmp_path / "out"
    run_sweep(load_sweep(path), out, workers=1, progress=False)
    results = out / "results.csv"
    with open(results, "a") as fh:
        fh.write("0123456789ab,or")                 # a row torn by a kill
    torn = results.read_bytes()
    # refused (another grid): the torn row stays, nothing is written
    (tmp_path / "other").mkdir()
    other = _write_sweep(tmp_path / "other", ['system = ["orv", "mvs"]'])
    with pytest.raises(ProblemError, match="written by another sweep"):
        run_sweep(load_sweep(other), out, workers=1, progress=False, resume=True)
    assert results.read_bytes() == torn
    # without sweep.json nobody can say which sweep wrote the rows
    (out / "sweep.json").unlink()
    with pytest.raises(ProblemError, match=r"has no sweep.json beside it, so which sweep wrote it "
                                           r"is unknown"):
        run_sweep(load_sweep(path), out, workers=1, progress=False, resume=True)
    assert results.read_bytes() == torn


def test_the_base_folder_is_absolute_and_grid_named_files_are_fingerprinted(tmp_path, monkeypatch):
    (tmp_path / "ref2.csv").write_text("t,force\n0,100\n2,140\n")
    path = _csv_sweep(tmp_path, ['"ocp.reference.path" = ["ref.csv", "ref2.csv"]'])
    monkeypatch.chdir(tmp_path.parent)
    sweep = load_sweep(Path(tmp_path.name) / "sweep.toml")     # a relative path
    assert sweep.base_dir.is_absolute()         # (a Dask worker resolves it in its own folder)
    before = sweep.fingerprint
    (tmp_path / "ref2.csv").write_text("t,force\n0,100\n2,160\n")   # named by a grid value
    assert load_sweep(path).fingerprint != before
