"""Planners: a task in, a :class:`~nomj.plan.Plan` out — an operator or an NLP behind one call.

Controllers receive a planner and never see networks or solvers directly.
"""

from __future__ import annotations

import time

import torch

from .plan import Plan
from .problems import Problem, Task
from .solvers import NLPSolver


class OperatorPlanner:
    """Plans from a trained solution operator (one forward pass, inference mode)."""

    name = "operator"

    def __init__(self, problem: Problem, operator):
        self.problem, self.operator = problem, operator.eval()

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        t0 = time.perf_counter()
        env = self.problem.tensors([task])
        with torch.inference_mode():
            u, T = self.operator.plan(self.problem, env)
            horizon = float(T[0]) if T is not None else float(self.problem.config.horizon)
            u64 = u[0].double()
            xs = self.problem.dynamics.rollout(env["x0"].double(), u64[None], horizon / u64.shape[0])[0]
        wall = time.perf_counter() - t0
        return Plan(controls=u64.numpy(), states=xs.numpy(), horizon=horizon, source="operator", wall_s=wall)

    @classmethod
    def from_checkpoint(cls, path, family: str | None = None) -> "OperatorPlanner":
        from .training import load_checkpoint
        problem, operator, _, _ = load_checkpoint(path, family=family)
        return cls(problem, operator)


class NLPPlanner:
    """Plans from the casadi NLP (built once), optionally warm-started from a previous plan."""

    def __init__(self, problem: Problem, solver: str = "ipopt", **kwargs):
        self.problem = problem
        self.solver = NLPSolver(problem, solver, **kwargs)
        self.name = solver

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        return self.solver.solve(task, warm_start=warm_start)
