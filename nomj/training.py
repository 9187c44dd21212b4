"""Self-supervised amortized training (paper Algorithm ``training``) and checkpoints.

The operator's controls are rolled out through the differentiable Euler dynamics of the problem,
the cost functional J is the loss, and Adam with step decay (Table ``hyper``) minimizes its mean
over a batch. No solver data is used.

A checkpoint is one ``torch.save`` file holding only plain data and tensors (so it loads with
``weights_only=True``): the weights, the operator's JSON constructor arguments, the family id, the
format version, the resolved problem and training configs, and the training metrics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

# the torch-free checkpoint helpers, re-exported (torch-free code imports them from nomj.checkpoint_arrays)
from .checkpoint_arrays import FORMAT_VERSION, check_meta, file_hash, read_payload, verify_file  # noqa: F401
from .operators import OperatorBase, build_operator, default_operator
from .problems import Problem, make_from_config
from .train_config import TrainConfig  # noqa: F401 (torch-free, for the CLI's parser)


def validation_seed(seed: int) -> int:
    """Held-out tasks never share a seed stream with training tasks."""
    return 1_000_003 + seed


def hypotheses_costs(problem: Problem, operator: OperatorBase, env: dict):
    """``(J, u)``: the cost ``(B, H)`` of each of a multiple-hypothesis operator's ``H`` plans
    (:class:`nomj.operators.NavOperator`'s ``hypotheses``; fixed-time families) on its task, and the
    plans ``(B, H, N, nu)``."""
    from .operators import featurize

    u = operator.forward_all(*featurize(problem, env))
    B, H = u.shape[:2]
    each = {k: v.repeat_interleave(H, 0) for k, v in env.items()}
    return problem.cost(each, u.reshape(B * H, *u.shape[2:]), None).view(B, H), u


def hypotheses_loss(J_all: torch.Tensor, reduce, weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss, J)`` of a batch's costs ``(B, K)``, every plan of every task (a multiple-hypothesis
    operator's, and its mirror images' with ``--mirror``): ``reduce`` (the batch loss of ``--loss``) of
    each task's cheapest, plus ``weight`` x the mean of log(1 + J) over all of them
    (:attr:`~nomj.train_config.TrainConfig.hypotheses_weight`); ``J`` the cheapest, ``(B,)``."""
    J = J_all.min(1).values
    return reduce(J) + weight * torch.log1p(J_all.clamp_min(-0.5)).mean(), J


def batch_cost(problem: Problem, operator: OperatorBase, env: dict, return_states: bool = False):
    """Per-task costs ``(B,)`` of the operator's plans, and the plans (and states). A multiple-hypothesis
    operator's cost is its cheapest plan's, the one its planner follows, and its plans those."""
    if getattr(operator, "hypotheses", 1) > 1:
        if return_states:
            raise ValueError("return_states: a multiple-hypothesis operator's states are not returned")
        J, u = hypotheses_costs(problem, operator, env)
        best = J.min(1)
        return best.values, (u[torch.arange(len(u)), best.indices], None)
    u, T = operator.plan(problem, env)
    if return_states:
        J, xs = problem.cost(env, u, T, return_states=True)
        return J, (u, T, xs)
    return problem.cost(env, u, T), (u, T)


def mirrored_env(problem: Problem, tasks, mirror) -> dict:
    """The tensors of ``tasks``' mirror images: ``mirror`` (the problem's symmetry on its arrays, e.g.
    :func:`nomj.controllers.nav.mirror_arrays`) applied to :meth:`~nomj.problems.base.Problem.arrays`."""
    return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in mirror(problem.arrays(tasks)).items()}


def mirror_min(J: torch.Tensor, problem: Problem, operator: OperatorBase, env_mirrored: dict | None) -> torch.Tensor:
    """Per-task costs ``(B,)``: ``J`` (of the operator's plans), or (``env_mirrored``) the smaller of
    those and of its plans for the mirror images, each on its own instance (:attr:`TrainConfig.mirror`):
    J of a mirror image's plan on the image is J of the plan mirrored back on the task, the planner's
    second candidate."""
    if env_mirrored is None:
        return J
    return torch.minimum(J, batch_cost(problem, operator, env_mirrored)[0])


