"""Standalone C for the MPC step: mpc_step.c/.h (CasADi's calling convention, no CasADi
headers or libraries: `gcc -O2 -fPIC -shared mpc_step.c -lm`), a demo main.c, a Makefile,
the built libmpc_step.so, and example.json (inputs and the Python MPC's outputs). Given the
model, mpc_step.h documents the order and SI units of every vector.

Compiler flags, ``cflags``: :data:`CFLAGS` names the measured sets (``benchmarks/README.md``);
the default ``"-O2"`` gives CasADi's results to rounding; ``"fast"`` lets gcc rewrite
``pow(x, 0.25)`` as two square roots and reassociate (a third less time on orv_mpc, controls
within 1e-15), keeping IEEE NaN semantics, which the step's finite-data check needs (so never
-ffinite-math-only / -ffast-math)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from ..compiled import c_compiler
from ..errors import ProblemError, SolveError
from ..physics.bundle import BundleModel
from ..results import write_atomic, write_json

MAIN_C = r"""/* Runs a few MPC steps from example.json's inputs (holding the measured state) and prints the
   controls. Build: make main && ./main */
#include <stdio.h>
#include <stdlib.h>
#include "mpc_step.h"

static const casadi_real X0[] = {%(x)s};
static const casadi_real REF[] = {%(ref)s};

int main(void) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  mpc_step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real **arg = malloc(sz_arg * sizeof(casadi_real *));
  casadi_real **res = malloc(sz_res * sizeof(casadi_real *));
  casadi_int *iw = malloc((sz_iw > 0 ? sz_iw : 1) * sizeof(casadi_int));
  casadi_real *w = malloc((sz_w > 0 ? sz_w : 1) * sizeof(casadi_real));
  casadi_real warm[%(nw)d] = {0}, warm_next[%(nw)d], u[%(nu)d], ok;
  for (int k = 0; k < 5; ++k) {
    arg[0] = X0; arg[1] = REF; arg[2] = warm;
    res[0] = u; res[1] = warm_next; res[2] = &ok;
    if (mpc_step(arg, res, iw, w, 0)) { fprintf(stderr, "mpc_step failed\n"); return 1; }
    printf("step %%d: u =", k);
    for (int i = 0; i < %(nu)d; ++i) printf(" %%.9g", u[i]);
    printf("  (qp_ok %%g)\n", ok);
    for (int i = 0; i < %(nw)d; ++i) warm[i] = warm_next[i];
  }
  free(arg); free(res); free(iw); free(w);
  return 0;
}
"""

#: named compiler flag sets for build_library (any other string is passed as it is)
CFLAGS = {"default": "-O2", "fast": "-O2 -fno-math-errno -funsafe-math-optimizations"}

MAKEFILE = """CC ?= gcc
CFLAGS ?= %(cflags)s -fPIC

# compiled with CFLAGS, linked without them: gcc links -ffast-math's and
# -funsafe-math-optimizations' start-up code (crtfastmath.o) into what it links with them,
# which sets the processor's flush-to-zero mode for the whole process that loads the library
libmpc_step.so: mpc_step.o
\t$(CC) -shared mpc_step.o -o libmpc_step.so -lm

main: main.o mpc_step.o
\t$(CC) main.o mpc_step.o -o main -lm

main.o mpc_step.o: mpc_step.h

