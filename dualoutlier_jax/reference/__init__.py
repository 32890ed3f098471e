"""Exact reference solvers (cvxpy: HiGHS, Clarabel). Test and benchmark dependency only."""

from .exact import ExactBackend

__all__ = ["ExactBackend"]
