"""The project's exceptions: what a user can act on, in one line."""


class ProblemError(ValueError):
    """Bad input: a problem file, a CLI argument or an API call. The message names the key,
    the value and the rule, e.g. ``[fam] braid_angle must be from 1 deg to below 54.74 deg (...) (got 60 deg)``."""


class SolveError(RuntimeError):
    """A numerical method could not produce a result (integrator failure, solver failure)."""