def repose(
    problem: Problem, env: dict, state: torch.Tensor, u_last: torch.Tensor, elapsed: float
) -> tuple[dict, torch.Tensor]:
    """``(env', s0)``: the navigation batch ``env`` as its robots see it ``elapsed`` s later, at ``state``
    ``(B, 4)`` (the old robot frame's ``(x, y, φ, v)``, reached under the controls whose last is ``u_last``
    ``(B, 2)``), and the route's arc length ``s0`` ``(B,)`` the robot made good to get there: the next
    replan's instance, differentiably in ``state``. Everything is in the new robot frame: the walls
    translated in the map's axes, the walkers moved on their sensed velocities, the heading turned by
    ``φ`` — and the route **re-windowed** as the controller re-windows it
    (:func:`nomj.problems.navigation.route_window`): resampled at the window's spacing from the robot's
    foot on the old window's points, straight on past their end, a target in the window that much
    nearer. The route's pursuit (the operator's prior, ``guess``) is recomputed from the new pose in
    torch (:func:`pursuit_torch`), differentiably: the operator's plan is a correction of it, and with
    it detached (the first version) the loop's gradient in the first controls was off by up to 8×.

    Where it is not the controller's next instance (:meth:`nomj.controllers.nav.NavMPC._replan`): the
    speed reference is kept (the controller lowers it near the target); the route is not searched
    again (the controller re-routes every second, off the route, and near the target), so a corner is
    re-sampled from the window's chords (5 cm off at a right angle) and a route that turns past the
    window's end goes on straight; a target beyond the old window stays unknown; a robot past its
    target keeps a target at 0; and the walls and walkers are not re-selected by distance. Without the
    re-windowing (as :func:`nomj.eval.bench.nav.advanced` keeps the points), the window ahead shrank by
    what the loop drove, and the operator trained through it learned to slow down (docs/results.md, The
    final approach and the closed loop)."""
    x, y, ph, v = (state[:, i : i + 1] for i in range(4))  # (B, 1)
    cs, sn = torch.cos(ph), torch.sin(ph)

    def frame(px, py):  # old robot frame -> new: R(φ)ᵀ (p - (x, y))
        px, py = px - x, py - y
        return cs * px + sn * py, -sn * px + cs * py

    def turn(qx, qy):
        return cs * qx + sn * qy, -sn * qx + cs * qy

    out = dict(env)
    out["x0"] = torch.cat([torch.zeros_like(state[:, :3]), v], 1)
    out["u_prev"] = u_last
    route, s0 = _rewindow(torch.stack(frame(env["route"][..., 0], env["route"][..., 1]), -1), problem.config)
    out["route"] = route
    cum = torch.cat([torch.zeros_like(route[:, :1, 0]), torch.linalg.norm(route.diff(dim=1), dim=-1).cumsum(1)], 1)
    goal = (env["s_end"] - s0[:, None]).clamp_min(0.0)  # the target's arc length from the new foot (if flagged)
    out["route_s"] = torch.where(env["goal"] > 0, torch.minimum(cum, goal), cum)
    out["s_end"] = out["route_s"][:, -1:]
    ch, sh = env["rot"][..., 0], env["rot"][..., 1]  # (B, 1)
    out["rot"] = torch.stack([ch * cs - sh * sn, sh * cs + ch * sn], -1)
    mx, my = ch * x - sh * y, sh * x + ch * y  # the displacement in the map's axes
    out["box"] = env["box"] - torch.stack([mx, mx, my, my], -1)
    pc, pv = env["ped_c"], env["ped_v"]
    out["ped_c"] = torch.stack(frame(pc[..., 0] + pv[..., 0] * elapsed, pc[..., 1] + pv[..., 1] * elapsed), -1)
    out["ped_v"] = torch.stack(turn(pv[..., 0], pv[..., 1]), -1)
    target = torch.where(env["goal"] > 0, goal, torch.full_like(goal, -1.0))[:, 0]
    out["guess"] = pursuit_torch(problem, route, out["x0"], env["v_ref"][:, 0], target).to(env["guess"].dtype)
    return out, s0


