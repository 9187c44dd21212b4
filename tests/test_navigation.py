"""The navigation formulation (nomj.problems.navigation): one cost in three backends, the frames, the
route window, the NLP, and the navigation MPC through the public door."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nomj.problems import make
from nomj.problems.navigation import NavConfig, local_instance, plan_to_map, plan_to_robot, route_window
from nomj.problems.ops import NumpyOps
from nomj.problems.tasks import Bump, NavTask, task_from_dict
from nomj.units import DEFAULT_UNITS

STRAIGHT = tuple((0.35 * i, 0.0) for i in range(16))


@pytest.fixture(scope="module")
def problem():
    return make("nav-v1")


@pytest.fixture(scope="module")
def nlp(problem):
    from nomj.solvers import NavNLPSolver

    return NavNLPSolver(problem)


def test_one_cost_in_torch_numpy_and_casadi(problem):
    tasks = problem.sample_tasks(12, seed=3)
    assert any(t.goal is not None for t in tasks) and any(t.goal is None for t in tasks)
    assert any(t.bumps for t in tasks) and any(t.boxes for t in tasks)
    env = problem.arrays(tasks)
    u = np.random.default_rng(1).normal(size=(12, problem.n_steps, 2))
    j_numpy = problem.cost(env, u)
    j_torch = problem.cost(problem.tensors(tasks, dtype=torch.float64), torch.tensor(u)).numpy()
    f = problem.casadi_cost_function(env)
    keys = list(problem.casadi_env(env))
    j_casadi = [float(f(u[i].T, 0, *[problem.casadi_env_values(env, i)[k] for k in keys])[0]) for i in range(12)]
    np.testing.assert_allclose(j_torch, j_numpy, rtol=1e-12)
    np.testing.assert_allclose(j_casadi, j_numpy, rtol=1e-10)


def test_the_barriers_measure_distances(problem):
    c = problem.config
    wall = (1.0, 2.0, -1.0, 1.0)  # its face 1 m ahead of the robot
    task = NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, boxes=(wall,))
    env = problem.arrays([task])
    rho = c.robot_radius + c.wall_margin
    for d, expected in ((1.0, 0.0), (rho - 0.05, c.w_wall * 0.05**2), (c.robot_radius, None)):
        x = np.array([[[1.0 - d, 0.0, 0.0, 0.0]]])
        b = np.asarray(problem.barrier(np.zeros((1,)), x, env, NumpyOps)).item()
        if expected is None:  # touching: the contact zone's weight on top of the berth's
            assert b > c.w_contact * c.contact_margin**2
        else:
            assert b == pytest.approx(expected, rel=1e-3, abs=1e-9)
    # the heading turns the robot frame into the map's axes: the same wall straight behind a robot turned by π
    turned = NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, boxes=((-2.0, -1.0, -1.0, 1.0),), heading=math.pi)
    env2 = problem.arrays([turned])
    x = np.array([[[1.0 - rho + 0.05, 0.0, 0.0, 0.0]]])
    assert np.asarray(problem.barrier(np.zeros((1,)), x, env2, NumpyOps)).item() == pytest.approx(
        c.w_wall * 0.05**2, rel=1e-3
    )


def test_tasks_validate_and_round_trip():
    t = NavTask(
        x0=(0, 0, 0, 0.5), route=STRAIGHT, boxes=((1, 2, -1, 1),), bumps=(Bump((1.0, 0.5), 0.2, 1.0, (0.1, 0)),)
    )
    assert task_from_dict(t.to_dict()) == t
    with pytest.raises(ValueError, match=r"boxes\[0\]"):
        NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, boxes=((2, 1, -1, 1),))
    with pytest.raises(ValueError, match="v_ref"):
        NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, v_ref=-1.0)
    with pytest.raises(ValueError, match="route"):
        NavTask(x0=(0, 0, 0, 0), route=())
    with pytest.raises(ValueError, match="berth"):
        NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, berth=math.nan)
    with pytest.raises(ValueError, match="w_ped"):
        NavConfig(w_ped=-1.0)
    bad = list(STRAIGHT)
    bad[3] = (1.0, math.nan)
    with pytest.raises(ValueError, match=r"route\[3\]: must be finite"):
        NavTask(x0=(0, 0, 0, 0), route=tuple(bad))
    with pytest.raises(ValueError, match=r"route\[1\]: expected length 2"):
        NavTask(x0=(0, 0, 0, 0), route=((0, 0), (1, 0, 0)))
    with pytest.raises(ValueError, match=r"boxes\[1\]: expected length 4"):
        NavTask(x0=(0, 0, 0, 0), route=STRAIGHT, boxes=((1, 2, -1, 1), (1, 2, 3)))
    assert NavTask(x0=(0, 0, 0, 0), route=[[0, 0], [1, 0]]).route == ((0.0, 0.0), (1.0, 0.0))


def test_the_last_tasks_arrays_are_kept_and_handed_out_as_copies(problem):
    a, b = problem.sample_tasks(2, seed=4)
    env = problem.arrays([a])
    env["route"][:] = 99.0  # a caller that writes into its batch does not write into the next one's
    again = problem.arrays([a])
    assert not np.allclose(again["route"], 99.0)
    fresh = problem._arrays([a])
    assert all(np.array_equal(again[k], fresh[k]) for k in fresh)
    assert not np.array_equal(problem.arrays([b])["route"], again["route"])


def test_route_window_resamples_and_goes_on_past_the_end():
    c = NavConfig()
    route = np.array([[0.1, 0.1], [0.3, 0.1], [0.3, 0.2]])  # paper units: 2 m east, then 1 m north
    pts, left = route_window(route, (0.1, 0.12), c, 10.0)
    assert left == pytest.approx(3.0)
    steps = np.hypot(*np.diff(pts, axis=0).T) * 10
    assert np.all(steps <= c.route_spacing + 1e-9) and steps[0] == pytest.approx(c.route_spacing)
    assert pts[-1, 1] > 0.2 + 0.1  # straight on north beyond the route's end
    task = local_instance(c, (0.1, 0.12, math.pi / 2, 0.0), route, ())
    assert task.goal == pytest.approx(3.0)  # in the window: the plan stops at the target
    assert task.route[1][1] < 0  # east is to the right of a robot heading north


def test_frames_are_inverse_and_rotate_velocities():
    c = NavConfig()
    pose = (0.4, 0.6, 0.7)
    ped = Bump((0.45, 0.6), 0.02, 1.0, (0.0, 1.0))  # 0.5 m east of the robot, walking north at 0.5 m/s
    task = local_instance(c, (*pose, 0.0), np.array([[0.4, 0.6], [0.9, 0.6]]), (), (ped,))
    b = task.bumps[0]
    east = np.array([math.cos(-0.7), math.sin(-0.7)]) * 0.5
    np.testing.assert_allclose(b.center, east, atol=1e-12)
    np.testing.assert_allclose(b.velocity, np.array([math.sin(0.7), math.cos(0.7)]) * 0.5, atol=1e-12)
    assert b.disc_radius == pytest.approx(0.3)
    states = np.random.default_rng(0).normal(size=(31, 4))
    controls = np.random.default_rng(1).normal(size=(30, 2))
    s2, c2 = plan_to_robot(*plan_to_map(states, controls, pose, DEFAULT_UNITS), pose, DEFAULT_UNITS)
    np.testing.assert_allclose(s2, states, atol=1e-12)
    np.testing.assert_allclose(c2, controls, atol=1e-12)


def test_nlp_drives_the_route_and_passes_a_pedestrian(problem, nlp):
    c = problem.config
    free = nlp.solve(NavTask(x0=(0, 0, 0, 0.0), route=STRAIGHT, v_ref=1.2))
    assert free.success and free.states[-1, 0] > 2.5  # under way along +x
    assert abs(free.states[-1, 1]) < 0.05
    ped = Bump((2.0, 0.0), 0.2, 1.0, (0.0, 0.0))  # standing on the route 2 m ahead
    task = NavTask(x0=(0, 0, 0, 1.0), route=STRAIGHT, bumps=(ped,), v_ref=1.2)
    plan = nlp.solve(task)
    gap = np.hypot(plan.states[:, 0] - 2.0, plan.states[:, 1]).min() - ped.disc_radius - c.robot_radius
    assert plan.success and gap > 0.1 and plan.states[-1, 0] > 2.5  # round it, not stopped before it
    from nomj.problems.navigation import route_controls

    assert plan.cost < problem.costs(task, [route_controls(problem, task)])[0]  # better than its guess
    warm = nlp.solve(task, warm_start=plan)
    assert warm.iterations < plan.iterations and warm.cost <= plan.cost + 1e-6


def test_nav_mpc_through_the_public_door_survives_a_failing_planner():
    from nomj.api import TaskInfo, nav_mpc, robot_limits
    from nomj.api.types import Observation
    from nomj.problems.tasks import DeliveryTask

    calls = []

    def planner(task, warm_start=None):
        calls.append(task)
        if len(calls) % 2:
            raise RuntimeError("a user's bug")
        return type("P", (), {"controls": np.full((30, 2), np.nan), "success": True})()

    ctl = nav_mpc(planner)
    room = DeliveryTask((0.2, 0.5, 0.0, 0.0), (0.8, 0.5, 0.0, 0.0))
    ctl.reset(TaskInfo("delivery-onpath-v2", room, "radius", 0.15, robot_limits()))
    state = np.array([0.2, 0.5, 0.0, 0.0])
    for k in range(6):
        obs = Observation(k * 0.05, state, DEFAULT_UNITS.state_to_si(state), np.array(room.target), (), ())
        action = ctl.act(obs)
        assert np.all(np.isfinite(action.wheel_speeds))
    assert ctl.failures == 3 and len(calls) == 3
    assert action.wheel_speeds.sum() > 0  # the route's pursuit candidate drives on
    seen = []
    ctl = nav_mpc(lambda task: seen.append(task.v_ref) or (_ for _ in ()).throw(ValueError("no plan")))
    ctl.reset(TaskInfo("delivery-onpath-v2", room, "radius", 0.15, robot_limits()))
    ctl.act(Observation(0.0, state, DEFAULT_UNITS.state_to_si(state), np.array(room.target), (), ()))
    assert seen and ctl.failures == 1  # a planner without warm_start is called as planner(task)


def test_near_the_target_the_speed_reference_lets_the_robot_turn_into_it():
    """The robot orbited a target beside it: the speed reference near the target is at most the speed at
    which its turning circle reaches it (half the turn-rate bound over the curvature 2 sin|e| / d), and the
    route starts from the robot at every replan there."""
    from nomj.api import TaskInfo, nav_mpc, robot_limits
    from nomj.api.types import Observation
    from nomj.problems.tasks import DeliveryTask

    room = DeliveryTask((0.2, 0.5, 0.0, 0.0), (0.8, 0.5, 0.0, 0.0))
    seen = []

    def planner(task, warm_start=None):
        seen.append(task)
        return type("P", (), {"controls": np.zeros((30, 2)), "success": True})()

    def first_task(state, t=0.0, ctl=None):
        if ctl is None:
            ctl = nav_mpc(planner)
            ctl.reset(TaskInfo("delivery-onpath-v2", room, "radius", 0.15, robot_limits()))
        state = np.asarray(state, dtype=float)
        ctl.act(Observation(t, state, DEFAULT_UNITS.state_to_si(state), np.array(room.target), (), ()))
        return seen[-1], ctl

    omega_max = make("nav-v1").config.omega_max
    ahead, _ = first_task((0.76, 0.5, 0.0, 0.03))  # 0.4 m straight ahead: the approach speed's floor
    assert ahead.v_ref == pytest.approx(0.4)
    beside, ctl = first_task((0.8, 0.46, 0.0, 0.03))  # 0.4 m at 90°: a circle of radius 0.2 m
    assert beside.v_ref == pytest.approx(0.5 * omega_max * 0.4 / 2.0)
    behind, _ = first_task((0.84, 0.5, 0.0, 0.03))  # behind: the tightest circle, the same cap
    assert behind.v_ref == pytest.approx(0.5 * omega_max * 0.4 / 2.0)
    at_45, _ = first_task((0.8 - 0.04 / math.sqrt(2), 0.5 - 0.04 / math.sqrt(2), 0.0, 0.03))
    assert at_45.v_ref == pytest.approx(0.5 * omega_max * 0.4 / (2.0 * math.sin(math.pi / 4)))  # below the floor
    far, _ = first_task((0.5, 0.46, 0.0, 0.03))  # 3 m away: no cap (the room's reference)
    assert far.v_ref > 0.4
    # moved 5 cm within the second that the route is kept elsewhere: near the target it starts from the robot
    first_task((0.8, 0.465, 0.3, 0.03), t=0.1, ctl=ctl)
    assert np.allclose(ctl.route[0], (0.8, 0.465))


@pytest.mark.parametrize("controller", ["nav-nlp-mpc"])
def test_navigation_mpc_reaches_the_target_in_the_room(controller):
    from nomj.eval.board.suites import get
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    spec = get("static-v1").spec(EpisodeSpec(), controller=controller, seed=4000)
    r = run(spec, progress=False, write=False)
    assert r.metrics["success"], r.metrics.get("termination")
    assert r.metrics["time_to_goal_s"] < 16.0  # under way at ~0.9 m/s, not creeping (route pursuit: 16 s)


def test_the_numpy_forward_pass_is_the_operator(problem):
    from nomj.controllers.nav import NavOperatorPlanner
    from nomj.operators import default_operator

    torch.manual_seed(0)
    op = default_operator(problem)
    with torch.no_grad():  # weights away from the initialization: the prior's correction is not ~0
        for p in op.head.parameters():
            p.mul_(3.0)
    slow, fast = NavOperatorPlanner(problem, op, fast=False), NavOperatorPlanner(problem, op)
    tasks = problem.sample_tasks(6, seed=9) + [NavTask(x0=(0, 0, 0, 0.5), route=STRAIGHT)]  # and one with no obstacle
    for t in tasks:
        a, b = slow(t).controls, fast(t).controls
        assert np.abs(a - b).max() < 1e-4 and np.abs(a).max() > 0.1


def test_the_spline_operator_is_smooth_and_starts_from_the_projection(problem):
    from nomj.controllers.nav import NavOperatorPlanner
    from nomj.operators import default_operator, spline_basis, with_basis

    B = spline_basis(30, 12)
    assert B.shape == (30, 12) and np.allclose(B.sum(1), 1.0) and (B >= -1e-12).all()
    assert np.allclose(B[0], np.eye(12)[0]) and np.allclose(B[-1], np.eye(12)[-1])
    Pi = torch.from_numpy(B @ np.linalg.pinv(B))
    tasks = problem.sample_tasks(6, seed=9)
    feats = [torch.from_numpy(a.astype(np.float32)) for a in problem.features(problem.arrays(tasks))]
    torch.manual_seed(0)
    # the head: the new one is the least-squares fit of the old (no prior here: the head alone)
    bare = default_operator(problem, residual=False)
    with torch.no_grad():
        old, new = bare(*feats)[0].double(), with_basis(bare, 12)(*feats)[0].double()
    b = bare.bounds.double()
    assert (old / b).abs().max() < 0.9  # tanh is inverted exactly below
    expect = torch.tanh(Pi @ torch.atanh(old / b)) * b
    assert torch.allclose(new, expect, atol=1e-5)
    rough = lambda u: (u.diff(dim=1) ** 2).sum((1, 2))  # noqa: E731
    assert (rough(new) < rough(old)).all()  # the projection removes the step-to-step jitter
    # the prior enters projected: with a zero head the plan is the projected pursuit
    op = default_operator(problem)
    spl = with_basis(op, 12)
    with torch.no_grad():
        for p in spl.head[-1].parameters():
            p.zero_()
        out = spl(*feats)[0].double()
    prior = feats[2][:, -60:].view(-1, 30, 2).double() / b
    assert torch.allclose(out, torch.tanh(Pi @ torch.atanh(prior.clamp(-0.999, 0.999))) * b, atol=1e-4)
    with torch.no_grad():  # and a head that does something, for the fast path below
        for p in spl.head.parameters():
            p.mul_(3.0)
    slow, fast = NavOperatorPlanner(problem, spl, fast=False), NavOperatorPlanner(problem, spl)
    for t in tasks:
        assert np.abs(slow(t).controls - fast(t).controls).max() < 1e-4
    with pytest.raises(ValueError, match="basis"):
        with_basis(spl, 8)
    with pytest.raises(ValueError, match="basis"):
        default_operator(problem, basis=1)


def test_the_nlp_sizes_its_slots_to_the_task_with_the_same_cost(problem, nlp):
    from nomj.solvers import NavNLPSolver

    full = NavNLPSolver(problem)
    full.buckets = ((problem.config.max_walls,), (problem.config.max_peds,))  # one NLP, every slot
    ped = Bump((2.0, 0.1), 0.2, 1.0, (-0.3, 0.0))
    wall = (1.0, 4.0, 0.6, 0.9)
    task = NavTask(x0=(0, 0, 0, 0.8), route=STRAIGHT, bumps=(ped,), boxes=(wall,), v_ref=1.2)
    assert nlp._bucket(task) == (4, 4) and full._bucket(task) == (16, 12)
    assert len(nlp.parameters(task)) < len(full.parameters(task))
    a, b = nlp.solve(task), full.solve(task)
    assert a.success and b.success
    assert a.cost == pytest.approx(b.cost, rel=1e-6) and np.abs(a.controls - b.controls).max() < 1e-4
    many = problem.sample_tasks(40, seed=5)
    crowded = next(t for t in many if len(t.bumps) > 8)
    assert nlp._bucket(crowded)[1] == 12 and nlp.solve(crowded).success


def test_the_bench_advances_an_instance_along_its_plan(problem, nlp):
    from nomj.eval.bench.nav import advanced

    ped = Bump((3.0, 0.5), 0.2, 1.0, (-0.5, 0.2))
    task = NavTask(x0=(0, 0, 0, 1.0), route=STRAIGHT, bumps=(ped,), boxes=((1.0, 4.0, 1.0, 1.3),), heading=0.4)
    plan = nlp.solve(task)
    nxt, u = advanced(task, plan, steps=3)
    assert nxt.u_prev == tuple(plan.controls[2]) and nxt.x0[3] == pytest.approx(plan.states[3, 3])
    # the rest of the plan, seen from where it has taken the robot, is the shifted plan's rollout
    x, y, phi = plan.states[3, :3]
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    ahead = (plan.states[3:, :2] - (x, y)) @ R
    np.testing.assert_allclose(problem.rollout_plan(nxt, u)[: len(ahead), :2], ahead, atol=1e-9)
    # the walker and the wall stay where they are in the map (the wall in the map's axes, translated)
    walker = np.array(ped.center) + 0.3 * np.array(ped.velocity)
    np.testing.assert_allclose(nxt.bumps[0].center, (walker - (x, y)) @ R, atol=1e-9)
    shift = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]]) @ (x, y)
    np.testing.assert_allclose(nxt.boxes[0], np.array(task.boxes[0]) - np.repeat(shift, 2), atol=1e-9)
    assert nxt.heading == pytest.approx(0.4 + phi)


class _FixedPlan:
    """An operator stub whose plan is ``u`` whatever the instance (the closed loop's accounting, alone)."""

    def __init__(self, u):
        self.u, self.calls = u, 0

    def plan(self, problem, env):
        self.calls += 1
        return self.u, None


def _rewindowed(problem, task):
    """``(task', s0)``: ``task`` with its route re-windowed from the robot (the origin) by the controller's
    own :func:`~nomj.problems.navigation.route_window` on its points, a target in it that much nearer,
    and the arc length ``s0`` made good along the old points."""
    import dataclasses

    r = np.asarray(task.route, dtype=float)
    pts, left = route_window(r, (0.0, 0.0), problem.config, 1.0)
    s0 = float(np.hypot(*np.diff(r, axis=0).T).sum()) - left
    goal = None if task.goal is None else max(task.goal - s0, 0.0)
    return dataclasses.replace(task, route=tuple(map(tuple, pts)), goal=goal), s0


def _closed_loop_reference(problem, tasks, u, replans):
    """:func:`nomj.training.closed_loop_costs` of a fixed plan, per task in numpy: the bench's
    :func:`~nomj.eval.bench.nav.advanced` re-poses, :func:`_rewindowed` re-windows, the problem's stage
    and J price, the progress made is credited where no target is in the window."""
    from nomj.eval.bench.nav import advanced
    from nomj.plan import Plan

    c, out = problem.config, []
    for task, ui in zip(tasks, u):
        total = c.w_progress * c.v_max * replans * c.dt
        for _ in range(replans):
            env = problem.arrays([task])
            x = problem.rollout_plan(task, ui)[None, :1]
            du = (ui[None, :1] - env["u_prev"][:, None]) / c.dt
            total += c.dt * problem.stage(np.zeros(1), x, ui[None, :1], du, env, NumpyOps).sum()
            free = task.goal is None
            task, s0 = _rewindowed(problem, advanced(task, Plan(ui, problem.rollout_plan(task, ui), c.horizon))[0])
            total -= c.w_progress * s0 * free
        out.append(total + problem.costs(task, [ui])[0])
    return np.array(out)


class _Still:
    """An operator stub that plans no control at all: the robot cruises at the speed it has."""

    def plan(self, problem, env):
        return torch.zeros(len(env["x0"]), problem.n_steps, 2, dtype=env["x0"].dtype), None


class _Lead:
    """The shipped operator, its first plan's first acceleration shifted by ``shift`` ``(B,)``."""

    def __init__(self, operator, shift):
        self.operator, self.shift, self.first = operator, shift, True

    def plan(self, problem, env):
        u, T = self.operator.plan(problem, env)
        if self.first:
            self.first = False
            u = u.clone()
            u[:, 0, 1] = u[:, 0, 1] + self.shift
        return u, T


def test_the_closed_loop_reposes_as_the_controller_replans_and_prices_what_it_executes(problem):
    """``--closed-loop-replans`` (:func:`nomj.training.closed_loop_costs`): the torch re-pose of a batch
    is the bench's numpy :func:`~nomj.eval.bench.nav.advanced` of each task with its route re-windowed
    from the new pose as the controller's :func:`~nomj.problems.navigation.local_instance` does (every
    array: the route's pursuit, a target's arc length among them); the loop's cost is the executed
    steps' running cost plus J of the last plan, and its gradient reaches the first control through
    the states the loop re-posed at (a detached re-pose would leave only the first step's own cost)."""
    from nomj.eval.bench.nav import advanced
    from nomj.plan import Plan
    from nomj.training import closed_loop_costs, repose

    tasks = [t for t in problem.sample_tasks(40, seed=11) if t.bumps and t.boxes][:5]
    assert len(tasks) == 5
    # a straight route with its target in the window, posed by the controller's own local_instance
    route = np.array([[0.1, 0.2], [0.5, 0.2]])  # map, paper units (10 m)
    state = (0.12, 0.21, 0.3, 1.0)  # paper units: v 1.0 is 0.5 m/s
    first = local_instance(problem.config, state, route, (), v_ref=1.1)
    assert first.goal is not None and first.goal == pytest.approx(3.8, abs=1e-9)
    tasks.append(first)
    rng = np.random.default_rng(0)
    u = np.clip(rng.normal(0.0, 0.8, (len(tasks), problem.n_steps, 2)), -2.0, 2.0)
    env = problem.tensors(tasks, dtype=torch.float64)
    ut = torch.as_tensor(u)
    xs = problem.dynamics.rollout(env["x0"], ut[:, :3], problem.config.dt)
    moved, s0 = repose(problem, env, xs[:, -1], ut[:, 2], 3 * problem.config.dt)
    for i, task in enumerate(tasks):
        nxt, _ = advanced(task, Plan(u[i], problem.rollout_plan(task, u[i]), 3.0), steps=3)
        again, made = _rewindowed(problem, nxt)
        assert float(s0[i]) == pytest.approx(made, abs=1e-9)
        want = problem.arrays([again], max_walls=env["box"].shape[1], max_bumps=env["ped_c"].shape[1])
        for key, value in want.items():
            got = moved[key][i].numpy()
            if key == "box":  # the padding's slots are masked (their weight 0), not moved alike
                got, value = got * want["box_w"][0][:, None], value * want["box_w"][0][:, None]
            if key in ("ped_c", "ped_v"):
                got, value = got * want["ped_w"][0][:, None], value * want["ped_w"][0][:, None]
            np.testing.assert_allclose(got, value[0], atol=1e-9, err_msg=key)
    # ... which for the straight route is the controller's next instance itself
    x, y, phi, v = problem.rollout_plan(first, u[-1])[3]
    R = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    there = (*(np.array(state[:2]) + R @ (x, y) / 10.0), 0.3 + phi, v / 0.5)
    nxt = problem.arrays([local_instance(problem.config, there, route, (), u_prev=tuple(u[-1, 2]), v_ref=1.1)])
    for key in ("route", "route_s", "s_end", "goal", "guess", "x0", "rot", "u_prev"):
        np.testing.assert_allclose(moved[key][-1].numpy(), nxt[key][0], atol=1e-9, err_msg=key)
    assert float(moved["s_end"][-1, 0]) < first.goal - 0.05  # the target came nearer
    # the loop's cost, against the numpy accounting
    for replans in (0, 2):
        got = closed_loop_costs(problem, _FixedPlan(ut), env, replans).numpy()
        np.testing.assert_allclose(got, _closed_loop_reference(problem, tasks, u, replans), rtol=1e-9, atol=1e-9)
    # its gradient in the first turn rate, against central differences of the reference
    leaf = ut.clone().requires_grad_(True)
    closed_loop_costs(problem, _FixedPlan(leaf), env, 2).sum().backward()
    h = 1e-6
    up, down = u.copy(), u.copy()
    up[:, 0, 0] += h
    down[:, 0, 0] -= h
    fd = (_closed_loop_reference(problem, tasks, up, 2) - _closed_loop_reference(problem, tasks, down, 2)) / (2 * h)
    np.testing.assert_allclose(leaf.grad[:, 0, 0].numpy(), fd, rtol=1e-4, atol=1e-6)
    # the caller's first plan (``first``, training's own pass) in place of the loop's: the same cost and gradient
    from nomj.training import batch_cost

    again = ut.clone().requires_grad_(True)
    J0, (u0, _) = batch_cost(problem, _FixedPlan(again), env)
    stub = _FixedPlan(again)
    got = closed_loop_costs(problem, stub, env, 2, first=(J0, u0))
    assert stub.calls == 2  # the two replans: the first plan was the caller's
    np.testing.assert_allclose(got.detach().numpy(), _closed_loop_reference(problem, tasks, u, 2), rtol=1e-9, atol=1e-9)
    got.sum().backward()
    np.testing.assert_allclose(again.grad.numpy(), leaf.grad.numpy(), rtol=1e-9, atol=1e-12)
    # refusals, naming the field
    from nomj.training import TrainConfig, train

    with pytest.raises(ValueError, match="closed_loop_replans"):
        train(make("delivery-v1"), TrainConfig(steps=1, closed_loop_replans=2, progress=False))
    with pytest.raises(ValueError, match="closed_loop_steps"):
        train(problem, TrainConfig(steps=1, closed_loop_replans=2, closed_loop_steps=30, progress=False))
    with pytest.raises(ValueError, match="closed_loop_steps"):
        TrainConfig(closed_loop_steps=0).validate()
    with pytest.raises(ValueError, match="mirror"):
        train(problem, TrainConfig(steps=1, closed_loop_replans=2, mirror=True, progress=False), mirror=lambda a: a)
    for option in ("closed_loop_detach", "closed_loop_away"):
        with pytest.raises(ValueError, match=f"{option}: an option of the closed loop"):
            train(problem, TrainConfig(steps=1, progress=False, **{option: True}))


class _Replay:
    """An operator stub that plans the recorded ``plans`` in turn, whatever the instance."""

    def __init__(self, plans):
        self.plans, self.k = list(plans), 0

    def plan(self, problem, env):
        self.k += 1
        return self.plans[self.k - 1], None


class _Record:
    """``operator``, its plans recorded."""

    def __init__(self, operator):
        self.operator, self.plans = operator, []

    def plan(self, problem, env):
        u, T = self.operator.plan(problem, env)
        self.plans.append(u.detach())
        return u, T


def test_the_detached_closed_loop_reaches_the_first_plan_through_the_states_alone(problem):
    """``--closed-loop-detach``: the replans' controls are constants, so the loop's value is the attached
    loop's and its gradient in the first plan is that of the same loop with the replans' controls
    replayed as fixed arrays (the states carry it alone); attached, the gradient differs (it carries how
    the operator's next plans respond to the state)."""
    from nomj.operators import default_operator
    from nomj.training import closed_loop_costs

    torch.manual_seed(1)
    op = default_operator(problem).eval()
    with torch.no_grad():
        for p in op.head.parameters():
            p.mul_(3.0)
    env = problem.tensors(problem.sample_tasks(8, seed=5))
    u0 = op.plan(problem, env)[0].detach()
    grads, values = {}, {}
    for name in ("attached", "detached", "replayed"):
        leaf = u0.clone().requires_grad_(True)
        J = problem.cost(env, leaf)
        if name == "replayed":
            rec = _Record(op)
            closed_loop_costs(problem, rec, env, 3, first=(J.detach(), u0))
            cost = closed_loop_costs(problem, _Replay(rec.plans), env, 3, first=(J, leaf))
        else:
            cost = closed_loop_costs(problem, op, env, 3, first=(J, leaf), detach=name == "detached")
        values[name] = cost.detach()
        grads[name] = torch.autograd.grad(cost.sum(), leaf)[0]
    torch.testing.assert_close(values["detached"], values["attached"])
    torch.testing.assert_close(values["replayed"], values["attached"])
    torch.testing.assert_close(grads["detached"], grads["replayed"], rtol=1e-5, atol=1e-6)
    assert (grads["attached"] - grads["detached"]).abs().max() > 1e-3


def test_training_through_the_closed_loop_selects_on_the_loss_it_trains(problem, monkeypatch, tmp_path):
    """``nomj train --closed-loop-replans``: the held-out value that picks the checkpoint is the loss
    trained, J's term plus ``closed_loop_weight`` times the loop's (on J alone, the checkpoint kept would be
    the step that moved least from its start); a step trains on both and moves the weights; with
    ``--closed-loop-away`` the loop's term is over the instances without a target in the window."""
    import copy

    from nomj.operators import default_operator
    from nomj.training import TrainConfig, batch_cost, closed_loop_costs, train, validation_seed

    torch.manual_seed(0)
    op = default_operator(problem).eval()
    val = problem.tensors(problem.sample_tasks(6, validation_seed(0)))
    with torch.no_grad():
        J = batch_cost(problem, op, val)[0]
        closed = closed_loop_costs(problem, op, val, 2)
    log = lambda q: float(torch.log1p(q.clamp_min(-0.5)).mean())  # noqa: E731
    small = dict(steps=2, n_train=8, n_val=6, batch_size=4, eval_every=1, threads=1, progress=False, loss="log")
    for w in (0.5, 2.0):
        moved = copy.deepcopy(op)
        run = train(problem, TrainConfig(**small, closed_loop_replans=2, closed_loop_weight=w), operator=moved)
        assert run["history"][0]["val_cost"] == pytest.approx(log(J) + w * log(closed), rel=1e-5)
        assert run["history"][-1]["val_cost"] != run["history"][0]["val_cost"]
        assert any(not torch.equal(a, b) for a, b in zip(moved.state_dict().values(), op.state_dict().values()))
    # --closed-loop-away: the loop's term on the instances without the target in the window alone
    away = val["goal"][:, 0] <= 0
    assert 0 < int(away.sum()) < len(away)
    run = train(problem, TrainConfig(**small, closed_loop_replans=2, closed_loop_away=True), operator=copy.deepcopy(op))
    assert run["history"][0]["val_cost"] == pytest.approx(log(J) + log(closed[away]), rel=1e-5)
    # --closed-loop-detach reaches every loop, the training steps' and the held-out value's
    import nomj.training as training

    seen = []
    real = training.closed_loop_costs

    def spy(*args, **kwargs):
        seen.append(kwargs.get("detach", args[6] if len(args) > 6 else False))
        return real(*args, **kwargs)

    monkeypatch.setattr(training, "closed_loop_costs", spy)
    train(problem, TrainConfig(**small, closed_loop_replans=2, closed_loop_detach=True), operator=copy.deepcopy(op))
    assert len(seen) == 2 + 3 and all(seen)  # two steps, three held-out values (steps 0, 1, 2)
    # a resumed run's best is over the entries that measured the same: the loop's settings are recorded
    assert {tuple(h["objective"]) for h in run["history"]} == {(2, 1, 1.0, False, True)}
    first = train(
        problem, TrainConfig(**small, closed_loop_replans=2), operator=copy.deepcopy(op), out=tmp_path / "a.pt"
    )
    heavier = TrainConfig(**{**small, "steps": 3}, closed_loop_replans=2, closed_loop_weight=3.0)
    again = train(problem, heavier, resume=str(tmp_path / "a.pt.last"), out=tmp_path / "b.pt")
    new = [h["val_cost"] for h in again["history"] if h["objective"] == [2, 1, 3.0, False, False]]
    assert len(new) == 1 and again["best_val_cost"] == pytest.approx(new[0])  # not the lighter loop's best
    assert min(h["val_cost"] for h in first["history"]) < new[0]


def test_the_closed_loop_credits_the_progress_it_drives_and_differentiates_the_pursuit(problem):
    """Cruising a long straight empty corridor, the loop's cost is least at J's own cruise speed
    (``v_ref + w_progress / (2 w_speed)``: 1.325 m/s), not nearer the speed reference (without the credit
    for the progress its periods made: 1.31 at four replans, 1.30 at eight). The torch pursuit the loop
    re-plans its prior with is the compiled one, and the loop's gradient with the shipped operator (a
    correction of that prior) matches central differences (with the prior detached it was off by up to 8x)."""
    from nomj.controllers.nav import NavOperatorPlanner
    from nomj.problems.navigation import route_guesses
    from nomj.training import closed_loop_costs, pursuit_torch

    c = problem.config
    speeds = np.arange(1.25, 1.40001, 0.005)
    road = np.array([[0.0, 0.5], [3.0, 0.5]])  # map, paper units: 30 m
    tasks = [local_instance(c, (0.1, 0.5, 0.0, v / 0.5), road, (), v_ref=1.2) for v in speeds]
    env = problem.tensors(tasks, dtype=torch.float64)
    for replans in (4, 8):
        cost = closed_loop_costs(problem, _Still(), env, replans).numpy()
        assert speeds[np.argmin(cost)] == pytest.approx(1.2 + c.w_progress / (2 * c.w_speed), abs=0.003)
    many = problem.sample_tasks(40, seed=3)
    assert sum(t.goal is not None for t in many) > 10
    e = problem.tensors(many, dtype=torch.float64)
    goal = torch.tensor([-1.0 if t.goal is None else t.goal for t in many], dtype=torch.float64)
    got = pursuit_torch(problem, e["route"], e["x0"], e["v_ref"][:, 0], goal).numpy()
    np.testing.assert_allclose(got, np.stack([route_guesses(problem, t)[0] for t in many]), atol=1e-9)
    # the loop's gradient through the operator's prior: autograd against central differences
    import copy

    op = copy.deepcopy(NavOperatorPlanner.shipped().operator).double()
    base = problem.tensors([t for t in many if t.bumps][:4], dtype=torch.float64)
    leaf = torch.zeros(len(base["x0"]), dtype=torch.float64, requires_grad=True)
    closed_loop_costs(problem, _Lead(op, leaf), base, 2).sum().backward()
    h = 1e-5
    with torch.no_grad():
        up, down = (closed_loop_costs(problem, _Lead(op, torch.full_like(leaf, d)), base, 2) for d in (h, -h))
    np.testing.assert_allclose(leaf.grad.numpy(), ((up - down) / (2 * h)).numpy(), rtol=2e-3, atol=2e-4)


def test_the_shipped_operator_is_small_and_carries_its_config():
    import json

    from nomj.checkpoint_arrays import shipped_checkpoint

    path = shipped_checkpoint("nav-v1")
    meta = json.loads(path.with_suffix(".pt.json").read_text())
    assert path.stat().st_size <= 5_000_000
    assert meta["family"] == "nav-v1" and meta["train_config"]["loss"] == "log"
    assert meta["problem_config"] == json.loads(json.dumps(__import__("dataclasses").asdict(NavConfig())))


def _pursuit_reference(problem, task, offsets, lookahead=1.0, gain=2.0):
    """The route pursuit as a numpy loop (the compiled one's reference: the same steps, vectorized where a
    loop of the kernel is)."""
    from nomj.problems.navigation import SPEED_GAIN

    c = problem.config
    base = np.asarray(task.route, dtype=float)
    tangent = np.gradient(base, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.maximum(np.hypot(*tangent.T), 1e-9)[:, None]
    ease = np.minimum(np.hypot(base[:, 0] - base[0, 0], base[:, 1] - base[0, 1]), 1.0)
    out = []
    for o in offsets:
        route = base + o * ease[:, None] * normal
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])
        x = np.array(task.x0, dtype=float)
        u = np.zeros((c.n_steps, 2))
        for k in range(c.n_steps):
            a, seg = route[:-1], np.diff(route, axis=0)
            t = np.clip(((x[:2] - a) * seg).sum(1) / np.maximum((seg**2).sum(1), 1e-18), 0.0, 1.0)
            j = int(np.argmin(np.hypot(*(a + t[:, None] * seg - x[:2]).T)))
            s0 = cum[j] + t[j] * (cum[j + 1] - cum[j])
            s = min(s0 + lookahead, cum[-1])
            tgt = np.array([np.interp(s, cum, route[:, 0]), np.interp(s, cum, route[:, 1])])
            err = (np.arctan2(tgt[1] - x[1], tgt[0] - x[0]) - x[2] + np.pi) % (2 * np.pi) - np.pi
            v_goal = task.v_ref * max(np.cos(err), 0.0)
            if task.goal is not None:
                v_goal = min(v_goal, np.sqrt(2.0 * c.accel_max * 0.5 * max(0.0, task.goal - s0)))
            u[k] = (
                np.clip(gain * err, -c.omega_max, c.omega_max),
                np.clip(SPEED_GAIN * (v_goal - x[3]), -c.accel_max, c.accel_max),
            )
            x = x + c.dt * np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), u[k, 0], u[k, 1]])
        out.append(u)
    return np.stack(out)