clean:
\trm -f libmpc_step.so main main.o mpc_step.o
"""


def vector_doc(model: BundleModel, step: ca.Function, sample_time: float | None = None) -> str:
    """A C comment block: the order and SI units of mpc_step's inputs and outputs."""
    N, nu = step.size1_in("ref"), len(model.controls)
    h = f"h = {sample_time * 1e3:g} ms" if sample_time else "h the sample time"
    lines = [f"mpc_step(x, ref, w) -> (u, w_next, qp_ok): one real-time iteration of the MPC,",
             f"horizon N = {N} intervals of {h}; every value in SI units, column vectors of",
             "casadi_real (double), arg[0..2] = x, ref, w and res[0..2] = u, w_next, qp_ok.", "",
             f"x [{len(model.states)}]: the measured state at time t,"]
    gauge = lambda v: f"{v.unit}, gauge" if v.dimension == "pressure" else v.unit
    lines += [f"  x[{i}]  {v.name} [{gauge(v)}]" for i, v in enumerate(model.states)]
    if any(v.dimension == "pressure" for v in model.states):
        atm = getattr(model.fluid, "atmosphere", None)
        lines.append("  (pressures are gauge: absolute minus the atmosphere"
                     + (f", {atm:g} Pa here" if atm else "") + ")")
    if model.algebraics:
        names = ", ".join(f"{v.name} [{gauge(v)}]" for v in model.algebraics)
        lines.append(f"  (the algebraic variables, {names}, are solved inside the step)")
    controls = ", ".join(f"{v.name} [{v.unit}]" for v in model.controls)
    lines += ["", f"ref [{N}]: the force to track [N] at t+h, t+2h, ..., t+Nh (ref[k] at t+(k+1)h).",
              "", f"w [{N * nu}] = N x {nu}: the warm-start controls, interval-major:",
              f"  w[k*{nu} + j] = control j on (t+kh, t+(k+1)h], j over ({controls});",
              "  all zeros at the first call, then the previous call's w_next.",
              "", f"u [{nu}]: the control to apply now, held over (t, t+h] ({controls}).",
              "", f"w_next [{N * nu}]: this step's controls shifted one interval (the last",
              "  repeated), the next call's w; same layout as w.",
              "", "qp_ok [1]: 1 when the QP gave a finite step within its bounds; 0 when it gave no",
              "  finite step, and u, w_next then hold the spools where they are (the fallback);",
              "  -1 when its step went beyond its bounds, and u, w_next are it clipped to them."]
    return "/*\n" + "".join(f" * {line}".rstrip() + "\n" for line in lines) + " */\n"


#: What a build leaves in the folder (the library, ``make main``'s program and the objects):
#: removed before new sources are written, so that none of them is another problem's.
BUILT = ("libmpc_step.so", "mpc_step.o", "main", "main.o")


