"""orv-ocp: optimal control of FAM bundles driven by an orderly recruitment valve (ORV) or a
multi-valve system (MVS).

    >>> import orv_ocp
    >>> problem = orv_ocp.load("problems/figure2.toml")
    >>> run = orv_ocp.simulate(problem)
    >>> run.energy["supply"]          # J
"""

from .errors import ProblemError, SolveError
from .physics.bundle import BundleModel
from .physics.energy import ENERGY_KEYS
from .problem import Problem, from_dict, load
from .simulate import SimulationResult, simulate
from .solve import Solution, Solver, solve

__all__ = ["BundleModel", "ENERGY_KEYS", "Problem", "ProblemError", "SimulationResult", "Solution", "Solver", "solve",
           "SolveError", "from_dict", "load", "simulate"]
__version__ = "0.1.0"
