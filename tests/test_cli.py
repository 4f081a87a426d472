"""The orv-ocp command as a process: outputs, exit codes, one-line errors."""

import json
import os
import signal
import re
import subprocess
import sys
import time

import pytest
from pathlib import Path

from conftest import PROBLEMS


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orv_ocp.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env={**os.environ, "MPLBACKEND": "Agg"})


def test_simulate_writes_result_and_plots(tmp_path):
    out = tmp_path / "fig2"
    proc = run("simulate", str(PROBLEMS / "figure2.toml"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "result.json").read_text())
    for key in ("problem", "system", "units", "command", "status", "success", "t", "spool",
                "pressure", "contraction", "force", "unit_force", "energy", "solver", "parameters"):
        assert key in doc, key
    assert doc["success"] is True and doc["command"] == "simulate" and doc["force"] is None
    assert len(doc["pressure"]) == 2 and len(doc["pressure"][0]) == len(doc["t"])
    assert set(doc["energy"]) == {"supply", "meter_in", "exhaust", "crossflow", "backflow", "work",
                                  "compression", "tank_return"}
    for png in ("pressure.png", "spool.png", "strain.png", "energy.png"):
        assert (out / png).stat().st_size > 5000
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no temporary left


@pytest.mark.parametrize("text, key", [
    ('system = "orv"\nunits = 2\n[supply]\npressure = "0.6 MPa"\n[fam]\nbraid_angle = "60 deg"\n', "[fam] braid_angle"),
    ('system = "orv"\nunits = 2\n[supply]\npressure = "0.6 MPa"\n[simulate]\nduration = "-1 s"\nspool_rate = 0.001\n', "[simulate] duration"),
    ('system = "orv"\nunits = 2\n[supply\n', "not valid TOML"),
])
def test_bad_file_is_one_line_exit_2(tmp_path, text, key):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = run("simulate", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and key in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o" / "result.json").exists()


def test_bad_arguments_exit_2(tmp_path):
    for args in (["simulate"], ["frobnicate"], ["simulate", "missing.toml", "--out", str(tmp_path)]):
        proc = run(*args)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, (args, proc.stderr)


def test_result_json_is_replaced_atomically(tmp_path):
    from orv_ocp.results import write_json
    target = tmp_path / "result.json"
    write_json(target, {"a": 1})
    with pytest.raises(TypeError):
        write_json(target, {"a": object()})       # fails half way through json.dump
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_bad_valve_input_is_one_line_exit_2_nothing_written(tmp_path):
    src = (PROBLEMS / "figure2_chamber.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace('spool = "ideal"', 'spool = "ideal"\ncrossflow = true'))
    out = tmp_path / "out"
    proc = run("simulate", str(bad), "--out", str(out))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert '[valve] crossflow is not a key of model = "chamber"' in proc.stderr
    assert 'model = "seed"' in proc.stderr and "Traceback" not in proc.stderr
    assert not (out / "result.json").exists()


def test_simulate_figure2_chamber_writes_node_pressure_and_backflow(tmp_path):
    out = tmp_path / "fig2c"
    proc = run("simulate", str(PROBLEMS / "figure2_chamber.toml"), "--out", str(out), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "result.json").read_text())
    assert len(doc["node_pressure"]) == 1 and len(doc["node_pressure"][0]) == len(doc["t"])
    e = doc["energy"]
    assert "backflow" in e and e["crossflow"] > 0
    assert abs(doc["energy_summary"]["balance_residual"]) <= 1e-9 * e["supply"]
    assert doc["parameters"]["valve"]["model"] == "chamber"


# -- the newcomer's first minutes: --version, one prefix, a quiet Ctrl-C ------------------------

def test_version_names_the_installed_distribution(monkeypatch):
    from importlib import metadata

    import orv_ocp
    from orv_ocp.cli import version
    proc = run("--version")
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout == f"orv-ocp {metadata.version('orv-ocp')}\n"

    def missing(name):
        raise metadata.PackageNotFoundError(name)
    monkeypatch.setattr(metadata, "version", missing)   # a source checkout, not installed
    assert version() == orv_ocp.__version__


@pytest.mark.parametrize("args", [[], ["frobnicate"], ["simulate"], ["sweep", "x.toml"],
                                  ["simulate", "missing.toml", "--out", "o"],
                                  ["solve", str(PROBLEMS / "figure2.toml"), "--out", "o"]])
def test_every_error_line_has_one_prefix(tmp_path, args):
    proc = run(*args, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("orv-ocp: "), proc.stderr
    assert lines[0].count("orv-ocp:") == 1 and "error:" not in lines[0], lines[0]
    if not args:
        assert lines[0] == ("orv-ocp: a command is required: simulate, solve, compare, sweep, "
                            "mpc, codegen (see orv-ocp --help)")


def test_unknown_key_is_named_with_its_closest_known_one(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text((PROBLEMS / "figure2.toml").read_text().replace("pressure =", "pressur =", 1))
    proc = run("simulate", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr == "orv-ocp: [supply] unknown key 'pressur' (did you mean 'pressure'?)\n"


def test_bad_ocp_table_stops_simulate_too(tmp_path):
    path = tmp_path / "bogus.toml"
    path.write_text((PROBLEMS / "orv_force_tracking.toml").read_text().replace(
        'objective = "force-tracking"', 'objective = "bogus"')
        + '\n[simulate]\nduration = "0.1 s"\nspool_rate = 0.001\n')
    proc = run("simulate", str(path), "--out", str(tmp_path / "o"), "--no-plots")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("orv-ocp: [ocp] objective must be one of 'force-tracking', "
                                  "'min-energy' (got 'bogus')")
    assert not (tmp_path / "o").exists()


def test_ctrl_c_during_a_solve_is_one_line_exit_130(tmp_path):
    # a solve that does not end by itself (CasADi's virtual machine, a tolerance IPOPT cannot
    # reach, no acceptable stop); Ctrl-C reaches the whole process group, as from a terminal
    path = tmp_path / "long.toml"
    path.write_text((PROBLEMS / "orv_force_tracking.toml").read_text().replace(
        "intervals = 100", "intervals = 400\ncompile = false")
        + "\n[ocp.solver]\ntol = 1e-30\nacceptable_iter = 0\nmax_iter = 100000\n"
        # IPOPT also stops "acceptable" where it fails at an acceptable point: rule that out
        + "acceptable_tol = 1e-30\nacceptable_constr_viol_tol = 1e-30\n"
        + "acceptable_dual_inf_tol = 1e-30\nacceptable_compl_inf_tol = 1e-30\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "orv_ocp.cli", "solve", str(path), "--out",
                             str(out), "--no-plots"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "MPLBACKEND": "Agg"})
    time.sleep(4.0)
    assert proc.poll() is None, proc.communicate()
    sent = time.perf_counter()
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert time.perf_counter() - sent < 3.0
    assert proc.returncode == 130
    assert stderr == "orv-ocp: interrupted\n" and stdout == ""     # no CasADi warning, no traceback
    assert not (out / "result.json").exists()


def test_every_command_solves_single_threaded_unless_told_otherwise(omp_threads):
    # one OpenMP thread, set before IPOPT's library loads: a sweep's worker and orv-ocp solve
    # of the same problem then round alike; a user's own setting stands
    from orv_ocp.cli import main

    assert main([]) == 2                 # (no command: a usage error, after the cap)
    assert os.environ["OMP_NUM_THREADS"] == (omp_threads or "1")


def _edited(tmp_path, old: str, new: str, name: str = "edited.toml") -> Path:
    text = (PROBLEMS / "orv_force_tracking.toml").read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old, new, message", [
    ('pressure = "0.6 MPa"', 'pressure = "6,0 bar"', "[supply] pressure must be a pressure like "),
    ('intervals = 100', 'intervals = 2\ngrid = [0.0, nan, 2.0]', "times must be finite"),
    ('horizon = "2 s"', 'horizon = "2 s"\nsolver = { max_iter = "abc" }',
     "[ocp.solver] max_iter = 'abc' is refused by IPOPT (a value of the wrong type for max_iter)"),
    ('horizon = "2 s"', 'horizon = "2 s"\nsolver = { mu_strategy = "foo" }',
     '"foo" is not a valid setting for Option: mu_strategy'),
    ('horizon = "2 s"', 'horizon = "2 s"\nsolver = { linear_solver = "ma27" }',
     "not available in this IPOPT build"),
    ('horizon = "2 s"', 'horizon = "2 s"\nsolver = { bogus = 1 }', "IPOPT has no option 'bogus'"),
])
def test_bad_values_found_by_new_users_are_one_line_exit_2(tmp_path, old, new, message):
    proc = run("solve", str(_edited(tmp_path, old, new)), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()


def test_a_file_that_is_not_utf8_is_one_line_exit_2(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b"# caf\xe9\n" + (PROBLEMS / "orv_force_tracking.toml").read_bytes())
    proc = run("solve", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "must be UTF-8 text (byte 0xe9 at offset 5 is not)" in proc.stderr


@pytest.mark.parametrize("make, message", [
    (lambda d: "", "--out must name a folder (got '')"),
    (lambda d: (d / "afile").write_text("x") and str(d / "afile" / "sub"), "is a file)"),
])
def test_an_out_folder_that_cannot_be_made_is_refused_before_the_work(tmp_path, make, message):
    proc = run("solve", str(PROBLEMS / "orv_force_tracking.toml"), "--out", make(tmp_path))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and message in proc.stderr


@pytest.mark.parametrize("rows, message", [
    ("t,force\n0,100  # start\n1,150\n", None),                 # a comment after a row
    ("t,force,extra\n0,100,1\n1,150,2\n", "line 2 must be 't, force' numbers"),
    ("0,100\n1,150\n1,160\n", "line 3 must have a time after the row before's 1 s"),
])
def test_csv_references_take_comments_and_name_the_bad_line(tmp_path, rows, message):
    from orv_ocp.errors import ProblemError
    from orv_ocp.reference import _read_csv
    (tmp_path / "ref.csv").write_text(rows)
    if message is None:
        assert _read_csv("ref.csv", tmp_path, "ocp").force == (100.0, 150.0)
    else:
        with pytest.raises(ProblemError, match=re.escape(message)):
            _read_csv("ref.csv", tmp_path, "ocp")


def test_attempts_are_shown_on_a_terminal_only():
    import io
    import logging

    from orv_ocp.cli import show_attempts

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    log = logging.getLogger("orv_ocp.strategy")
    before, level = list(log.handlers), log.level
    try:
        piped = io.StringIO()
        assert not show_attempts(piped) and log.handlers == before
        tty = Terminal()
        assert show_attempts(tty) and show_attempts(tty)     # (one handler, however often)
        assert len(log.handlers) == len(before) + 1
        log.info("attempt first -> verified (17 iterations, 100 intervals, 0.5 s)")
        assert tty.getvalue() == "orv-ocp: attempt first -> verified (17 iterations, 100 intervals, 0.5 s)\n"
    finally:
        log.handlers[:] = before
        log.setLevel(level)
