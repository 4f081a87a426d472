"""Transcriptions: an optimal control problem becomes an NLP. No solver options here."""

from .collocation import SCHEMES, CollocationNLP, DirectCollocation
from .ocp import OptimalControlProblem

__all__ = ["SCHEMES", "CollocationNLP", "DirectCollocation", "OptimalControlProblem"]