def generate(step: ca.Function, inputs: dict, out: Path, *, compile: bool = True,
             model: BundleModel | None = None, sample_time: float | None = None,
             cflags: str = "default") -> dict:
    """Write the C files for ``step`` into ``out``; build the library with ``cflags`` (a name
    in :data:`CFLAGS` or the flags themselves, also the Makefile's default); write
    example.json with ``inputs`` and ``step``'s outputs for them (CasADi's own evaluation).
    With ``model`` (the controller's, and its ``sample_time`` [s]) mpc_step.h documents the
    vectors. Returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in BUILT:       # (an earlier build's: they would not match the sources written now)
        (out / name).unlink(missing_ok=True)
    gen = ca.CodeGenerator("mpc_step.c", {"with_header": True})
    gen.add(step)
    gen.generate(str(out) + "/")
    _qp_status_kept(out / "mpc_step.c")
    if model is not None:
        header = out / "mpc_step.h"
        text = header.read_text()
        cut = text.find("*/\n") + 3 if text.startswith("/*") else 0
        write_atomic(header, text[:cut] + vector_doc(model, step, sample_time) + text[cut:])
    outputs = step.call({k: ca.DM(v) for k, v in inputs.items()})
    example = {"inputs": {k: np.asarray(v, float).ravel().tolist() for k, v in inputs.items()},
               "outputs": {k: np.array(v).ravel().tolist() for k, v in outputs.items()}}
    write_json(out / "example.json", example)
    fmt = lambda a: ", ".join(f"{v:.17g}" for v in np.asarray(a, float).ravel())
    write_atomic(out / "main.c", MAIN_C % {"x": fmt(inputs["x"]), "ref": fmt(inputs["ref"]),
                                          "nw": len(example["inputs"]["w"]),
                                          "nu": len(example["outputs"]["u"])})
    write_atomic(out / "Makefile", MAKEFILE % {"cflags": CFLAGS.get(cflags, cflags)})
    paths = {"c": out / "mpc_step.c", "h": out / "mpc_step.h", "main": out / "main.c",
             "makefile": out / "Makefile", "example": out / "example.json"}
    if compile:
        paths["library"] = build_library(out, cflags)
        try:
            _agrees(paths["library"], example, cflags)
        except ProblemError:          # (the refused library and its object do not stay)
            for name in BUILT:
                (out / name).unlink(missing_ok=True)
            write_atomic(out / "Makefile", MAKEFILE % {"cflags": CFLAGS["default"]})
            raise
    return paths


#: The status return that CasADi writes at the end of the generated qrqp solve.
_QP_STATUS = re.compile(r"if \(d\.status == QP_SUCCESS\) \{;?\s*return 0;\s*\} else if "
                        r"\(d\.status == QP_NO_SEARCH_DIR\) \{\s*return 4;\s*\} else \{\s*"
                        r"return -1;\s*\}")


def _qp_status_kept(c_file: Path) -> None:
    """Make the generated qrqp solve return its iterate whatever its status, as CasADi's own
    evaluation does with ``error_on_fail`` false: generated as it is, a QP that ends unconverged
    fails the whole step (``mpc_step`` returns 1, no outputs), where the step's own check
    (``qp_ok``) is meant to judge the QP's answer and fall back. A source without that block
    (another CasADi) is an error, not a silent difference."""
    text = c_file.read_text()
    if "casadi_qrqp_reset" not in text:
        return
    patched, n = _QP_STATUS.subn("/* orv-ocp: the iterate, whatever its status (qp_ok judges it) */\n"
                                 "  return 0;", text)
    if n == 0:
        raise SolveError("the generated QP's status return was not found in mpc_step.c (another "
                         "CasADi version?): the C step would fail where CasADi's step falls back")
    write_atomic(c_file, patched)


def _agrees(library: Path, example: dict, cflags: str) -> None:
    """The built library at example.json's inputs gives CasADi's outputs (relative 1e-6),
    else a ProblemError naming the flags (a choice of the user's that breaks the step: ``fast``
    on an air MVS gave ``qp_ok`` 0 where CasADi gives 1, before air's orifice law got its
    derivative at zero drop)."""
    lib = ca.external("mpc_step", str(library))
    got = lib.call({k: ca.DM(v) for k, v in example["inputs"].items()})
    for name, want in example["outputs"].items():
        have = np.array(got[name]).ravel()
        if not np.allclose(have, want, rtol=1e-6, atol=1e-9):
            raise ProblemError(f"the library built with --cflags {cflags} ({CFLAGS.get(cflags, cflags)}) "
                             f"disagrees with CasADi's step at example.json's inputs ({name} "
                             f"{have.tolist()} against {want}): build it with --cflags default")


def build_library(folder: Path, cflags: str = "default") -> Path:
    """gcc CFLAGS -fPIC -c mpc_step.c, then gcc -shared into libmpc_step.so (-lm), in ``folder``; ``cflags`` a
    name in :data:`CFLAGS` or the flags themselves."""
    cc = c_compiler()
    if cc is None:
        raise SolveError("no C compiler (CC, gcc or cc) found to build libmpc_step.so")
    flags = CFLAGS.get(cflags, cflags).split()
    # compiled with the flags, linked without them (as the Makefile does): linked with
    # -funsafe-math-optimizations, gcc adds crtfastmath.o, whose constructor turns on
    # flush-to-zero in every process that loads the library
    for cmd in ([cc, *flags, "-fPIC", "-c", "mpc_step.c", "-o", "mpc_step.o"],
                [cc, "-shared", "mpc_step.o", "-o", "libmpc_step.so", "-lm"]):
        proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
        if proc.returncode != 0:
            lines = proc.stderr.strip().splitlines()
            said = next((line for line in lines if "error" in line), lines[-1] if lines else "")
            for name in ("libmpc_step.so", "mpc_step.o"):
                (Path(folder) / name).unlink(missing_ok=True)
            raise SolveError(f"the C compiler failed (exit {proc.returncode}): {' '.join(cmd)}"
                             + (f": {said.strip()}" if said else " (it printed nothing)")
                             + "; the sources are written, libmpc_step.so is not")
    return Path(folder) / "libmpc_step.so"
