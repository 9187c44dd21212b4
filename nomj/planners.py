"""Planners: a task in, a :class:`~nomj.plan.Plan` out — an operator or an NLP behind one call.

Controllers receive a planner and never see networks or solvers directly.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import numpy as np

from .compute import count
from .fastpath import numpy_features
from .plan import Plan
from .problems import Problem, Task

# torch (and the torch-side modules: operators, solvers) is imported where a torch path runs: a
# planner built from a checkpoint's arrays plans through its compiled twin without it


def _obstacles(arrays) -> int:
    """Walls and pedestrian slots of one padded task batch (what a cost's barrier sums over)."""
    return sum(int(arrays[k].shape[1]) for k in ("wall", "bump_c") if k in arrays)


def _count_forward(tok, rows: int | None = None, tokens: int | None = None) -> None:
    """The work meter (:mod:`nomj.compute`): one forward pass, its rows and tokens."""
    rows = int(tok.shape[0]) if rows is None else rows
    count("forward_passes")
    count("forward_rows", rows)
    count("forward_tokens", rows * (int(tok.shape[1]) if tokens is None else tokens))


def _count_cost(rows: int, obstacles: int) -> None:
    """The work meter: plans costed (J), and plans x obstacles (the barrier's terms per time step)."""
    count("cost_rows", rows)
    count("cost_terms", rows * obstacles)


class OperatorPlanner:
    """Plans from a trained solution operator (one forward pass, inference mode).

    Args:
        problem: the family the operator was trained on.
        operator: the network.
        compiled: the fastest CPU path ``nomj bench latency`` measured: DeepSets operators in
            grid mode run in onnxruntime or numpy (:func:`nomj.fastpath.fast_deepsets`; plans and
            keep-better replans), maze route operators in numpy, the others through a TorchScript
            trace, frozen and optimized for inference (built on the first call for each input shape;
            tasks are padded to the family's obstacle count, so one trace serves an episode).
            Outputs agree with the eager module to 1e-5 (tested). The unicycle's plan from a task
            runs in one compiled call (:class:`nomj.fastcost.CompiledUnicyclePlan`), and so do a
            delivery operator's plans for a replan's views with their J
            (:class:`nomj.fastcost.CompiledDeliveryPlan`).
            The delivery families' cost J of a replan's plans is evaluated in one compiled pass
            (:mod:`nomj.fastcost`, tested equal to the shared definition). ``False`` runs the
            module eagerly and J through the shared definition.
    """

    name = "operator"

    def __init__(self, problem: Problem, operator, compiled: bool = True, load=None):
        from .fastpath import NumpyDeepSets

        self.problem, self.compiled = problem, compiled
        if isinstance(operator, NumpyDeepSets):  # a checkpoint's arrays: the module only on demand
            if load is None:
                raise ValueError("operator: a numpy network needs load= (the torch module it was read from)")
            self._operator, self._load, net = None, load, operator
        else:
            self._operator, self._load, net = operator.eval(), None, None
        self._traced: dict = {}
        self._fast = None
        self._fused_cost = self._fast_rollout = False
        self._compiled_plan = self._compiled_views = None
        if compiled:
            from .fastcost import (
                CompiledDeliveryPlan,
                CompiledUnicyclePlan,
                delivery_cost,
                supports,
                unicycle_rollout,
                warm,
            )
            from .fastpath import NumpyMazeRoute, fast_deepsets
            from .problems.dynamics import UNICYCLE

            # the exact classes (not subclasses, whose forward may differ from what the twins compute)
            if net is None and type(operator).__name__ == "DeepSetsOperator" and operator.time_mode == "grid":
                net = NumpyDeepSets(operator)
            unicycle = net is not None and CompiledUnicyclePlan.supports(problem, net)
            delivery = net is not None and CompiledDeliveryPlan.supports(problem, net)
            if net is not None:
                # with a compiled twin of the whole call the network's own fast path plans nothing: the
                # numpy one then (no onnxruntime session to build in every sweep worker)
                self._fast = net if (unicycle or delivery) else fast_deepsets(self.operator)
            elif type(operator).__name__ == "MazeRouteOperator":
                self._fast = NumpyMazeRoute(operator)

            self._fused_cost = delivery_cost if supports(problem) else False
            self._fast_rollout = unicycle_rollout if problem.dynamics is UNICYCLE and self._fast is not None else False
            if self._fused_cost or self._fast_rollout:
                warm()
            # a plan from a task in one compiled call (features, network, states; tested equal)
            if unicycle:
                self._compiled_plan = CompiledUnicyclePlan(problem, net)
            # a replan's plans from its views and their J in one compiled call (tested equal)
            if delivery:
                self._compiled_views = CompiledDeliveryPlan(problem, net)

    @property
    def operator(self):
        """The torch module (read from the checkpoint on first use when the planner was built from
        its arrays: the compiled paths never ask for it)."""
        if self._operator is None:
            self._operator = self._load().eval()
        return self._operator

    def forward(self, env: dict):
        """``(u, T)`` for an environment batch (traced when ``compiled``)."""
        from .operators import featurize

        tok, mask, glob = featurize(self.problem, env)
        if not self.compiled:
            return self.operator(tok, mask, glob)
        key = (tuple(tok.shape), tuple(mask.shape), tuple(glob.shape), tok.dtype)
        fn = self._traced.get(key)
        if fn is None:  # the trace is specialized to this shape on purpose (the key)
            from .operators import ControlsOnly

            module = self.operator if self.problem.free_time else ControlsOnly(self.operator)
            fn = self._traced[key] = self._trace(module, (tok, mask, glob))
        out = fn(tok, mask, glob)
        _count_forward(tok)
        return out if self.problem.free_time else (out, None)

    def plan_and_score(self, task: Task, others: list[Plan], variants=()) -> tuple[Plan, list[float]]:
        """The plan for ``task`` and the costs J (under ``task``, from its x0) of that plan and of
        ``others`` (plans on the same grid, e.g. the previous plan's tail) — in one traced call.

        Featurization, the operator, the Euler rollout and the problem's own cost are traced
        together (float32), which is what makes a replan with the keep-better rule cheap; with
        the numpy fast path (DeepSets operators) they are evaluated in numpy instead — the
        network in float32, the rollout and the cost (the same definition) in float64.

        ``variants``: other tasks with the same start (:meth:`plan_candidates`); the cheapest of
        the candidate plans under ``task`` is returned (its index in ``[task, *variants]`` in
        ``plan.extra["candidate"]``; 0 = the plan for ``task`` itself), the costs then that plan's
        and the others'.
        """
        t0 = time.perf_counter()
        if variants:
            plans, costs = self.plan_candidates(task, others, variants)
            best = int(np.argmin(costs[: len(plans)]))
            plan = dataclasses.replace(plans[best], wall_s=time.perf_counter() - t0)
            return plan, [costs[best], *costs[len(plans) :]]
        if self._fast is not None:
            return self._plan_and_score_numpy(task, others, t0)
        import torch

        with torch.inference_mode():
            env = self.problem.tensors([task])
            keys = tuple(sorted(env))
            u_o = (
                torch.as_tensor(np.stack([np.asarray(p.controls, np.float32) for p in others]))
                if others
                else torch.zeros(0, self.problem.n_steps, self.problem.nu)
            )
            T_o = torch.tensor([p.horizon for p in others], dtype=torch.float32)
            args = tuple(env[k] for k in keys) + (u_o, T_o)
            key = ("score", keys) + tuple((tuple(a.shape), a.dtype) for a in args)
            fn = self._traced.get(key)
            if fn is None:
                fn = self._traced[key] = self._trace(_plan_and_score_class()(self.problem, self.operator, keys), args)
            u, T, xs, J = fn(*args)
            _count_forward(None, rows=1, tokens=_obstacles(env))
            _count_cost(1 + len(others), _obstacles(env))
        plan = Plan(
            controls=u[0].double().numpy(),
            states=xs.double().numpy(),
            horizon=float(T[0]),
            source="operator",
            wall_s=time.perf_counter() - t0,
        )
        return plan, J.tolist()

    def plan_candidates(self, task: Task, others: list[Plan], variants) -> tuple[list[Plan], list[float]]:
        """The operator's plans for ``task`` and for each of ``variants`` (other tasks from the same
        start, e.g. :func:`nomj.controllers.mpc.side_views`), and the costs J under ``task`` of those
        plans and then of ``others``. On the numpy fast path one batched forward pass and one
        batched cost; ``plan.extra["candidate"]`` is each plan's index in ``[task, *variants]``."""
        t0 = time.perf_counter()
        tasks = [task, *variants]
        if self._fast is None:  # the traced path plans one task per call
            from .solvers import evaluate_costs

            plans = [dataclasses.replace(self(t), extra={"candidate": i}) for i, t in enumerate(tasks)]
            return plans, list(evaluate_costs(self.problem, task, plans + list(others)))
        if self._compiled_views is not None:  # views to scored plans in one compiled call
            J, xs, T_all, u_all = self._compiled_score(tasks, others)
        else:
            slots = self.problem.arrays(tasks)  # one batch, padded alike
            feats = numpy_features(self.problem, arrays=slots)
            _count_forward(feats[0])
            u, T = self._fast(*feats)
            arrays = {k: v[:1] for k, v in slots.items()}
            J, xs, T_all, u_all = self._score_numpy(arrays, u, T, others)
        return self._numbered(u_all, xs, T_all, len(tasks), time.perf_counter() - t0), J.tolist()

    def _numbered(self, u_all, xs, T_all, n: int, wall: float) -> list[Plan]:
        """The batch's first ``n`` plans (the operator's, one per view), ``extra["candidate"]`` their
        index among the views."""
        horizons = T_all[:n].tolist() if T_all is not None else [float(self.problem.config.horizon)] * n
        return [
            Plan(
                controls=u_all[i],
                states=xs[i],
                horizon=horizons[i],
                source="operator",
                wall_s=wall,
                extra={"candidate": i},
            )
            for i in range(n)
        ]

    @staticmethod
    def _with_others(u, T, others: list[Plan]):
        """The operator's ``u`` (and ``T``) followed by ``others``' controls (and horizons), float64."""
        u_all = u.astype(np.float64)
        if others:
            u_all = np.concatenate([u_all, np.stack([np.asarray(p.controls, np.float64) for p in others])])
        T_all = np.concatenate([T.astype(np.float64), [p.horizon for p in others]]) if T is not None else None
        return u_all, T_all

    def _compiled_score(self, tasks, others: list[Plan], score: bool = True):
        """J under ``tasks[0]`` and states of the operator's plans for ``tasks`` and of ``others``,
        and the controls and horizons: :class:`nomj.fastcost.CompiledDeliveryPlan` (the work meter
        counts the padded slots :meth:`Problem.arrays` would have made, as the numpy path does).
        Without ``score``: the states alone (J NaN, no cost counted)."""
        u_all, T_all, J, xs, slots = self._compiled_views.replan(tasks, others, score)
        _count_forward(None, rows=len(tasks), tokens=slots)
        if score:
            _count_cost(len(u_all), slots)
        return J, xs, T_all, u_all

    def candidate_plans(self, task: Task, variants) -> list[Plan]:
        """The operator's plans for ``task`` and each of ``variants``, unscored (a companion's
        candidates, which :class:`OperatorEnsemble` scores under its main problem): on the compiled
        delivery path without J, else :meth:`plan_candidates`'s plans."""
        if self._compiled_views is None:
            return self.plan_candidates(task, [], variants)[0]
        t0 = time.perf_counter()
        tasks = [task, *variants]
        _, xs, T_all, u_all = self._compiled_score(tasks, [], score=False)
        return self._numbered(u_all, xs, T_all, len(tasks), time.perf_counter() - t0)

    def _score_numpy(self, arrays: dict, u, T, others: list[Plan]):
        """J and states under the one task of ``arrays`` of the operator's ``u`` (and ``T``) and of ``others``."""
        u_all, T_all = self._with_others(u, T, others)
        if self._fused_cost:  # the delivery cost in one compiled pass (nomj.fastcost; tested equal)
            J, xs = self._fused_cost(self.problem, arrays, u_all, T_all)
        else:
            # the obstacles broadcast from the one task against the n plans; the rollout needs n starts
            env = {**arrays, "x0": np.repeat(arrays["x0"], len(u_all), 0)}
            J, xs = self.problem.cost(env, u_all, T_all, return_states=True)
        _count_cost(len(u_all), _obstacles(arrays))
        return J, xs, T_all, u_all

    def _plan_and_score_numpy(self, task: Task, others: list[Plan], t0: float) -> tuple[Plan, list[float]]:
        if self._compiled_views is not None:
            J, xs, T_all, u_all = self._compiled_score([task], others)
        else:
            arrays = self.problem.arrays([task])
            feats = numpy_features(self.problem, arrays=arrays)
            _count_forward(feats[0])
            u, T = self._fast(*feats)
            J, xs, T_all, u_all = self._score_numpy(arrays, u, T, others)
        horizon = float(T_all[0]) if T_all is not None else float(self.problem.config.horizon)
        plan = Plan(
            controls=u_all[0], states=xs[0], horizon=horizon, source="operator", wall_s=time.perf_counter() - t0
        )
        return plan, J.tolist()

    def _trace(self, module, args):
        """``module`` traced on ``args``, frozen and optimized for inference (eager if that fails).

        TorchScript is deprecated upstream but kept in the pinned torch: the frozen trace is faster
        per call than ``torch.compile`` and needs no long compile (docs/results.md, TorchScript trace).
        """
        import warnings

        import torch

        with torch.no_grad(), warnings.catch_warnings():  # tracing needs normal (not inference-mode) tensors
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            example = tuple(a.clone() for a in args)
            if not self.compiled:
                return module
            try:
                traced = torch.jit.trace(module, example, check_trace=False)
                return torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
            except Exception as exc:  # run eagerly what TorchScript cannot trace
                warnings.warn(f"OperatorPlanner: tracing failed ({exc}); running eagerly", stacklevel=2)
                return module

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        t0 = time.perf_counter()
        if self._compiled_plan is not None:
            u64, xs = self._compiled_plan(self.problem.check_task(task))
            _count_forward(None, rows=1, tokens=len(task.bumps))
            horizon = float(self.problem.config.horizon)
            return Plan(controls=u64, states=xs, horizon=horizon, source="operator", wall_s=time.perf_counter() - t0)
        if self._compiled_views is not None:  # the delivery operator's plan in one compiled call
            u64, T, xs, slots = self._compiled_views.plan(task)
            _count_forward(None, rows=1, tokens=slots)
            horizon = T if T is not None else float(self.problem.config.horizon)
            wall = time.perf_counter() - t0
            return Plan(controls=u64, states=xs, horizon=horizon, source="operator", wall_s=wall)
        if self._fast is not None:
            arrays = self.problem.arrays([task])
            feats = numpy_features(self.problem, arrays=arrays)
            _count_forward(feats[0])
            u, T = self._fast(*feats)
            horizon = float(T[0]) if T is not None else float(self.problem.config.horizon)
            u64 = u[0].astype(np.float64)
            if self._fast_rollout:  # the Euler recursion compiled (nomj.fastcost; tested equal)
                xs = self._fast_rollout(arrays["x0"][0], u64, horizon / u64.shape[0])
            else:
                xs = self.problem.dynamics.rollout_numpy(arrays["x0"][0], u64, horizon / u64.shape[0])
            wall = time.perf_counter() - t0
            return Plan(controls=u64, states=xs, horizon=horizon, source="operator", wall_s=wall)
        import torch

        with torch.inference_mode():
            env = self.problem.tensors([task])
            u, T = self.forward(env)
            horizon = float(T[0]) if T is not None else float(self.problem.config.horizon)
            u64 = u[0].double()
            xs = self.problem.dynamics.rollout(env["x0"].double(), u64[None], horizon / u64.shape[0])[0]
        wall = time.perf_counter() - t0
        return Plan(controls=u64.numpy(), states=xs.numpy(), horizon=horizon, source="operator", wall_s=wall)

    @classmethod
    def from_checkpoint(cls, path, family: str | None = None, compiled: bool = True) -> OperatorPlanner:
        """The planner of a checkpoint. Where its whole call has a compiled twin (a DeepSets grid
        operator of a unicycle or delivery family) the weights are read without torch
        (:func:`nomj.checkpoint_arrays.read_checkpoint`; the same arrays, the same checks) and the
        module is loaded only if a torch path asks for it: a sweep worker of NO-MPC never imports torch."""
        if compiled:
            from .checkpoint_arrays import read_checkpoint
            from .fastcost import CompiledDeliveryPlan, CompiledUnicyclePlan
            from .fastpath import NumpyDeepSets
            from .problems import make_from_config

            meta, state = read_checkpoint(path, family=family)
            net = NumpyDeepSets.from_state(meta["operator"], state, where=f"checkpoint {Path(path).name}")
            if net is not None:
                problem = make_from_config(meta["family"], meta["problem_config"])
                if CompiledUnicyclePlan.supports(problem, net) or CompiledDeliveryPlan.supports(problem, net):

                    def load():
                        from .training import load_checkpoint

                        return load_checkpoint(path, family=family)[1]

                    return cls(problem, net, compiled=True, load=load)
        from .training import load_checkpoint

        problem, operator, _, _ = load_checkpoint(path, family=family)
        return cls(problem, operator, compiled=compiled)


class OperatorEnsemble:
    """The candidate plans of several operators for the same views, scored under the first one's cost.

    The first operator is the planner (its problem, its single-pass plans, its keep-better replans);
    :meth:`plan_candidates` adds the plans the ``companions`` make for the same views, each scored
    by J under the first operator's problem (one batched cost), so that a controller choosing among
    candidates (:class:`nomj.controllers.mpc.NOMPC`) chooses among all of them by the same rule.
    Operators trained on different costs answer the same view differently: nomj's room planner
    ``delivery-robot-v4`` (w3 = 1000) passes a pedestrian where ``delivery-robot-v3``'s operator
    (w3 = 200) stands still, and stands back where v4's plans run into it (README, Delivery families).

    Args:
        main: the planner whose problem defines J.
        companions: operators on the same grid (``n_steps``, controls) for the same view; their own
            families may differ from the main one in cost weights only.
    """

    name = "operator"

    def __init__(self, main: OperatorPlanner, companions):
        self.main, self.companions = main, tuple(companions)
        self.problem = main.problem
        for c in self.companions:
            if (c.problem.n_steps, c.problem.nu) != (main.problem.n_steps, main.problem.nu):
                raise ValueError(
                    f"companions: {c.problem.family_id} plans on a grid of {c.problem.n_steps} x {c.problem.nu}, "
                    f"{main.problem.family_id} on {main.problem.n_steps} x {main.problem.nu}"
                )

    def __call__(self, task: Task, *args, **kwargs) -> Plan:
        return self.main(task, *args, **kwargs)

    def plan_and_score(self, task: Task, others: list[Plan]) -> tuple[Plan, list[float]]:
        """The main operator's :meth:`OperatorPlanner.plan_and_score` (a replan without candidates;
        with candidates the controller calls :meth:`plan_candidates`)."""
        return self.main.plan_and_score(task, others)

    def plan_candidates(self, task: Task, others: list[Plan], variants) -> tuple[list[Plan], list[float]]:
        """The main operator's candidates, then each companion's (``extra["candidate"]`` numbers them
        on; a companion's plan also carries ``extra["view"]``, its index in ``[task, *variants]``, and
        ``extra["operator"]``, its family), and the costs J under the main problem of those plans and
        then of ``others``."""
        extra = []
        for c in self.companions:
            plans = (
                c.candidate_plans(task, variants)
                if hasattr(c, "candidate_plans")
                else c.plan_candidates(task, [], variants)[0]
            )
            for v, p in enumerate(plans):  # the companion's own new plans: labelled in place
                p.extra = {"view": v, "operator": c.problem.family_id}
            extra += plans
        plans, costs = self.main.plan_candidates(task, [*extra, *others], variants)
        n = len(plans)
        for i, p in enumerate(extra):
            p.extra = {**p.extra, "candidate": n + i}
        return plans + extra, costs


@functools.cache
def _plan_and_score_class():
    """The traced plan-and-score module's class (defined once torch is wanted)."""
    import torch

    class _PlanAndScore(torch.nn.Module):
        """featurize -> operator -> (plan, its states, J of it and of other plans) for one task."""

        def __init__(self, problem: Problem, operator, keys):
            super().__init__()
            self.problem, self.operator, self.keys = problem, operator, keys

        def forward(self, *args):
            from .operators import featurize

            env = dict(zip(self.keys, args[: len(self.keys)]))
            u_o, T_o = args[len(self.keys) :]
            u, T = self.operator(*featurize(self.problem, env))
            u_all, T_all = torch.cat([u, u_o]), torch.cat([T, T_o])
            n = u_all.shape[0]
            env_all = {k: v.expand(n, *v.shape[1:]) for k, v in env.items()}
            J, xs = self.problem.cost(env_all, u_all, T_all, return_states=True)
            return u, T, xs[0], J

    return _PlanAndScore


class NLPPlanner:
    """Plans from the casadi NLP (built once), optionally warm-started from a previous plan."""

    def __init__(self, problem: Problem, solver: str = "ipopt", **kwargs):
        self.problem = problem
        from .solvers import NLPSolver

        self.solver = NLPSolver(problem, solver, **kwargs)
        self.name = solver

    def __call__(self, task: Task, warm_start: Plan | None = None) -> Plan:
        return self.solver.solve(task, warm_start=warm_start)