def pursuit_torch(problem: Problem, routes, x0, v_ref, goal, lookahead: float = 1.0, gain: float = 2.0):
    """The route's pure pursuit (:func:`nomj.problems.navigation.route_controls` on the route itself, offset
    0), batched in torch and differentiable in its inputs: controls ``(B, N, 2)`` of ``routes``
    ``(B, K, 2)`` from ``x0`` ``(B, 4)`` at ``v_ref`` ``(B,)`` toward ``goal`` ``(B,)`` (an arc length, or
    < 0: no target in the window), step for step as the compiled loop
    (:func:`~nomj.problems.navigation._pursuit_loop`; tests/test_navigation.py checks the two agree)."""
    from .problems.navigation import SPEED_GAIN

    c = problem.config
    a, seg = routes[:, :-1], routes.diff(dim=1)  # (B, K-1, 2)
    l2 = (seg**2).sum(-1)
    cum = torch.cat([torch.zeros_like(l2[:, :1]), torch.sqrt(l2.clamp_min(1e-30)).cumsum(1)], 1)  # (B, K)
    rows, K = torch.arange(len(routes)), routes.shape[1]
    x, y, phi, v = (x0[:, i] for i in range(4))
    out = []
    for _ in range(c.n_steps):
        p = torch.stack([x, y], -1)[:, None]
        t = torch.where(l2 > 1e-18, ((p - a) * seg).sum(-1) / l2.clamp_min(1e-18), torch.zeros_like(l2)).clamp(0.0, 1.0)
        d = torch.linalg.norm(a + t[..., None] * seg - p, dim=-1)
        i = d.argmin(1)
        s0 = cum[rows, i] + t[rows, i] * (cum[rows, i + 1] - cum[rows, i])
        s = torch.minimum(s0 + lookahead, cum[:, -1])
        j = ((cum <= s[:, None]).sum(1) - 1).clamp(0, K - 2)
        span = cum[rows, j + 1] - cum[rows, j]
        w = torch.where(span > 1e-12, (s - cum[rows, j]) / span.clamp_min(1e-12), torch.zeros_like(span)).clamp(
            0.0, 1.0
        )
        tx = routes[rows, j, 0] + w * (routes[rows, j + 1, 0] - routes[rows, j, 0])
        ty = routes[rows, j, 1] + w * (routes[rows, j + 1, 1] - routes[rows, j, 1])
        err = torch.remainder(torch.atan2(ty - y, tx - x) - phi + math.pi, 2 * math.pi) - math.pi
        v_goal = v_ref * torch.cos(err).clamp_min(0.0)
        brake = torch.sqrt((2.0 * c.accel_max * 0.5 * (goal - s0).clamp_min(0.0)).clamp_min(1e-30))
        v_goal = torch.where(goal >= 0.0, torch.minimum(v_goal, brake), v_goal)
        om = (gain * err).clamp(-c.omega_max, c.omega_max)
        ac = (SPEED_GAIN * (v_goal - v)).clamp(-c.accel_max, c.accel_max)
        out.append(torch.stack([om, ac], -1))
        x, y, phi, v = x + c.dt * v * torch.cos(phi), y + c.dt * v * torch.sin(phi), phi + c.dt * om, v + c.dt * ac
    return torch.stack(out, 1)


def _rewindow(route: torch.Tensor, config) -> tuple[torch.Tensor, torch.Tensor]:
    """``(points, s0)``: the window's points ``(B, K, 2)`` of the polyline ``route`` (robot frame, the robot
    at the origin) resampled at ``config.route_spacing`` from the origin's foot on it, straight on along
    its last segment past its end (:func:`nomj.problems.navigation.route_window`'s rule), and the foot's
    arc length ``s0`` ``(B,)`` along ``route``; differentiable in the points (the foot's segment picked)."""
    last = route[:, -1] - route[:, -2]
    ahead = route[:, -1] + 100.0 * last / torch.linalg.norm(last, dim=-1, keepdim=True).clamp_min(1e-12)
    poly = torch.cat([route, ahead[:, None]], 1)  # (B, K + 1, 2): the straight continuation, far
    a, seg = poly[:, :-1], poly.diff(dim=1)
    l2 = (seg**2).sum(-1).clamp_min(1e-18)
    t = ((-a * seg).sum(-1) / l2).clamp(0.0, 1.0)
    k = torch.linalg.norm(a + t[..., None] * seg, dim=-1).argmin(1)  # (B,)
    length = l2.sqrt()
    cum = torch.cat([torch.zeros_like(length[:, :1]), length.cumsum(1)], 1)  # (B, K + 1)
    rows = torch.arange(len(route))
    s0 = cum[rows, k] + t[rows, k] * length[rows, k]
    s = s0[:, None] + torch.arange(route.shape[1], dtype=route.dtype) * config.route_spacing  # (B, K)
    j = (torch.searchsorted(cum.contiguous(), s.contiguous(), right=True) - 1).clamp(0, seg.shape[1] - 1)
    w = (s - cum.gather(1, j)) / length.gather(1, j)
    pick = j[..., None].expand(-1, -1, 2)
    return a.gather(1, pick) + w[..., None] * seg.gather(1, pick), s0


