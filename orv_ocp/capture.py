"""What C libraries (SUNDIALS, IPOPT) write to the process's stdout or stderr, held while a
block runs: on the file descriptor itself (C code) and on Python's stream (CasADi's messages
go through ``sys.stdout`` / ``sys.stderr``)."""

from __future__ import annotations

import io
import os
import sys
import tempfile
from contextlib import contextmanager, redirect_stderr, redirect_stdout

_STREAMS = {1: ("stdout", redirect_stdout), 2: ("stderr", redirect_stderr)}


@contextmanager
def held(fd: int):
    """Capture file descriptor ``fd`` (1 or 2) and its Python stream while the block runs;
    yields a list that holds the captured text (one string) once the block has ended."""
    name, redirect = _STREAMS[fd]
    getattr(sys, name).flush()
    python, text = io.StringIO(), []
    with tempfile.TemporaryFile() as native:
        saved = os.dup(fd)
        os.dup2(native.fileno(), fd)
        try:
            with redirect(python):
                yield text
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            native.seek(0)
            text.append(native.read().decode(errors="replace") + python.getvalue())


@contextmanager
def native_stderr_held():
    """Hold what is written to stderr while the block runs: written out after a block that
    returns, dropped after one that raises (a failure the caller handles, such as the
    feedforward's loop falling back to static states: IDAS reports "the corrector convergence
    failed" itself, whatever CasADi's options say)."""
    with held(2) as text:
        yield
    sys.stderr.write(text[0])
