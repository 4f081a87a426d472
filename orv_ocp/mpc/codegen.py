"""Standalone C for the MPC step: mpc_step.c/.h (CasADi's calling convention, no CasADi
headers or libraries: `gcc -O2 -fPIC -shared mpc_step.c -lm`), a demo main.c, a Makefile,
the built libmpc_step.so, and example.json (inputs and the Python MPC's outputs)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from ..compiled import c_compiler
from ..errors import SolveError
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

MAKEFILE = """CC ?= gcc
CFLAGS ?= -O2 -fPIC

libmpc_step.so: mpc_step.c mpc_step.h
\t$(CC) $(CFLAGS) -shared mpc_step.c -o libmpc_step.so -lm

main: main.c mpc_step.c mpc_step.h
\t$(CC) -O2 main.c mpc_step.c -o main -lm

clean:
\trm -f libmpc_step.so main
"""


def generate(step: ca.Function, inputs: dict, out: Path, *, compile: bool = True) -> dict:
    """Write the C files for ``step`` into ``out``; build the library; write example.json with
    ``inputs`` and ``step``'s outputs for them (CasADi's own evaluation). Returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator("mpc_step.c", {"with_header": True})
    gen.add(step)
    gen.generate(str(out) + "/")
    outputs = step.call({k: ca.DM(v) for k, v in inputs.items()})
    example = {"inputs": {k: np.asarray(v, float).ravel().tolist() for k, v in inputs.items()},
               "outputs": {k: np.array(v).ravel().tolist() for k, v in outputs.items()}}
    write_json(out / "example.json", example)
    fmt = lambda a: ", ".join(f"{v:.17g}" for v in np.asarray(a, float).ravel())
    write_atomic(out / "main.c", MAIN_C % {"x": fmt(inputs["x"]), "ref": fmt(inputs["ref"]),
                                          "nw": len(example["inputs"]["w"]),
                                          "nu": len(example["outputs"]["u"])})
    write_atomic(out / "Makefile", MAKEFILE)
    paths = {"c": out / "mpc_step.c", "h": out / "mpc_step.h", "main": out / "main.c",
             "makefile": out / "Makefile", "example": out / "example.json"}
    if compile:
        paths["library"] = build_library(out)
    return paths


def build_library(folder: Path) -> Path:
    """gcc -O2 -fPIC -shared mpc_step.c -o libmpc_step.so -lm, in ``folder``."""
    cc = c_compiler()
    if cc is None:
        raise SolveError("no C compiler (CC, gcc or cc) found to build libmpc_step.so")
    proc = subprocess.run([cc, "-O2", "-fPIC", "-shared", "mpc_step.c", "-o", "libmpc_step.so", "-lm"],
                          cwd=folder, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SolveError(f"gcc failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode}")
    return Path(folder) / "libmpc_step.so"