def closed_loop_costs(
    problem: Problem, operator: OperatorBase, env: dict, replans: int, steps: int = 1, first=None, detach: bool = False
) -> torch.Tensor:
    """Per-task cost ``(B,)`` of the operator inside its receding-horizon loop, on the analytic model:
    ``replans`` times, the planner's plan (its cheapest hypothesis) is followed for ``steps`` control
    periods and the instance re-posed there (:func:`repose`); the cost is what those periods cost (their
    running cost ``Δt L``) plus J of the last replan's plan, less the progress the periods made where no
    target is in the window (``w_progress`` per metre of route: the re-windowed window's end moved on with
    the robot, so J of the last plan no longer counts it; toward a target in the window it does), plus a
    constant (``w_progress · v_max`` per second of the loop) that keeps the sum where J is, ``--loss log``'s
    domain. Differentiable through the states reached, so a plan's first controls answer for the
    replans they lead to: the closed loop of differentiable predictive control (Drgoňa et al. 2022) on
    the paper's loss. It is not J: the horizon recedes with the loop (the last plan ends ``replans ·
    steps`` periods later), and the loop prices the operator's own next plans. ``first``, the
    ``(J, u)`` of :func:`batch_cost` on ``env`` where the caller has it, spares the first plan's pass.

    ``detach`` (:attr:`TrainConfig.closed_loop_detach`): the replans' controls are taken as constants, so
    the gradient reaches the first plan through the states the loop reached alone, as if each replan were
    optimal (the envelope theorem: then the cost-to-go's gradient in the state is J's at fixed controls).
    Attached, the gradient also carries how the operator's own next plans respond to the state; on the
    shipped operator's held-out views that term turned the loop's pull on the first acceleration from
    faster (detached, median -0.020 per m/s², J's own -0.008) to slower (+0.004), and every attached run
    slowed the operator. Detached, the operator cruised faster but braked early toward the target, where
    its plans are least exact and the envelope gradient (exact at optimal replans only) is furthest off
    (docs/results.md, The closed loop measured in full)."""
    from .problems.ops import TorchOps

    c = problem.config
    dt = c.dt
    t = torch.arange(steps, dtype=env["x0"].dtype) * dt
    total = torch.full_like(env["x0"][:, 0], c.w_progress * c.v_max * replans * steps * dt)
    for i in range(replans + 1):
        if i == 0 and first is not None:
            J, u = first
        elif i > 0 and detach:
            with torch.no_grad():
                u, T = batch_cost(problem, operator, env)[1][:2]
            J = problem.cost(env, u, T)
        else:
            J, (u, _) = batch_cost(problem, operator, env)
        if i == replans:
            return total + J
        xs = problem.dynamics.rollout(env["x0"], u[:, :steps], dt)
        before = torch.cat([env["u_prev"][:, None, :], u[:, : steps - 1]], 1)
        du = (u[:, :steps] - before) / dt
        total = total + dt * problem.stage(t, xs[:, :-1], u[:, :steps], du, env, TorchOps).sum(-1)
        free = 1.0 - env["goal"][:, 0]  # no target in the window: the progress the periods made, credited
        env, s0 = repose(problem, env, xs[:, -1], u[:, steps - 1], steps * dt)
        total = total - c.w_progress * s0 * free
    raise AssertionError("unreachable")


def restart_losses(problem: Problem, operator: OperatorBase, env: dict, plan, k: int):
    """Losses on plans restarted from the state ``x_k`` reached after k of the N steps of a plan.

    For the true solution operator of a free-terminal-time problem, Bellman's principle makes the
    plan from ``x_k`` the tail of the plan from ``x_0``: its terminal time is ``T(1 - k/N)`` and its
    first control is ``u_k``. The paper's operator is not trained for this, and inside MPC (which
    replans from exactly such states) a T that does not shrink stalls the robot short of the target.
    Returns ``(J of the restarted plans, consistency error)``, both ``(B,)``; the targets
    are detached so that the restarted plan moves toward the original one, not the reverse.
    """
    u, T, xs = plan
    n = u.shape[1]
    env2 = dict(env)
    env2["x0"] = xs[:, k].detach()
    u2, T2 = operator.plan(problem, env2)
    J2 = problem.cost(env2, u2, T2)
    t_err = (T2 - (T * (1.0 - k / n)).detach()) ** 2
    u_err = ((u2[:, 0] - u[:, k].detach()) ** 2).sum(-1) / 100.0
    return J2, t_err + u_err


