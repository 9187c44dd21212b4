"""Variants of ``nav-no-mpc`` built through the public door: the shipped operator's plan, refined.

docs/results.md ("What the operator executes") measured each on the selection seeds beside the
shipped controller, to close its pace gap to ``nav-nlp-mpc``; none was shipped. Each factory returns
a controller (:func:`nomj.api.nav_mpc` around a planner of the local problem), so that::

    nomj leaderboard --split selection --suites office-v1,crowd-v1 --controllers examples/nav_variants.py:blend --episodes 90 --workers 1 --out runs/sel/blend

runs it as a researcher's own planner is run. Every refinement scores its candidates with the
problem's one cost J (:meth:`nomj.problems.navigation.NavigationProblem.cost`) and follows the
cheapest, the operator's own plan among them: none makes the plan it refines worse under J.
``nlp_near_target`` measures the final approach's share of the gap: the NLP's plan there (docs/results.md,
The final approach and the closed loop).
"""

from __future__ import annotations

import numpy as np

from nomj.api import nav_mpc
from nomj.controllers.nav import NavOperatorPlanner
from nomj.operators import spline_basis
from nomj.plan import Plan


class Refined:
    """The shipped operator's planner, its plan refined by ``refine(problem, task, u, warm) -> [plans]``
    and the cheapest of the operator's plan and those followed."""

    def __init__(self, refine):
        self.base = NavOperatorPlanner.shipped()
        self.problem = self.base.problem
        self.refine = refine

    def __call__(self, task, warm_start=None):
        p, c = self.problem, self.problem.config
        u = np.asarray(self.base(task).controls, dtype=float)
        warm = None if warm_start is None else np.asarray(warm_start.controls, dtype=float).reshape(u.shape)
        options = [u] + [_clip(p, v) for v in self.refine(p, task, u, warm)]
        k = int(np.argmin(p.costs(task, options)))
        return Plan(options[k], p.rollout_plan(task, options[k]), c.horizon, source="operator" if k == 0 else "refined")


def _clip(p, plans):
    """``plans`` within the controls' bounds (the operator's ``tanh`` range, the NLP's box)."""
    bound = np.array([p.config.omega_max, p.config.accel_max])
    return np.clip(plans, -bound, bound)


def _blocks(n, spans, h):
    """Directions ``(K, n, 2)``: ``h[j]`` on control ``j`` over each step span."""
    out = []
    for j, hj in enumerate(h):
        for a, b in spans:
            d = np.zeros((n, 2))
            d[a:b, j] = hj
            out.append(d)
    return np.array(out)


def newton_polish(iterations: int = 1):
    """A diagonal Newton step on six block directions (ω and a over steps 0-5, 5-15, 15-30): central
    differences for each block's slope and curvature, the summed step at 1 and 1/2 (J ratio to the NLP
    on 400 held-out views: 1.053 -> 1.040 at one iteration)."""

    def refine(p, task, u, warm):
        D = _blocks(p.config.n_steps, ((0, 5), (5, 15), (15, 30)), (0.1, 0.2))
        out = []
        for _ in range(iterations):
            cand = _clip(p, np.concatenate([u[None], u[None] + D, u[None] - D]))
            J = p.costs(task, cand)
            k = len(D)
            slope, curv = (J[1 : k + 1] - J[k + 1 :]) / 2, J[1 : k + 1] + J[k + 1 :] - 2 * J[0]
            step = np.clip(np.where(curv > 1e-9, -slope / np.maximum(curv, 1e-9), 0.0), -2, 2)
            new = _clip(p, np.array([u + a * (step[:, None, None] * D).sum(0) for a in (1.0, 0.5)]))
            everything = [*cand, *new]
            u = everything[int(np.argmin(p.costs(task, everything)))]
            out.append(u)
        return out

    return refine


def gradient_polish(iterations: int = 2):
    """Steepest descent on J in the operator's own spline space (12 coefficients a control): a forward
    difference of each coefficient, a line search over six step lengths (1.053 -> 1.032 at two)."""

    def refine(p, task, u, warm):
        n = p.config.n_steps
        B = np.asarray(spline_basis(n, 12), dtype=float)
        D = np.zeros((2 * B.shape[1], n, 2))
        D[: B.shape[1], :, 0], D[B.shape[1] :, :, 1] = B.T, B.T
        out = []
        for _ in range(iterations):
            J = p.costs(task, np.concatenate([u[None], u[None] + 1e-3 * D]))
            g = (J[1:] - J[0]) / 1e-3
            if not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
                break
            d = -(g[:, None, None] * D).sum(0) / np.linalg.norm(g)
            tries = _clip(p, np.array([u + a * d for a in (0.02, 0.05, 0.1, 0.2, 0.4, 0.8)]))
            Jt = p.costs(task, tries)
            if Jt.min() >= J[0]:
                break
            u = tries[int(np.argmin(Jt))]
            out.append(u)
        return out

    return refine