def test_the_compiled_route_pursuit_is_the_numpy_loop(problem):
    from nomj.problems.navigation import GUESS_OFFSETS, _route_pursuits

    tasks = problem.sample_tasks(30, seed=21)
    assert any(t.goal is not None for t in tasks)
    for t in tasks:
        np.testing.assert_allclose(
            _route_pursuits(problem, t, GUESS_OFFSETS), _pursuit_reference(problem, t, GUESS_OFFSETS), atol=1e-9
        )


def test_the_mirror_image_costs_the_same_and_the_augmented_planner_keeps_the_cheaper(problem):
    """:func:`nomj.controllers.nav.mirror_task`: J of (ω, a) on a task is J of (−ω, a) on its mirror
    image, bit for bit (walls, walkers moving, a target in the window, a previous turn); the augmented
    operator planner returns the cheaper of its two passes' plans, never worse than the plain pass."""
    from nomj.controllers.nav import MIRROR_CONTROLS, NavOperatorPlanner, mirror_task
    from nomj.operators import default_operator

    tasks = problem.sample_tasks(16, seed=21)
    assert any(t.bumps and any(b.velocity for b in t.bumps) for t in tasks) and any(t.goal for t in tasks)
    tasks = [dataclasses_replace(t, u_prev=(0.7, -0.4)) for t in tasks]
    rng = np.random.default_rng(4)
    for t in tasks:
        m = mirror_task(t)
        assert mirror_task(m) == t
        u = rng.normal(0.0, 0.8, (problem.n_steps, 2))
        assert problem.costs(t, [u])[0] == problem.costs(m, [u * MIRROR_CONTROLS])[0]
        assert not np.allclose(problem.costs(t, [u])[0], problem.costs(t, [u * MIRROR_CONTROLS])[0])
    from nomj.controllers.nav import mirror_arrays

    for t in tasks + make("nav-v1", ped_low=12).sample_tasks(4, seed=2):  # the fast path's batch: the image's
        got, want = mirror_arrays(problem.arrays([t])), problem.arrays([mirror_task(t)])
        assert set(got) == set(want)
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-12, err_msg=k)
    torch.manual_seed(0)
    op = default_operator(problem)
    with torch.no_grad():
        for p in op.head.parameters():
            p.mul_(3.0)
    plain, aug = NavOperatorPlanner(problem, op, augment=False), NavOperatorPlanner(problem, op)
    picked_mirror = 0
    for t in tasks:
        a, b = plain(t).controls, aug(t).controls
        mirrored = plain(mirror_task(t)).controls * MIRROR_CONTROLS
        ja, jb, jm = problem.costs(t, [a, b, mirrored])
        assert jb == min(ja, jm) and jb <= ja
        picked_mirror += bool(jm < ja)
    assert 0 < picked_mirror < len(tasks)  # both passes win somewhere