class TeacherTerm:
    """Regression toward solver plans (``nomj dataset``) along their trajectories.

    ``mean_k |p_k - p*_k|² / length² + (log T - log T*)²``, where ``p_k`` are the positions of
    the operator's Euler rollout and ``p*_k`` those of the solver's plan at the same grid index
    (both have N steps of ``T/N``); ``length`` (default 0.05) sets the scale. States, not
    controls: a control error early in an open-loop plan compounds along the rollout (matching
    controls gave a worse held-out J than cost-only training; docs/results.md, Cost-only training),
    while the positions are what decides the homotopy class. Only converged solves with T*
    below 95 % of the largest T* of the set are kept. The term only steers early training into
    the solver's homotopy class (around the walls, not through them); its weight fades to 0 and
    the rest of training is the paper's cost J. On the delivery family it did not beat training
    on J alone; it is kept as a tool, not used for the shipped operators.
    """

    def __init__(self, problem: Problem, path, length: float = 0.05):
        from .dataset import load_dataset

        data = load_dataset(path, problem)
        keep = data["success"] & np.isfinite(data["cost"]) & (data["horizon"] > 0)
        if problem.free_time:
            keep &= data["horizon"] < 0.95 * float(data["horizon"].max())
        if not keep.any():
            raise ValueError(f"teacher {path}: no converged solves to learn from")
        idx = np.flatnonzero(keep)
        self.env = problem.tensors([data["tasks"][i] for i in idx])
        u = torch.as_tensor(data["controls"][idx], dtype=torch.float32)
        T = torch.as_tensor(data["horizon"][idx], dtype=torch.float32)
        with torch.no_grad():
            self.states = problem.rollout(self.env, u, T if problem.free_time else None)
        self.logT = torch.log(T)
        self.length, self.n, self.free_time = length, len(idx), problem.free_time
        self.pos = slice(0, min(2, problem.nx))

    def loss(self, problem: Problem, operator: OperatorBase, idx: torch.Tensor) -> torch.Tensor:
        env = {k: v[idx] for k, v in self.env.items()}
        u, T = operator.plan(problem, env)
        xs = problem.rollout(env, u, T)
        err = ((xs[..., self.pos] - self.states[idx][..., self.pos]) ** 2).sum(-1).mean(-1) / self.length**2
        if self.free_time and T is not None:
            err = err + (torch.log(T) - self.logT[idx]) ** 2
        return err.mean()


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------
def save_checkpoint(
    path,
    problem: Problem,
    operator: OperatorBase,
    train_config: TrainConfig | None = None,
    metrics: dict | None = None,
    optimizer=None,
    scheduler=None,
    step: int = 0,
    lineage: list | None = None,
):
    """Write a checkpoint (and ``<path>.json`` with everything but the weights). ``lineage``: the
    checkpoints it was initialized from, nearest first (``nomj train --init``), each with its step,
    weights' hash and configs."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format_version": FORMAT_VERSION,
        "family": problem.family_id,
        "problem_config": dataclasses.asdict(problem.config),
        "operator": operator.spec(),
        "train_config": dataclasses.asdict(train_config) if train_config else None,
        "metrics": metrics or {},
        "step": step,
        **({"lineage": lineage} if lineage else {}),
    }
    from .jsonio import dumps

    state = operator.state_dict()
    meta["weights_sha256"] = weights_hash(state)
    payload = {"meta_json": dumps(meta), "state_dict": state}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
        payload["scheduler"] = scheduler.state_dict() if scheduler is not None else None
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # never leave a half-written checkpoint behind
    from .jsonio import write_json

    write_json(path.with_suffix(path.suffix + ".json"), {**meta, "sha256": file_hash(path)})
    return path


def weights_hash(state_dict) -> str:
    """sha256 of a state dict's names, dtypes, shapes and bytes (in name order)."""
    import hashlib

    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def verify_checkpoint(path, meta: dict, state_dict) -> None:
    """Refuse a checkpoint whose weights or file are not the ones written: the hash of its weights
    inside it (``weights_sha256``) and, when its ``.json`` is beside it, the file's ``sha256``
    (:func:`nomj.checkpoint_arrays.verify_file`, which the torch-free reader shares)."""
    verify_file(path, meta, weights_hash(state_dict))


def stamp_checkpoint(path) -> dict:
    """Add the content hashes to a checkpoint written before nomj kept them (the weights are not
    changed); returns its meta."""
    path = Path(path)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    meta = json.loads(payload["meta_json"])
    meta["weights_sha256"] = weights_hash(payload["state_dict"])
    from .jsonio import dumps, write_json

    payload["meta_json"] = dumps(meta)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    side = path.with_suffix(path.suffix + ".json")
    old = json.loads(side.read_text()) if side.is_file() else {}
    write_json(
        side,
        {
            **old,
            **{k: v for k, v in meta.items() if k not in old},
            "weights_sha256": meta["weights_sha256"],
            "sha256": file_hash(path),
        },
    )
    return meta


