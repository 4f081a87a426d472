"""IPOPT options a problem file sets (``[ocp.solver]``), each tried on IPOPT itself before any
work is done, so that a bad one is a one-line error naming it, its value and IPOPT's rule."""

from __future__ import annotations

from functools import lru_cache

from .capture import held
from .errors import ProblemError


def check_ipopt_options(options: dict, where: str = "[ocp.solver]") -> None:
    """ProblemError naming the first option of ``options`` IPOPT refuses (an unknown name, a
    value of the wrong type or outside its settings, a linear solver this build lacks)."""
    for key, value in options.items():
        if key == "output_file":       # (tried, it would write the file)
            continue
        if not isinstance(value, (int, float, str)):
            raise ProblemError(f"{where} {key} must be a number or a string (got {value!r})")
        reason = _refusal(key, value)
        if reason:
            raise ProblemError(f"{where} {key} = {value!r} is refused by IPOPT ({reason})")


@lru_cache(maxsize=256)
def _refusal(key: str, value) -> str:
    """Why IPOPT refuses ``key = value`` on a one-variable NLP, or ''."""
    import casadi as ca

    x = ca.SX.sym("x")
    with held(1) as out:             # IPOPT prints its option help on stdout
        try:
            solver = ca.nlpsol("check", "ipopt", {"x": x, "f": (x - 1) ** 2},
                               {"print_time": False, "error_on_fail": False,
                                "ipopt": {"print_level": 0, "sb": "yes", key: value}})
            solver(x0=0.0)
            status = solver.stats()["return_status"]
            error = "" if status != "Invalid_Option" else "not available in this IPOPT build"
        except RuntimeError as exc:
            error = str(exc).strip().splitlines()[-1]
    if not error:
        return ""
    said = [line.strip() for line in out[0].splitlines() if line.strip()]
    if said and ("not a valid setting" in said[0] or "Tried to set" in said[0]):
        return said[0]
    if "type mismatch" in error:
        return f"a value of the wrong type for {key}"
    if "No such IPOPT option" in error:
        return f"IPOPT has no option {key!r}"
    return error.split(": ", 1)[-1] if ": " in error else error
