"""The solver's threads: one OpenMP thread per process."""

from __future__ import annotations

import os


def single_threaded() -> None:
    """OpenMP capped at one thread in this process, unless the environment sets it already
    (``OMP_NUM_THREADS``). It acts before IPOPT's library first loads in the process, which
    reads it then; every ``orv-ocp`` command and every sweep worker calls it. MUMPS's OpenMP
    threads gain a lone solve nothing measurable here and only spin against other processes
    sharing the cores: with two workers on two cores the cap took 17 of the battery's
    dynamic-spool cases (the same iterations) from a sum of 460 to 380 s; and one thread
    everywhere means one rounding, so a sweep's case and ``orv-ocp solve`` of the same problem
    take the same path whatever the machine's core count (benchmarks/README.md "One OpenMP
    thread per worker")."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