def load_checkpoint(path, family: str | None = None):
    """Load a checkpoint safely (``weights_only=True``) and rebuild problem and operator.

    Args:
        path: checkpoint file.
        family: when given, the family the caller expects; a checkpoint of another family fails.

    Returns:
        ``(problem, operator, meta, payload)``; the operator is in eval mode.

    Raises:
        ValueError: wrong family or format version, naming both.
    """
    path = Path(path)
    payload, meta = read_payload(path, lambda p: torch.load(p, map_location="cpu", weights_only=True))
    verify_checkpoint(path, meta, payload["state_dict"])
    check_meta(path, meta, family)
    problem = make_from_config(meta["family"], meta["problem_config"])
    operator = build_operator(meta["operator"])
    try:
        operator.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        raise ValueError(
            f"checkpoint {path.name}: its weights do not fit its operator config: {str(exc).splitlines()[0]}"
        ) from exc
    operator.eval()
    return problem, operator, meta, payload


#: Shipped checkpoints, produced by the commands in README.md ("Shipped checkpoints").
# --------------------------------------------------------------------------------------------
# Training loop
# --------------------------------------------------------------------------------------------
def train(
    problem: Problem,
    config: TrainConfig,
    operator: OperatorBase | None = None,
    out: str | None = None,
    resume: str | None = None,
    callback=None,
    lineage: list | None = None,
    mirror=None,
) -> dict:
    """Algorithm ``training``: minimize the mean cost of the operator's plans.

    Args:
        problem: the family to train on.
        config: run settings.
        operator: the network (default: :func:`nomj.operators.default_operator`).
        out: checkpoint path; the best held-out checkpoint is kept there and ``<out>.last`` holds
            the latest state with optimizer, for ``resume``.
        resume: a ``.last`` checkpoint to continue from (same family).
        callback: ``callback(step, metrics)`` after each evaluation.
        lineage: the checkpoints the operator was initialized from (:func:`save_checkpoint`); a resumed
            run keeps its own.
        mirror: the problem's symmetry on its arrays (``arrays -> arrays``), required by
            :attr:`TrainConfig.mirror` (``nomj train`` passes the navigation MPC's
            :func:`~nomj.controllers.nav.mirror_arrays`).

    Returns:
        Metrics: held-out mean cost history, best cost, wall time, steps.
    """
    config.validate()
    if config.mirror and mirror is None:
        raise ValueError(f"mirror: {problem.family_id} has no mirror image to train on (navigation families do)")
    if config.closed_loop_replans and problem.task_type.kind != "navigation":
        raise ValueError(
            f"closed_loop_replans: {problem.family_id} is not a navigation family (the closed loop re-poses a "
            "robot-frame local problem)"
        )
    if (config.closed_loop_detach or config.closed_loop_away) and not config.closed_loop_replans:
        what = "closed_loop_detach" if config.closed_loop_detach else "closed_loop_away"
        raise ValueError(f"{what}: an option of the closed loop, which is off (set closed_loop_replans > 0)")
    if config.closed_loop_replans and config.mirror:
        raise ValueError(
            "closed_loop_replans: not with mirror (the loop follows the operator's direct plan, not the cheaper "
            "of its two passes)"
        )
    if config.closed_loop_replans and config.closed_loop_steps >= problem.n_steps:
        raise ValueError(
            f"closed_loop_steps: must be below the plan's {problem.n_steps} steps, got {config.closed_loop_steps}"
        )
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    start_step = 0
    optimizer_state = scheduler_state = None
    history: list[dict] = []
    if resume:
        problem, operator, meta, payload = load_checkpoint(resume, family=problem.family_id)
        operator.train()
        start_step = int(meta["step"])
        optimizer_state, scheduler_state = payload.get("optimizer"), payload.get("scheduler")
        history = meta.get("metrics", {}).get("history", [])
        lineage = meta.get("lineage", lineage)
        rng = np.random.default_rng([config.seed, start_step])
    operator = operator if operator is not None else default_operator(problem)
    operator.train()
    if getattr(operator, "hypotheses", 1) > 1 and (config.teacher or problem.free_time):
        what = "teacher" if config.teacher else "hypotheses"
        raise ValueError(
            f"{what}: a multiple-hypothesis operator trains on the min-loss of a fixed-time family alone "
            "(no teacher regression, no free-time restarts)"
        )

    train_tasks = problem.sample_tasks(config.n_train, config.seed) if config.n_train else None
    val_tasks = problem.sample_tasks(config.n_val, validation_seed(config.seed))
    views_info = {}
    # recorded views: trained on beside the sampled instances, each file's last views_val held out
    if config.views_file:
        from nomj.checkpoint_arrays import file_hash
        from nomj.train_config import views_paths
        from nomj.views import read_views

        # the checkpoint names the recorded views it learned from: each file, its hash, how they were recorded
        views_info = {"views": []}
        for path in views_paths(config.views_file):
            views_meta, views = read_views(path, "views_file")
            if len(views) <= config.views_val:
                raise ValueError(
                    f"views_file: {path} holds {len(views)} views, not more than views_val = {config.views_val}"
                )
            cut = len(views) - config.views_val
            train_tasks = (train_tasks or []) + views[:cut]
            val_tasks = val_tasks + views[cut:]
            views_info["views"].append(
                {
                    "path": path,
                    "sha256": file_hash(path),
                    "trained": cut,
                    "held_out": config.views_val,
                    "recorded": {k: v for k, v in views_meta.items() if k != "nomj_views"},
                }
            )
    n_train = len(train_tasks) if train_tasks else 0
    val_env = problem.tensors(val_tasks)
    train_env = problem.tensors(train_tasks) if train_tasks else None
    # the mirror images beside them (config.mirror): each task's loss is the cheaper of its two plans
    val_mirrored = mirrored_env(problem, val_tasks, mirror) if config.mirror else None
    train_mirrored = mirrored_env(problem, train_tasks, mirror) if config.mirror and train_tasks else None

    final_problem = problem
    target_sharpness = getattr(problem.config, "sharpness", None)

    annealed = bool(config.sharpness_start and target_sharpness is not None)

    def problem_at(step: int) -> Problem:
        """Continuation on the wall sharpness: soft walls first (their gradient reaches paths that
        cross them from far away), then the family's sharp walls."""
        if not annealed:
            return final_problem
        frac = min(1.0, step / max(1.0, config.anneal_fraction * config.steps))
        if frac >= 1.0:
            return final_problem
        lam = config.sharpness_start * (target_sharpness / config.sharpness_start) ** frac
        return type(final_problem)(final_problem.family_id, dataclasses.replace(final_problem.config, sharpness=lam))

    teacher = TeacherTerm(final_problem, config.teacher) if config.teacher else None
    teacher_steps = config.teacher_fraction * config.steps

    opt = torch.optim.Adam(operator.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=config.decay_steps, gamma=config.decay_rate)
    if optimizer_state is not None:
        opt.load_state_dict(optimizer_state)
        if scheduler_state is not None:
            sched.load_state_dict(scheduler_state)

    def reduce(J):
        """The batch loss of ``config.loss``: the mean of J, or of log(1 + J) (J >= 0 up to the soft
        projection's few hundredths; clamped there)."""
        return J.mean() if config.loss == "mean" else torch.log1p(J.clamp_min(-0.5)).mean()

    def evaluate() -> float:  # always on the family's own problem (final sharpness)
        """The held-out value of the loss trained: with the closed loop, its term as well (selecting on J
        alone would pick the step that moved least from the start)."""
        operator.eval()
        with torch.no_grad():
            J, (u, _) = batch_cost(final_problem, operator, val_env)
            value = reduce(mirror_min(J, final_problem, operator, val_mirrored))
            if config.closed_loop_replans:
                closed = closed_loop_costs(
                    final_problem,
                    operator,
                    val_env,
                    config.closed_loop_replans,
                    config.closed_loop_steps,
                    (J, u),
                    config.closed_loop_detach,
                )
                if config.closed_loop_away:
                    closed = closed[val_env["goal"][:, 0] <= 0]
                if len(closed):  # (away, and every held-out instance with its target in the window: J alone)
                    value = value + config.closed_loop_weight * reduce(closed)
        operator.train()
        return float(value)

    # what the held-out value measures: J, or J and the closed loop's term under these settings. A resumed
    # run's best is over the history entries that measured the same (a changed loop is not compared).
    objective = (
        None
        if not config.closed_loop_replans
        else [
            config.closed_loop_replans,
            config.closed_loop_steps,
            config.closed_loop_weight,
            config.closed_loop_detach,
            config.closed_loop_away,
        ]
    )
    best = min((h["val_cost"] for h in history if h.get("objective") == objective), default=float("inf"))
    t0 = time.perf_counter()
    if not history:  # the untrained operator's held-out cost, the baseline of the curve
        history.append(
            {
                "step": 0,
                "val_cost": evaluate(),
                "train_loss": None,
                "wall_s": 0.0,
                "lr": config.lr,
                "objective": objective,
            }
        )
    order = rng.permutation(n_train) if train_tasks else None
    cursor = 0
    bar = None
    if config.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=config.steps, initial=start_step, desc=f"train {problem.family_id}", unit="step", dynamic_ncols=True
        )
    loss_ema = None
    step = start_step
    for step in range(start_step + 1, config.steps + 1):
        if annealed and (step % 100 == 1 or step == start_step + 1):
            problem = problem_at(step)
        if train_env is not None:
            if cursor + config.batch_size > n_train:  # new epoch: reshuffle Γ
                order, cursor = rng.permutation(n_train), 0
            idx = torch.as_tensor(order[cursor : cursor + config.batch_size])
            cursor += config.batch_size
            env = {k: v[idx] for k, v in train_env.items()}
            env_mirrored = {k: v[idx] for k, v in train_mirrored.items()} if train_mirrored else None
        else:
            tasks = [problem.sample(rng) for _ in range(config.batch_size)]
            env = problem.tensors(tasks)
            env_mirrored = mirrored_env(problem, tasks, mirror) if config.mirror else None
        restart = problem.free_time and (config.consistency_weight > 0 or config.restart_weight > 0)
        if getattr(operator, "hypotheses", 1) > 1:  # each task's cheapest plan, and the others a little
            J_all = hypotheses_costs(problem, operator, env)[0]
            if env_mirrored is not None:
                J_all = torch.cat([J_all, hypotheses_costs(problem, operator, env_mirrored)[0]], 1)
            loss, J = hypotheses_loss(J_all, reduce, config.hypotheses_weight)
        else:
            J, plan = batch_cost(problem, operator, env, return_states=restart)
            J = mirror_min(J, problem, operator, env_mirrored)
            loss = reduce(J)
        if config.closed_loop_replans:  # (not with mirror: J is then the direct plan's, the loop's first)
            first = (J, plan[0]) if getattr(operator, "hypotheses", 1) == 1 else None
            closed = closed_loop_costs(
                problem,
                operator,
                env,
                config.closed_loop_replans,
                config.closed_loop_steps,
                first=first,
                detach=config.closed_loop_detach,
            )
            if config.closed_loop_away:
                closed = closed[env["goal"][:, 0] <= 0]
            if len(closed):
                loss = loss + config.closed_loop_weight * reduce(closed)
        if restart:
            k = int(rng.integers(1, max(2, (3 * problem.n_steps) // 4)))
            J2, consistency = restart_losses(problem, operator, env, plan, k)
            loss = loss + config.restart_weight * J2.mean() + config.consistency_weight * consistency.mean()
        w_teacher = config.teacher_weight * max(0.0, 1.0 - step / teacher_steps) if teacher and teacher_steps else 0.0
        if w_teacher > 0:
            idx = torch.as_tensor(rng.integers(0, teacher.n, config.batch_size))
            loss = loss + w_teacher * teacher.loss(problem, operator, idx)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training diverged at step {step}: loss {float(loss)}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip:
            torch.nn.utils.clip_grad_norm_(operator.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        lv = loss.item()
        loss_ema = lv if loss_ema is None else 0.95 * loss_ema + 0.05 * lv
        out_of_time = config.time_budget_s and time.perf_counter() - t0 > config.time_budget_s
        if step % config.eval_every == 0 or step == config.steps or out_of_time:
            val = evaluate()
            history.append(
                {
                    "step": step,
                    "val_cost": val,
                    "train_loss": loss_ema,
                    "wall_s": time.perf_counter() - t0,
                    "lr": sched.get_last_lr()[0],
                    "objective": objective,
                }
            )
            metrics = {"history": history, "best_val_cost": min(best, val), "steps": step, **views_info}
            annealing = annealed and problem is not final_problem
            if out and val < best and not annealing:
                save_checkpoint(out, final_problem, operator, config, metrics, step=step, lineage=lineage)
            if not annealing:
                best = min(best, val)
            if out:
                save_checkpoint(
                    str(out) + ".last", final_problem, operator, config, metrics, opt, sched, step, lineage=lineage
                )
            if bar is not None:
                bar.set_postfix(loss=f"{loss_ema:.4g}", val=f"{val:.4g}", best=f"{best:.4g}")
            if callback:
                callback(step, metrics)
        if bar is not None:
            bar.update(1)
            if step % 10 == 0:
                bar.set_postfix(loss=f"{loss_ema:.4g}", best=f"{best:.4g}")
        if out_of_time:
            break
    if bar is not None:
        bar.close()
    operator.eval()
    return {
        "history": history,
        "best_val_cost": best,
        "steps": step,
        "wall_s": time.perf_counter() - t0,
        "operator": operator,
    }