def test_mirror_training_scores_each_task_by_the_cheaper_of_its_two_passes(problem):
    """``nomj train --mirror`` (:attr:`nomj.train_config.TrainConfig.mirror`): each task's loss is the
    smaller of J of the operator's plan and J of its plan for the mirror image, which is the cost of the
    plan the augmented planner follows; the held-out value that picks the checkpoint is the same min;
    without the problem's mirror the run is refused, naming the field."""
    import copy

    from nomj.controllers.nav import NavOperatorPlanner, mirror_arrays
    from nomj.operators import default_operator
    from nomj.training import TrainConfig, batch_cost, mirror_min, mirrored_env, train, validation_seed

    torch.manual_seed(0)
    op = default_operator(problem)
    with torch.no_grad():
        for p in op.head.parameters():
            p.mul_(3.0)
    op.eval()
    tasks = problem.sample_tasks(12, seed=21)
    env, env_m = problem.tensors(tasks), mirrored_env(problem, tasks, mirror_arrays)
    with torch.no_grad():
        J, Jm = batch_cost(problem, op, env)[0], batch_cost(problem, op, env_m)[0]
        got = mirror_min(J, problem, op, env_m)
    assert torch.equal(got, torch.minimum(J, Jm)) and (Jm < J).any() and (J < Jm).any()
    assert torch.equal(mirror_min(J, problem, op, None), J)
    aug = NavOperatorPlanner(problem, op, fast=False)
    followed = [problem.costs(t, [aug(t).controls])[0] for t in tasks]
    np.testing.assert_allclose(followed, got.numpy(), rtol=2e-3, atol=2e-3)

    small = dict(steps=1, n_train=4, n_val=6, batch_size=2, eval_every=1, threads=1, progress=False, loss="log")
    with pytest.raises(ValueError, match="mirror: nav-v1 has no mirror image"):
        train(problem, TrainConfig(**small, mirror=True), operator=copy.deepcopy(op))
    val = problem.sample_tasks(6, validation_seed(0))
    with torch.no_grad():
        want = mirror_min(
            batch_cost(problem, op, problem.tensors(val))[0], problem, op, mirrored_env(problem, val, mirror_arrays)
        )
    runs = {
        m: train(problem, TrainConfig(**small, mirror=m), operator=copy.deepcopy(op), mirror=mirror_arrays)
        for m in (False, True)
    }
    assert runs[True]["history"][0]["val_cost"] == pytest.approx(
        float(torch.log1p(want.clamp_min(-0.5)).mean()), rel=1e-5
    )
    assert runs[True]["history"][0]["val_cost"] < runs[False]["history"][0]["val_cost"]


