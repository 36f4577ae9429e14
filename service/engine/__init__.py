"""Pure BO engine: designs, GP / NARGP surrogates, (MF)UCB, stopping (numpy, scipy, torch,
gpytorch only; no web, database or queue imports)."""

from __future__ import annotations

from .problem import FidelityConfig, Problem
from .records import Candidate, Observation, StopDecision
from .suggest import Engine

__all__ = ["Candidate", "Engine", "FidelityConfig", "Observation", "Problem", "StopDecision"]
