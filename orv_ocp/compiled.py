"""CasADi functions compiled to machine code once, kept in an on-disk cache.

CasADi evaluates SX functions in a virtual machine; the same function as C, built by the
system's C compiler, runs 2.5 to 3.5 times faster (gcc -O0, the interval functions of a
4-unit ORV). Compiling costs 0.3 to 3 s per model, far more than one evaluation, so every
library is kept: its name is a hash of the generated C source and of the compiler command,
and the same model and transcription (same constants, same structure) find it again in
later runs and in other processes (sweep workers). Libraries are written to a temporary name and renamed into
place, so concurrent workers never load a half-written file.

The cache is ``$ORV_OCP_CACHE``, else ``$XDG_CACHE_HOME/orv-ocp``, else ``~/.cache/orv-ocp``;
it is kept under ``CACHE_LIMIT`` bytes by deleting the least recently used libraries. gcc
-O0: it compiles 3 times faster than -O1 and the code runs only about 1.5 times slower
(``benchmarks/README.md``), so a first solve costs about what it would uncompiled.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

from .errors import SolveError

FLAGS = ("-O0", "-fPIC", "-shared")
CACHE_LIMIT = 512 * 2**20


def c_compiler() -> str | None:
    """The C compiler to use: ``$CC``, else gcc, else cc, or None if there is none."""
    cc = os.environ.get("CC")
    return shutil.which(cc) if cc else (shutil.which("gcc") or shutil.which("cc"))


def cache_dir() -> Path:
    """Where compiled functions are kept (see the module docstring)."""
    if os.environ.get("ORV_OCP_CACHE"):
        return Path(os.environ["ORV_OCP_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "orv-ocp"


class FunctionCompiler:
    """Compiles CasADi functions, or finds them already compiled in the cache.

    ``compiler(functions)`` returns drop-in replacements (same inputs, outputs and
    sparsity), building the missing ones in parallel. ``compile_time`` [s] is the time spent
    in the C compiler by the last call, ``hits`` and ``misses`` count cache lookups.
    """

    def __init__(self, directory: str | Path | None = None, *, cc: str | None = None,
                 flags: tuple[str, ...] = FLAGS):
        self.cc = shutil.which(cc) if cc else c_compiler()
        if self.cc is None:
            raise SolveError(f"no C compiler found ({cc or 'CC, gcc, cc'}) to compile the NLP "
                             f"functions: install gcc, or set [ocp] compile = false")
        self.directory = Path(directory) if directory is not None else cache_dir()
        self.flags = tuple(flags)
        self.hits = self.misses = 0
        self.compile_time = 0.0

    def __call__(self, functions: list[ca.Function]) -> list[ca.Function]:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SolveError(f"the cache folder {self.directory} for compiled functions cannot be "
                             f"made ({exc.strerror}): set ORV_OCP_CACHE to a writable folder") from None
        libraries, jobs = [], []
        for fn in functions:
            source = _source(fn)
            key = hashlib.sha256("\0".join([self.cc, *self.flags, source]).encode()).hexdigest()
            library = self.directory / f"{fn.name()}-{key[:24]}.so"
            libraries.append(library)
            try:
                os.utime(library)           # found, and now recently used: pruned last
                self.hits += 1
                continue
            except FileNotFoundError:
                pass
            self.misses += 1
            fd, c_file = tempfile.mkstemp(suffix=".c", prefix=fn.name() + "-", dir=self.directory)
            with os.fdopen(fd, "w") as out:
                out.write(source)
            jobs.append((c_file, library))
        start = time.perf_counter()
        running = [(subprocess.Popen([self.cc, *self.flags, c_file, "-o", f"{c_file}.so", "-lm"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True),
                    c_file, library) for c_file, library in jobs]
        failure = None
        for proc, c_file, library in running:
            _, err = proc.communicate()
            if proc.returncode == 0:
                os.replace(f"{c_file}.so", library)
            elif failure is None:
                failure = (err.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
            Path(c_file).unlink(missing_ok=True)
        self.compile_time = time.perf_counter() - start if jobs else 0.0
        if failure is not None:
            raise SolveError(f"compiling the NLP functions with {self.cc} failed: {failure}")
        if jobs:
            _prune(self.directory, CACHE_LIMIT, keep=set(libraries))
        return [ca.external(fn.name(), str(lib)) for fn, lib in zip(functions, libraries)]


def _source(fn: ca.Function) -> str:
    gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    gen.add(fn)
    return gen.dump()


def _prune(directory: Path, limit: int, keep: set[Path]) -> None:
    """Delete the least recently used libraries until the cache holds at most ``limit``
    bytes, never one in ``keep`` (in use)."""
    files = []
    for f in directory.glob("*.so"):
        try:
            st = f.stat()
        except FileNotFoundError:       # pruned meanwhile by another process
            continue
        files.append((st.st_mtime, st.st_size, f))
    total = 0
    for _, size, f in sorted(files, key=lambda e: e[0], reverse=True):
        total += size
        if total > limit and f not in keep:
            f.unlink(missing_ok=True)
