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
    """Plans from a trained solution operator (one forward pass, inference mode).

    Args:
        problem: the family the operator was trained on.
        operator: the network.
        compiled: run the forward pass through a TorchScript trace, frozen and optimized for
            inference (built on the first call for each input shape; a planner always plans one
            task, and tasks are padded to the family's obstacle count, so one trace serves an
            episode). Eager PyTorch spends most of a batch-1 forward in per-op dispatch
            (~80 small ops): measured 0.70 ms eager vs 0.25 ms frozen for the delivery operator on
            one idle core (``nomj bench operators``), identical outputs (tested). ``False`` runs
            the module eagerly.
    """

    name = "operator"

    def __init__(self, problem: Problem, operator, compiled: bool = True):
        self.problem, self.operator = problem, operator.eval()
        self.compiled = compiled
        self._traced: dict = {}

    def forward(self, env: dict):
        """``(u, T)`` for an environment batch (traced when ``compiled``)."""
        from .operators import featurize
        tok, mask, glob = featurize(self.problem, env)
        if not self.compiled:
            return self.operator(tok, mask, glob)
        key = (tuple(tok.shape), tuple(mask.shape), tuple(glob.shape), tok.dtype)
        fn = self._traced.get(key)
        if fn is None:
            import warnings
            with torch.no_grad(), warnings.catch_warnings():  # tracing needs normal (not inference-mode) tensors
                # the trace is specialized to this shape on purpose (the key above)
                # TorchScript is deprecated upstream but kept in the pinned torch; torch.compile
                # measured 0.83 ms per call after a 50 s compile, the frozen trace 0.37 ms (same load)
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                example = (tok.clone(), mask.clone(), glob.clone())
                try:
                    traced = torch.jit.trace(self.operator, example, check_trace=False)
                    fn = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
                except Exception as exc:  # an operator TorchScript cannot trace: run it eagerly
                    warnings.warn(f"OperatorPlanner: tracing failed ({exc}); running the operator eagerly")
                    fn = self.operator
                self._traced[key] = fn
        return fn(tok, mask, glob)

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        t0 = time.perf_counter()
        with torch.inference_mode():
            env = self.problem.tensors([task])
            u, T = self.forward(env)
            horizon = float(T[0]) if T is not None else float(self.problem.config.horizon)
            u64 = u[0].double()
            xs = self.problem.dynamics.rollout(env["x0"].double(), u64[None], horizon / u64.shape[0])[0]
        wall = time.perf_counter() - t0
        return Plan(controls=u64.numpy(), states=xs.numpy(), horizon=horizon, source="operator", wall_s=wall)

    @classmethod
    def from_checkpoint(cls, path, family: str | None = None, compiled: bool = True) -> "OperatorPlanner":
        from .training import load_checkpoint
        problem, operator, _, _ = load_checkpoint(path, family=family)
        return cls(problem, operator, compiled=compiled)


class NLPPlanner:
    """Plans from the casadi NLP (built once), optionally warm-started from a previous plan."""

    def __init__(self, problem: Problem, solver: str = "ipopt", **kwargs):
        self.problem = problem
        self.solver = NLPSolver(problem, solver, **kwargs)
        self.name = solver

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        return self.solver.solve(task, warm_start=warm_start)
