"""A user's planner of the navigation problem, plugged into nomj's navigation MPC through the public door.

The planner is random shooting in its simplest form, on the local problem's route (the robot's
frame, SI): pure pursuit of the route shifted sideways by each of seven offsets, at two speeds,
fourteen plans scored in one batched call of the family's cost J (``nomj.problems.make("nav-v1")``,
the number the operator is trained on and the NLP minimizes), the cheapest returned.
``nomj.api.nav_mpc`` runs it every 0.1 s, keeps the cheapest of its plan and the controller's own
candidates under the same J, and tracks the result — the terms on which ``nav-no-mpc`` (the
operator) and ``nav-nlp-mpc`` (the NLP) are measured. Run it::

    nomj suite run static-v1 --controllers examples/nav_pursuit.py:controller --episodes 10
"""

from __future__ import annotations

import numpy as np

from nomj.api import nav_mpc
from nomj.plan import Plan
from nomj.problems import make

PROBLEM = make("nav-v1")
N, DT = PROBLEM.config.n_steps, PROBLEM.config.dt
OFFSETS = (-1.2, -0.8, -0.4, 0.0, 0.4, 0.8, 1.2)  # m, sideways from the route
SPEEDS = (0.5, 1.0)  # x the speed reference


def pursue(task, offset: float, speed: float) -> np.ndarray:
    """Controls ``(N, 2)`` of ``(ω, a)`` pursuing the route shifted ``offset`` m to its left at ``speed`` m/s."""
    route = np.asarray(task.route, dtype=float)
    tangent = np.gradient(route, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.maximum(np.hypot(*tangent.T), 1e-9)[:, None]
    path = route + offset * np.minimum(np.arange(len(route)) / 3.0, 1.0)[:, None] * normal  # eased in
    x, y, phi, v = task.x0
    u = np.zeros((N, 2))
    for k in range(N):
        j = min(int(np.argmin(np.hypot(path[:, 0] - x, path[:, 1] - y))) + 3, len(path) - 1)  # ~1 m ahead
        err = (np.arctan2(path[j, 1] - y, path[j, 0] - x) - phi + np.pi) % (2 * np.pi) - np.pi
        u[k] = np.clip(2.0 * err, -2.0, 2.0), np.clip((speed * max(np.cos(err), 0.0) - v) / DT, -2.0, 2.0)
        x, y, phi, v = x + DT * v * np.cos(phi), y + DT * v * np.sin(phi), phi + DT * u[k, 0], v + DT * u[k, 1]
    return u


def shooting_planner(task, warm_start=None) -> Plan:
    """The cheapest under J of the pursuits of :data:`OFFSETS` x :data:`SPEEDS` (robot frame, SI)."""
    options = [pursue(task, o, s * task.v_ref) for o in OFFSETS for s in SPEEDS]
    costs = PROBLEM.costs(task, options)
    u = options[int(np.argmin(costs))]
    return Plan(u, PROBLEM.rollout_plan(task, u), N * DT, cost=float(costs.min()), source="shooting")


def controller():
    """The navigation MPC around :func:`shooting_planner` (what ``--controllers`` builds)."""
    return nav_mpc(shooting_planner)