def test_grown_hypotheses_keep_the_parents_plan_and_the_planner_follows_the_cheapest(problem):
    """``hypotheses=H`` (:func:`nomj.operators.with_hypotheses`): the grown operator's first plan is its
    parent's, the others are turned off it to either side; the numpy pass gives every hypothesis of a batch
    as torch does; the planner follows the cheapest of the H plans and their mirror images' (the cost of
    each on the task); training charges each task its cheapest plan, and the held-out value is that min."""
    import copy

    from nomj.controllers.nav import MIRROR_CONTROLS, NavOperatorPlanner, mirror_task
    from nomj.fastpath import NumpyNavOperator
    from nomj.operators import default_operator, with_basis, with_hypotheses
    from nomj.training import TrainConfig, batch_cost, hypotheses_costs, hypotheses_loss, train, validation_seed

    torch.manual_seed(0)
    op = default_operator(problem, basis=12)
    with torch.no_grad():
        for p in op.head.parameters():
            p.mul_(3.0)
    op.eval()
    grown = with_hypotheses(op, 3, spread=0.4).eval()
    assert grown.spec()["kwargs"]["hypotheses"] == 3 and "hypotheses" not in op.spec()["kwargs"]
    tasks = problem.sample_tasks(8, seed=21)
    env = problem.tensors(tasks)
    feats = [torch.from_numpy(a.astype(np.float32)) for a in problem.features(problem.arrays(tasks))]
    with torch.no_grad():
        parent, every = op(*feats)[0], grown.forward_all(*feats)
        assert every.shape == (8, 3, 30, 2) and torch.equal(grown(*feats)[0], every[:, 0])
        assert torch.allclose(every[:, 0], parent, atol=1e-6)
        turn = (every[:, 1:, :15, 0] - every[:, :1, :15, 0]).mean((0, 2))
        assert turn[0] > 0.05 and turn[1] < -0.05  # the second starts turned left, the third right
        assert torch.allclose(every[:, 1:, -5:], every[:, :1, -5:], atol=0.3)  # the end: only the spline's reach
        J, u = hypotheses_costs(problem, grown, env)
        Jb, (ub, _) = batch_cost(problem, grown, env)
        assert J.shape == (8, 3) and torch.equal(Jb, J.min(1).values)
        assert torch.equal(ub, u[torch.arange(8), J.argmin(1)])  # the plans scored: the followed ones
    assert (J.argmin(1) > 0).any()  # a turned plan is the cheaper somewhere
    fast = NumpyNavOperator(grown)
    arrays = [a.astype(np.float32) for a in problem.features(problem.arrays(tasks))]
    np.testing.assert_allclose(fast.plans(*arrays), every.numpy(), atol=1e-4)
    np.testing.assert_allclose(fast(*arrays), every[0, 0].numpy(), atol=1e-4)
    for aug in (False, True):
        planner = NavOperatorPlanner(problem, grown, augment=aug)
        for i, t in enumerate(tasks):
            plans = list(every[i].numpy())
            if aug:
                with torch.no_grad():
                    m = problem.features(problem.arrays([mirror_task(t)]))
                    plans += list(
                        grown.forward_all(*(torch.from_numpy(a.astype(np.float32)) for a in m))[0].numpy()
                        * MIRROR_CONTROLS
                    )
            got = problem.costs(t, [planner(t).controls])[0]
            assert got == pytest.approx(min(problem.costs(t, plans)), rel=1e-4, abs=1e-4)
    small = dict(steps=1, n_train=4, n_val=6, batch_size=2, eval_every=1, threads=1, progress=False, loss="log")
    run = train(problem, TrainConfig(**small), operator=copy.deepcopy(grown))
    val = problem.tensors(problem.sample_tasks(6, validation_seed(0)))
    with torch.no_grad():
        want = hypotheses_costs(problem, grown, val)[0].min(1).values
    assert run["history"][0]["val_cost"] == pytest.approx(float(torch.log1p(want.clamp_min(-0.5)).mean()), rel=1e-5)
    with pytest.raises(ValueError, match="hypotheses"):
        with_hypotheses(grown, 2)
    with pytest.raises(ValueError, match="hypotheses"):
        default_operator(problem, hypotheses=0)
    for bad in (float("nan"), 0.0, -0.1):
        with pytest.raises(ValueError, match="spread"):
            with_hypotheses(op, 2, spread=bad)
    with pytest.raises(ValueError, match="hypotheses"):
        with_hypotheses(op, 2.7)
    with pytest.raises(ValueError, match="single-plan per-step"):
        with_basis(with_hypotheses(default_operator(problem), 2), 8)
    with pytest.raises(ValueError, match="teacher"):
        train(problem, TrainConfig(**small, teacher="x.npz"), operator=copy.deepcopy(grown))
    # the loss: the --loss reduction of each task's cheapest, and the weight on log(1 + J) of all of them
    J_all = torch.tensor([[1.0, 5.0, 3.0], [7.0, 2.0, 9.0]])
    loss, Jmin = hypotheses_loss(J_all, lambda j: j.mean(), 0.1)
    assert torch.equal(Jmin, torch.tensor([1.0, 2.0]))
    assert float(loss) == pytest.approx(1.5 + 0.1 * float(torch.log1p(J_all).mean()))


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_the_nlp_planners_second_start_beside_the_first_is_the_serial_plan_and_counts_both(problem):
    """nav-nlp-mpc's second start (a walker within 3 m) runs on a thread beside the first: the same plan
    as run one after the other, and both solves counted for --compute modelled."""
    from nomj.compute import take
    from nomj.controllers.nav import NavNLPPlanner

    both, serial = NavNLPPlanner(problem), NavNLPPlanner(problem, parallel=False)
    tasks = make("nav-v1", ped_low=12).sample_tasks(4, seed=777)
    assert all(any(math.hypot(*b.center) < both.second_start_m for b in t.bumps) for t in tasks)
    for task in tasks:
        take()
        a = both(task)
        work_a = take()
        b = serial(task)
        work_b = take()
        np.testing.assert_array_equal(a.controls, b.controls)
        assert work_a["nlp_solves"] == work_b["nlp_solves"] == 2
        assert work_a["ipopt_iterations"] == work_b["ipopt_iterations"] > a.iterations
    free = NavTask(x0=(0, 0, 0, 0.0), route=STRAIGHT, v_ref=1.2)  # nobody near: one solve
    take()
    both(free)
    assert take()["nlp_solves"] == 1