def advanced(u, steps=(1, 2, 3)):
    """The plan run ``k`` steps early (its last control held): a plan that turns and speeds up late."""
    return [np.concatenate([u[k:], np.repeat(u[-1:], k, 0)]) for k in steps]


def _advance(p, task, u, warm):
    return advanced(u)


def _blend(p, task, u, warm):
    return [] if warm is None else [(1 - a) * u + a * warm for a in (0.25, 0.5, 0.75)]


def polish():
    """``nav-no-mpc`` with one diagonal Newton step on its plan."""
    return nav_mpc(Refined(newton_polish(1)))


def polish2():
    return nav_mpc(Refined(newton_polish(2)))


def advance():
    """... with its plan advanced by 1-3 steps among the candidates."""
    return nav_mpc(Refined(_advance))


def advance_gradient():
    """... with two steps of the gradient polish, then the advanced plans."""
    gradient = gradient_polish(2)

    def refine(p, task, u, warm):
        polished = gradient(p, task, u, warm)
        return [*polished, *advanced(polished[-1] if polished else u)]

    return nav_mpc(Refined(refine))


def blend():
    """... with its plan blended with the previous plan shifted (¼, ½, ¾): the NLP's warm start's
    consistency, amortized."""
    return nav_mpc(Refined(_blend))


def _newton_step():
    """One SQP real-time iteration of the NLP (:class:`nomj.solvers.NavNLPSolver`, ``rti``: one QP of
    casadi's ``sqpmethod``, exact Hessian, regularized) from the operator's plan: a Newton-type step in
    which the plan's turn and speed move together. The NLP is the process's shared one
    (:func:`nomj.solvers.shared_nav_solver`, every bucket built once), not one per episode."""

    def refine(p, task, u, warm):
        from nomj.solvers import shared_nav_solver

        try:
            plan = shared_nav_solver(p, "rti").solve(
                task, warm_start=Plan(u, p.rollout_plan(task, u), p.config.horizon)
            )
        except Exception:  # noqa: BLE001 - a failed QP leaves the operator's plan
            return []
        v = np.asarray(plan.controls, dtype=float)
        return [v] if np.all(np.isfinite(v)) else []

    return refine


def newton_step():
    """... with one SQP real-time iteration of the NLP from its plan (1.4 ms a replan more, on 400 views)."""
    return nav_mpc(Refined(_newton_step()))


def faster(v_ref: float = 1.3):
    """``nav-no-mpc`` at another speed reference (the shipped controllers' is 1.2 m/s)."""
    return nav_mpc(NavOperatorPlanner.shipped(), v_ref=float(v_ref))


def nlp_faster(v_ref: float = 1.3):
    """``nav-nlp-mpc`` at another speed reference: the same question asked of the NLP."""
    from nomj.controllers.nav import NavNLPPlanner

    return nav_mpc(NavNLPPlanner(), v_ref=float(v_ref))


class NearTarget:
    """The shipped operator's planner, and the NLP's (:class:`nomj.controllers.nav.NavNLPPlanner`, warm-started
    from the shifted plan) where the target lies in the window within ``within`` m of route: the cheaper
    of the two plans under J there, the operator's alone elsewhere. Not a navigation NO-MPC: a
    measurement of how much of the operator's pace gap the final approach holds."""

    def __init__(self, within: float = 2.5):
        from nomj.controllers.nav import NavNLPPlanner

        self.base = NavOperatorPlanner.shipped()
        self.problem = self.base.problem
        self.nlp = NavNLPPlanner(self.problem, parallel=False)
        self.within = float(within)

    def __call__(self, task, warm_start=None):
        plan = self.base(task)
        if task.goal is None or task.goal > self.within:
            return plan
        other = self.nlp(task, warm_start=warm_start)
        v = np.asarray(other.controls, dtype=float)
        if not getattr(other, "success", True) or not np.all(np.isfinite(v)):  # a failed solve: the operator's
            return plan
        J = self.problem.costs(task, [np.asarray(plan.controls, dtype=float), v])
        return other if J[1] < J[0] else plan


def nlp_near_target(within: float = 2.5):
    """``nav-no-mpc`` with the NLP's plan in the final approach (:class:`NearTarget`)."""
    return nav_mpc(NearTarget(within))


def checkpoint(path: str):
    """``nav-no-mpc`` with another operator checkpoint (a training run's ``nomj train nav-v1 --out``),
    the shipped controller otherwise: how a training run's candidate is measured beside the shipped one."""
    return nav_mpc(NavOperatorPlanner.from_checkpoint(path))
