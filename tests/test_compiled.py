"""Compiled NLP functions: the same numbers as CasADi's virtual machine, compiled once per
model and found again in the cache, failures named in one line."""

import os
import time

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS

import orv_ocp
from orv_ocp import SolveError
from orv_ocp.compiled import FunctionCompiler, _prune, c_compiler
from orv_ocp.solve import Solver
from orv_ocp.tasks import build_task

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler on this machine")

x = ca.SX.sym("x", 3)
F = ca.Function("f", [x], [ca.vertcat(ca.sin(x[0]) * x[1], ca.sqrt(x[2] ** 2 + 1))])


def test_compiled_function_equals_the_original_and_is_found_again(tmp_path):
    first = FunctionCompiler(tmp_path)
    (cf,) = first([F])
    assert (first.misses, first.hits) == (1, 0) and first.compile_time > 0
    v = np.array([0.3, -2.0, 0.7])
    assert np.array_equal(np.array(cf(v)), np.array(F(v)))
    again = FunctionCompiler(tmp_path)
    again([F])
    assert (again.misses, again.hits) == (0, 1) and again.compile_time == 0.0
    # another function (another source) is another library
    G = ca.Function("f", [x], [x[0] * x[1] * x[2]])
    again([G])
    assert again.misses == 1 and len(list(tmp_path.glob("*.so"))) == 2
    assert not list(tmp_path.glob("*.c"))            # sources are not left behind


def test_compiler_failure_is_one_line_naming_the_compiler(tmp_path):
    with pytest.raises(SolveError, match=r"compiling the NLP functions with .* failed: .+") as e:
        FunctionCompiler(tmp_path, flags=("-fPIC", "-shared", "--no-such-flag"))([F])
    assert "\n" not in str(e.value)
    assert not list(tmp_path.glob("*.so"))           # nothing half-written in the cache
    with pytest.raises(SolveError, match="no C compiler found"):
        FunctionCompiler(tmp_path, cc="no-such-compiler-here")


def test_prune_keeps_the_cache_under_its_limit_least_recently_used_first(tmp_path):
    files = []
    for i in range(4):
        f = tmp_path / f"lib{i}.so"
        f.write_bytes(b"x" * 1000)
        os.utime(f, (time.time() - 100 + i, time.time() - 100 + i))    # lib3 newest
        files.append(f)
    _prune(tmp_path, 2500, keep={files[0]})
    assert sorted(f.name for f in tmp_path.glob("*.so")) == ["lib0.so", "lib2.so", "lib3.so"]


def test_compiled_and_virtual_machine_solves_agree(tmp_path):
    problem = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")
    vm = Solver(build_task(problem), compiler=False).solve(verify=False)
    cc = Solver(build_task(problem), compiler=FunctionCompiler(tmp_path)).solve(verify=False)
    assert vm.stats["functions"] == "virtual machine" and cc.stats["functions"] == "compiled"
    assert cc.stats["compile_time_s"] > 0
    assert vm.stats["return_status"] == cc.stats["return_status"] == "Solve_Succeeded"
    # not replayed: no success claimed
    assert not vm.success and vm.status.startswith("not verified (solved with verify=False)")
    assert cc.objective == pytest.approx(vm.objective, rel=1e-9)
    assert np.allclose(cc.primal, vm.primal, atol=1e-7)


def test_compile_setting_turns_compiling_off():
    raw = orv_ocp.load(PROBLEMS / "orv_force_tracking.toml").raw
    raw["ocp"]["compile"] = False
    task = build_task(orv_ocp.from_dict(raw))
    assert Solver(task).compiler is None
    raw["ocp"]["compile"] = "sometimes"
    with pytest.raises(orv_ocp.ProblemError, match=r"\[ocp\] compile"):
        build_task(orv_ocp.from_dict(raw))


def test_an_unusable_cache_falls_back_to_the_virtual_machine_and_says_why(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(SolveError, match=r"cache folder .*a-file.* cannot be made") as e:
        FunctionCompiler(blocker)([F])
    assert "\n" not in str(e.value)
    monkeypatch.setenv("ORV_OCP_CACHE", str(blocker))
    task = build_task(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml"))
    solver = Solver(task)                  # the default: compile if possible
    assert solver.compiler is None and "cannot be made" in solver.compile_note
    with pytest.raises(SolveError, match="cannot be made"):
        Solver(task, compiler=True)        # asked for explicitly: an error


def test_no_compiler_means_uncompiled_with_the_reason(monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-here")
    solver = Solver(build_task(orv_ocp.load(PROBLEMS / "orv_force_tracking.toml")))
    assert solver.compiler is None and solver.compile_note.startswith("no C compiler")