def test_the_bench_measures_how_far_a_plan_lags_another_in_what_mpc_executes(problem):
    from nomj.eval.bench.nav import executed_lag
    from nomj.plan import Plan

    ped = Bump((3.0, 0.5), 0.2, 1.0, (-0.5, 0.2))
    views = [
        NavTask(x0=(0, 0, 0, 1.0), route=STRAIGHT, heading=0.0),
        NavTask(x0=(0, 0, 0, 1.0), route=STRAIGHT, bumps=(ped,), heading=0.0),
    ]
    n, dt = problem.config.n_steps, problem.config.dt

    def pair(a):  # a plan that gains a·0.5 m/s after its first second, and one that gains it at once
        late, early = np.zeros((n, 2)), np.zeros((n, 2))
        late[:, 0] = early[:, 0] = 0.8  # both turn: the distance is the path's length, not the chord
        late[10:15, 1] = early[:5, 1] = a
        return late, early

    (late0, early0), (late1, early1) = pair(0.4), pair(0.8)  # the walker's view: twice the gain

    def plans(us):
        return [Plan(u, problem.rollout_plan(v, u), problem.config.horizon) for v, u in zip(views, us)]

    lag = executed_lag(problem, views, plans([late0, late1]), plans([early0, early1]), times=(0.3, 1.0))
    assert lag["times_s"] == [0.3, 1.0]
    for part, a in (("no_walker", 0.4), ("walker", 0.8)):
        assert lag[part]["views"] == 1
        at03, at1 = lag[part]["0.3s"], lag[part]["1s"]
        # by 0.3 s the early plan is a x 0.3 s faster; by 1 s the whole a x 0.5 s, and ahead by the
        # Euler sum of its extra speed along its (curved) path
        assert at03["speed_mean"] == pytest.approx(a * 0.3) and at1["speed_mean"] == pytest.approx(a * 0.5)
        ahead = sum(a * dt * min(k, 5) * dt for k in range(round(1.0 / dt)))
        assert at1["distance_mean"] == pytest.approx(ahead, rel=1e-6) and at1["distance_median"] > 0
    assert lag["all"]["1s"]["speed_mean"] == pytest.approx(0.6 * 0.5)
    same = executed_lag(problem, views, plans([early0, early1]), plans([early0, early1]))
    assert same["all"]["1s"]["speed_mean"] == 0 and same["all"]["1s"]["distance_mean"] == 0
    with pytest.raises(ValueError, match="times"):
        executed_lag(problem, views, plans([early0, early1]), plans([early0, early1]), times=(0.25,))


def test_the_shipped_planner_plans_as_recorded():
    """The shipped ``nav-no-mpc`` planner's controls on fixed sampled instances are those recorded with
    its checkpoint (``tools/record_planner_golden.py``): a change on a plan's path — the checkpoint's
    loading, the features, the numpy pass, the mirror pick — changes rows, and fails here first."""
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "tools"))
    try:
        import record_planner_golden as golden
    finally:
        sys.path.remove(str(root / "tools"))
    rec = np.load(golden.OUT)
    sha, u, J = golden.plans()
    assert str(rec["sha256"]) == sha, (
        "the shipped nav-v1.pt is not the one the plans were recorded with: re-record them "
        "(python tools/record_planner_golden.py) and say why in the commit (a change of the family's sampler "
        "changes the instances too)"
    )
    np.testing.assert_allclose(u, rec["controls"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(J, rec["J"], rtol=1e-6)
    assert np.ptp(rec["controls"][:, 0, 1]) > 0.1  # the instances differ: not one plan twelve times
