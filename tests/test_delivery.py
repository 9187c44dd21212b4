"""Closed-loop delivery: sensing, MPC controllers, executed cost, the gymnasium env."""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from nomj.api.types import Action, Observation
from nomj.controllers.mpc import NLPMPC, NOMPC, MPCController, shift_plan
from nomj.plan import Plan
from nomj.problems import UNICYCLE, Bump, DeliveryTask, Wall, make
from nomj.sim.driver import run_episode
from nomj.sim.scene import SceneOptions, build_scene
from nomj.sim.sensing import LidarSensor, RadiusSensor
from nomj.sim.simulation import EpisodeConfig, robot_state
from nomj.units import DEFAULT_UNITS

R = 0.15


def _scene_with_pedestrian(offset, lidar=0):
    x0 = (0.4, 0.4, 0.3, 0.0)
    ped = Bump((0.4 + offset[0], 0.4 + offset[1]), 0.02)
    task = DeliveryTask(x0, (0.9, 0.9, 0.0, 0.0), (), (ped,))
    scene = build_scene(task, options=SceneOptions(lidar_rays=lidar, lidar_range=R * 10))
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    return scene, data


@pytest.mark.parametrize("direction", [(1.0, 0.5), (-0.3, 1.0), (-1.0, -1.0)])
def test_radius_sensing_uses_the_infinity_norm(direction):
    eps = 1e-3
    d = np.asarray(direction) / np.max(np.abs(direction))  # ‖d‖∞ = 1
    sensor = RadiusSensor(R)
    for scale, seen in ((R - eps, True), (R + eps, False)):
        scene, data = _scene_with_pedestrian(d * scale)
        visible, det = sensor(scene, data, robot_state(scene, data))
        assert (len(visible) == 1) == seen and (det["visible"] == [0]) == seen
    # the Euclidean norm would not see a diagonal pedestrian at ‖·‖∞ = R - ε: the paper's rule does
    if abs(d[0]) == abs(d[1]):
        scene, data = _scene_with_pedestrian(d * (R - eps))
        assert np.linalg.norm(d * (R - eps)) > R and len(sensor(scene, data, robot_state(scene, data))[0]) == 1


def test_sensor_remembers_pedestrians_it_saw():
    sensor = RadiusSensor(R)
    scene, data = _scene_with_pedestrian((0.1, 0.0))
    sensor(scene, data, robot_state(scene, data))
    far = robot_state(scene, data)
    far[0] -= 3.0  # the robot 0.3 away: out of range
    _, det = sensor(scene, data, far)
    assert det["states"] == {0: "inactive"}


@pytest.mark.parametrize("offset", [(0.08, 0.03), (-0.05, 0.1), (0.0, -0.12)])
def test_lidar_finds_a_cylinder_within_5cm(offset):
    scene, data = _scene_with_pedestrian(offset, lidar=90)
    visible, det = LidarSensor()(scene, data, robot_state(scene, data))
    assert len(visible) == 1 and det["hits"] >= 3
    true = np.array([0.4 + offset[0], 0.4 + offset[1]]) * DEFAULT_UNITS.length
    est = np.array(visible[0].center) * DEFAULT_UNITS.length
    assert np.linalg.norm(est - true) <= 0.05


def test_lidar_ignores_known_walls_and_far_objects():
    x0 = (0.4, 0.4, 0.0, 0.0)
    task = DeliveryTask(x0, (0.9, 0.9, 0, 0), (Wall(0.45, 0.5, 0.3, 0.5),), (Bump((0.9, 0.1), 0.02),))
    scene = build_scene(task, options=SceneOptions(lidar_rays=90, lidar_range=R * 10))
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    sensor = LidarSensor()
    assert len(sensor.hits(scene, data)) > 5  # the wall is hit ...
    visible, _ = sensor(scene, data, robot_state(scene, data))
    assert visible == []  # ... but it is the known map, and the pedestrian is out of range


def test_shift_plan_keeps_the_tail():
    u = np.tile([[0.5, 1.0]], (40, 1))
    plan = Plan(controls=u, states=UNICYCLE.rollout_numpy((0, 0, 0, 0), u, 2.0 / 40), horizon=2.0)
    tail = shift_plan(plan, 0.5)
    assert tail.horizon == pytest.approx(1.5) and tail.states.shape == plan.states.shape
    np.testing.assert_allclose(
        tail.states[0], np.array([np.interp(0.5, plan.times, plan.states[:, i]) for i in range(4)])
    )
    np.testing.assert_allclose(tail.states[-1], plan.states[-1])


class _FixedPlanner:
    def __init__(self, plan, success=True):
        self.plan, self.success, self.calls = plan, success, 0

    def __call__(self, task, warm_start=None):
        self.calls += 1
        p = dataclasses.replace(self.plan, success=self.success)
        return p


def _obs(t, x0, bumps=(), visible=()):
    state = np.asarray(x0, float)
    return Observation(
        t=t,
        state=state,
        state_si=DEFAULT_UNITS.state_to_si(state),
        target=np.array([0.9, 0.9, 0, 0]),
        walls=(),
        bumps=bumps,
        detections={"visible": list(visible)},
    )


def test_no_mpc_and_nlp_mpc_share_one_interface():
    u = np.tile([[0.0, 1.0]], (80, 1))
    plan = Plan(controls=u, states=UNICYCLE.rollout_numpy((0.1, 0.1, 0.7, 0.0), u, 2.0 / 80), horizon=2.0)
    task = DeliveryTask((0.1, 0.1, 0.7, 0.0), (0.9, 0.9, 0.0, 0.0))
    actions = {}
    for cls in (NOMPC, NLPMPC):
        ctrl = cls(_FixedPlanner(plan))
        assert isinstance(ctrl, MPCController)
        ctrl.reset(task)
        a = ctrl.act(_obs(0.0, task.x0))
        assert isinstance(a, Action) and a.wheel_speeds.shape == (2,) and a.replanned and a.plan is not None
        b = ctrl.act(_obs(0.1, task.x0))  # before Δt (0.8 s): no replan
        ped = (Bump((0.3, 0.3), 0.02),)
        c = ctrl.act(_obs(0.1, task.x0, ped, visible=[0]))  # a new detection: replan at once
        d = ctrl.act(_obs(0.9, task.x0, ped, visible=[0]))  # Δt elapsed: replan
        assert (b.replanned, c.replanned, d.replanned) == (False, True, True)
        actions[cls.name] = a.wheel_speeds
    np.testing.assert_allclose(actions["no-mpc"], actions["nlp-mpc"])


def test_mpc_falls_back_and_records_it():
    u = np.tile([[0.0, 1.0]], (80, 1))
    good = Plan(controls=u, states=UNICYCLE.rollout_numpy((0.1, 0.1, 0.7, 0.0), u, 2.0 / 80), horizon=2.0)
    task = DeliveryTask((0.1, 0.1, 0.7, 0.0), (0.9, 0.9, 0.0, 0.0))
    planner = _FixedPlanner(good, success=False)
    ctrl = NLPMPC(planner)
    ctrl.reset(task)
    a = ctrl.act(_obs(0.0, task.x0))
    assert a.info["fallback"] == "stop" and np.all(a.wheel_speeds == 0)
    planner.success = True
    ctrl.act(_obs(1.0, task.x0))
    planner.success = False
    c = ctrl.act(_obs(2.0, task.x0))
    assert c.info["fallback"] == "previous-plan" and ctrl.fallbacks == 2 and c.plan is not None


def test_executed_cost_of_an_euler_trajectory_is_its_J():
    from nomj.eval.episode.runner import executed_cost

    problem = make("delivery-robot-v2")
    rng = np.random.default_rng(0)
    n, T = 80, 2.0
    u = np.cumsum(rng.normal(size=(n, 2)), 0) * 0.2
    x0 = (0.1, 0.1, 0.5, 0.2)
    states = UNICYCLE.rollout_numpy(x0, u, T / n)
    task = DeliveryTask(x0, (0.9, 0.9, 0.3, 0.0), tuple(Wall(*w) for w in problem.config.walls))
    times = DEFAULT_UNITS.to_si_time(np.arange(n + 1) * T / n)
    records = [{"t": float(t), "state": s.tolist()} for t, s in zip(times, states)]
    env = problem.tensors([task], dtype=torch.float64)
    J = float(problem.cost(env, torch.as_tensor(u)[None], torch.tensor([T], dtype=torch.float64))[0])
    assert executed_cost(problem, task, records, DEFAULT_UNITS, smooth_s=0) == pytest.approx(J, rel=1e-9)
    # the default smoothing (against contact jitter) barely moves the J of a smooth trajectory
    assert executed_cost(problem, task, records, DEFAULT_UNITS) == pytest.approx(J, rel=0.05)


def test_gymnasium_env_passes_check_env():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("nomj.envs:nomj/Delivery-v1")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=4)
    obs2, _ = env.reset(seed=4)
    np.testing.assert_array_equal(obs, obs2)
    assert obs.shape == (14,) and info["success"] is False
    u = env.unwrapped
    c, dt = u.cost_problem.config, float(u.units.to_paper_time(u.sim.control_dt))
    free_space = -(c.w1 * 4.0 + c.w4) * dt  # the reward of |a|^2 = 4 where the barrier is 0
    rewards = []
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.array([0.0, 2.0], np.float32))
        rewards.append(r)
    assert max(rewards) <= free_space + 1e-12 and np.isclose(rewards, free_space, rtol=1e-3).sum() >= 20
    assert obs[3] > 0.05 and info["success"] is False and not term  # driving forward, not there yet


def test_gymnasium_env_takes_the_scenario_spec():
    """The env runs the one step loop with the spec's physics and disturbances: an action delay of
    k steps leaves the robot at rest for k steps, where the nominal env has moved."""
    import gymnasium as gym

    from nomj.sim.physics import Disturbances, PhysicsParams

    def speeds(**kw):
        env = gym.make("nomj.envs:nomj/Delivery-v3", **kw)
        env.reset(seed=3)
        out = [env.step(np.array([0.0, 5.0], np.float32))[0][3] for _ in range(8)]
        assert env.unwrapped.sim.disturbances == kw.get("disturbances", Disturbances())
        env.close()
        return np.array(out)

    nominal = speeds()
    late = speeds(disturbances=Disturbances(action_delay=6), physics=PhysicsParams(mass_scale=1.2))
    assert nominal[5] > 0.05 and abs(late[5]) < 0.01
    with pytest.raises(ValueError, match="sensing"):
        gym.make("nomj.envs:nomj/Delivery-v3", sensing="sonar")


def test_plan_collision_check_and_safety_layer():
    from nomj.controllers.mpc import NOMPC, plan_collides

    wall = Wall(0.4, 0.6, 0.45, 0.55)
    task = DeliveryTask((0.1, 0.5, 0.0, 0.0), (0.9, 0.5, 0.0, 0.0), (wall,))
    n = 80
    straight = np.zeros((n, 2))
    straight[:20, 1] = 2.0  # accelerate along +x through the wall
    through = Plan(controls=straight, states=UNICYCLE.rollout_numpy(task.x0, straight, 2.0 / n), horizon=2.0)
    assert plan_collides(task, through) == "wall_0"
    corners = np.array([[0.1, 0.5], [0.3, 0.7], [0.7, 0.7], [0.9, 0.5]])  # over the wall
    s = np.linspace(0, 3, n + 1)
    xy = np.stack([np.interp(s, np.arange(4), corners[:, i]) for i in range(2)], 1)
    detour = Plan(controls=np.zeros((n, 2)), states=np.hstack([xy, np.zeros((n + 1, 2))]), horizon=2.0)
    assert plan_collides(task, detour) is None
    assert plan_collides(DeliveryTask(task.x0, task.target, (), (Bump((0.5, 0.5), 0.02),)), through) == "ped_0"
    safe = _FixedPlanner(detour)
    ctrl = NOMPC(_FixedPlanner(through), fallback=safe)
    ctrl.reset(task)
    a = ctrl.act(
        Observation(
            t=0.0,
            state=np.array(task.x0),
            state_si=DEFAULT_UNITS.state_to_si(task.x0),
            target=np.array(task.target),
            walls=task.walls,
            bumps=(),
            detections={},
        )
    )
    assert safe.calls == 1 and a.info["safety"] == "wall_0: replaced" and a.plan is not None
    np.testing.assert_allclose(a.plan.controls, detour.controls)


@pytest.mark.parametrize(
    "controller, side",
    [
        ("no-mpc+nlp", True),
        ("no-mpc", True),  # the side candidates go round it
        # the shipped operator's single forward pass plans through a pedestrian met head-on (issue 9:
        # 13 % of held-out on-path episodes end on a pedestrian); strict, so that a better operator turns this red
        pytest.param(
            "no-mpc", False, marks=pytest.mark.xfail(strict=True, reason="the operator plans through the pedestrian")
        ),
    ],
)
def test_no_mpc_replans_around_a_pedestrian_on_its_path(controller, side):
    """The shipped delivery operator, in MuJoCo, in the room, with radius sensing: a pedestrian
    stands on the straight line to the target; it is unseen at the start, detected on the way,
    avoided, and the robot stays in the room."""
    from nomj.eval.episode.runner import make_controller
    from nomj.eval.episode.spec import EpisodeSpec

    torch.set_num_threads(1)
    spec = EpisodeSpec(family="delivery-onpath-v1", controller=controller, side_candidates=side)
    walls = make("delivery-onpath-v1").walls
    task = DeliveryTask((0.84, 0.12, np.pi / 2, 0.0), (0.84, 0.84, np.pi / 2, 0.0), walls, (Bump((0.84, 0.45), 0.02),))
    ctrl = make_controller(spec, DEFAULT_UNITS)
    res = run_episode(build_scene(task), ctrl, config=EpisodeConfig(max_time=80.0), sensor=RadiusSensor(R))
    m = res.metrics
    assert m["termination"] == "goal", m
    assert m["min_clearance_m"] > 0.0 and m["interaction"] and m["pedestrians_seen"] == [0]
    seen = [i for i, r in enumerate(res.records) if r.get("detections", {}).get("visible")]
    assert seen and res.records[0]["detections"]["visible"] == []  # unseen at the start, seen later
    # the robot was heading straight at it: at the pedestrian's y it passes at least one
    # pedestrian-plus-robot radius to the side
    xy = np.array([r["state"][:2] for r in res.records])
    k = int(np.argmin(np.abs(xy[:, 1] - 0.45)))
    assert abs(xy[k, 0] - 0.84) > 1.5 * 0.02 + 0.018
    assert xy.min() > 0.02 and xy.max() < 0.98


def test_moving_pedestrians_follow_their_velocity_and_are_sensed_when_near():
    from nomj.eval.episode.runner import pedestrian_motion
    from nomj.eval.episode.spec import EpisodeSpec, sample_task

    spec = EpisodeSpec(seed=3, pedestrian_speed=0.1)
    _, task = sample_task(spec)
    while not task.bumps:
        spec = dataclasses.replace(spec, seed=spec.seed + 1)
        _, task = sample_task(spec)
    assert all(b.velocity is not None and max(map(abs, b.velocity)) <= 0.1 for b in task.bumps)
    motion = pedestrian_motion(task, DEFAULT_UNITS)
    t = 10.0  # s = 0.5 paper time units
    expected = (np.array(task.bumps[0].center) + 0.5 * np.array(task.bumps[0].velocity)) * 10
    np.testing.assert_allclose(motion(t)[0], expected)

    class Still:
        name = "still"

        def reset(self, task):
            pass

        def act(self, obs):
            return Action(np.zeros(2))

    # a pedestrian walking past a robot at rest: unseen far away, seen when within R (‖·‖∞)
    ped = Bump((0.2, 0.5), 0.02, velocity=(0.2, 0.0))
    task = DeliveryTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0), (), (ped,))
    res = run_episode(
        build_scene(task),
        Still(),
        config=EpisodeConfig(max_time=60.0, stop_on_collision=False),
        sensor=RadiusSensor(R),
        pedestrian_motion=pedestrian_motion(task, DEFAULT_UNITS),
    )
    for r in res.records[:-1]:
        x_ped = r["pedestrians"][0][0] / 10
        gap = abs(x_ped - r["state"][0])
        if abs(gap - R) < 1e-3:  # on the boundary itself, leave the rounding to the sensor
            continue
        near = gap <= R
        assert (r["detections"]["visible"] == [0]) == near, (r["t"], x_ped)
    assert any(r["detections"]["visible"] for r in res.records[:-1])


class _SequencePlanner:
    """Returns the given plans in turn (the last one forever); cold starts return ``cold``."""

    def __init__(self, problem, plans, cold=None):
        self.problem, self.plans, self.calls, self.cold_calls = problem, plans, 0, 0
        if cold is not None:
            outer = self

            class _Solver:
                def solve_multistart(self, task, k=3, seed=0):
                    outer.cold_calls += 1
                    return cold

            self.solver = _Solver()

    def __call__(self, task, warm_start=None):
        p = self.plans[min(self.calls, len(self.plans) - 1)]
        self.calls += 1
        return p


def _straight_plans():
    x0 = (0.1, 0.1, np.pi / 4, 0.0)
    n, T = 80, 2.0
    u = np.zeros((n, 2))
    u[: n // 2, 1], u[n // 2 :, 1] = 1.13, -1.13  # accelerate, then brake: about 1.13 along the diagonal
    good = Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, T / n), horizon=T)
    still = np.zeros((n, 2))
    bad = Plan(controls=still, states=UNICYCLE.rollout_numpy(x0, still, 0.05 / n), horizon=0.05)  # T collapsed
    return DeliveryTask(x0, (0.9, 0.9, np.pi / 4, 0.0)), good, bad


def test_keep_better_follows_the_previous_tail_when_the_new_plan_costs_more():
    from nomj.controllers.mpc import plan_costs

    problem = make("delivery-robot-v2")
    task, good, bad = _straight_plans()
    assert plan_costs(problem, task, [good])[0] < 0.1 * plan_costs(problem, task, [bad])[0]
    for keep in (False, True):
        ctrl = NOMPC(_SequencePlanner(problem, [good, bad]), keep_better=keep)
        ctrl.reset(task)
        ctrl.act(_obs(0.0, task.x0))
        b = ctrl.act(_obs(0.9, task.x0))  # a replan: the planner now answers with the collapsed plan
        assert b.replanned
        if keep:
            assert b.info["kept"] == "previous" and ctrl.kept == 1 and b.plan.horizon == pytest.approx(2.0 - 0.045)
        else:
            assert "kept" not in b.info and b.plan.horizon == pytest.approx(0.05)
    # the other way round the new plan wins
    ctrl = NOMPC(_SequencePlanner(problem, [bad, good]), keep_better=True)
    ctrl.reset(task)
    ctrl.act(_obs(0.0, task.x0))
    b = ctrl.act(_obs(0.9, task.x0))
    assert "kept" not in b.info and b.plan.horizon == pytest.approx(2.0)
    with pytest.raises(ValueError, match="keep_better"):
        NOMPC(_FixedPlanner(good), keep_better=True)


def test_nlp_mpc_recovers_from_a_bad_warm_started_solve_with_cold_starts():
    problem = make("delivery-robot-v2")
    task, good, bad = _straight_plans()
    planner = _SequencePlanner(problem, [bad], cold=good)  # every warm-started solve collapses
    ctrl = NLPMPC(planner, keep_better=True, recover_starts=3)
    ctrl.reset(task)
    a = ctrl.act(_obs(0.0, task.x0))  # the first plan is repeated from cold starts
    assert planner.cold_calls == 1 and a.plan.horizon == pytest.approx(2.0)
    b = ctrl.act(_obs(0.9, task.x0))  # warm solve far worse than the tail: cold starts again
    assert planner.cold_calls == 2 and "kept" not in b.info and b.plan.horizon == pytest.approx(2.0)
    ctrl = NLPMPC(_SequencePlanner(problem, [good, bad]), keep_better=True, recover_starts=0)
    ctrl.reset(task)
    ctrl.act(_obs(0.0, task.x0))
    assert ctrl.act(_obs(0.9, task.x0)).info["kept"] == "previous"  # no cold starts: the tail


def test_the_safest_cheapest_option_is_the_cheapest_clear_one_else_the_widest():
    from nomj.controllers.mpc import pedestrian_gap, safest_cheapest

    assert safest_cheapest([5.0, 1.0, 3.0], [0.2, -0.1, 0.05], margin=0.01) == 2  # the cheap one collides
    assert safest_cheapest([5.0, 1.0, 3.0], [0.2, 0.3, 0.05], margin=0.01) == 1
    assert safest_cheapest([5.0, 1.0, 3.0], [-0.2, -0.1, -0.3], margin=0.01) == 1  # none clear: the widest gap
    xs = np.stack([np.linspace(0.0, 1.0, 11), np.full(11, 0.5), np.zeros(11), np.zeros(11)], 1)
    plan = Plan(controls=np.zeros((10, 2)), states=xs, horizon=1.0)
    ped = Bump((0.5, 0.6), 0.02)  # 0.1 from the path; disc 0.03, robot 0.018 -> gap 0.052
    assert pedestrian_gap(plan, (ped,), 0.018) == pytest.approx(0.1 - 0.03 - 0.018)
    assert pedestrian_gap(plan, (), 0.018) == float("inf")


class _CandidatePlanner:
    """Plans every candidate through the pedestrian (the operator's failure the clearance rule is for)."""

    def __init__(self, problem, first, through):
        self.problem, self.first, self.through, self.calls = problem, first, through, 0

    def __call__(self, task, warm_start=None):
        self.calls += 1
        return self.first

    def plan_and_score(self, task, others, variants=()):
        return self.through, [1.0] + [100.0] * len(others)

    def plan_candidates(self, task, others, variants):
        plans = [self.through] * (1 + len(variants))
        return plans, [1.0] * len(plans) + [100.0] * len(others)  # cheaper than the tail under J


def test_no_mpc_follows_a_clear_tail_over_cheaper_candidates_through_a_pedestrian():
    problem = make("delivery-robot-v3")
    x0 = (0.1, 0.1, np.pi / 4, 0.0)
    n, T = 80, 2.0
    # the first plan bends around (0.5, 0.5); the candidates run straight through it
    s = np.linspace(0, 1, n + 1)
    detour = np.stack([0.1 + 0.8 * s, 0.1 + 0.8 * s + 0.3 * np.sin(np.pi * s), np.zeros(n + 1), np.zeros(n + 1)], 1)
    first = Plan(controls=np.zeros((n, 2)), states=detour, horizon=T)
    line = np.stack([0.1 + 0.8 * s, 0.1 + 0.8 * s, np.zeros(n + 1), np.zeros(n + 1)], 1)
    through = Plan(controls=np.zeros((n, 2)), states=line, horizon=T)
    ped = Bump((0.5, 0.5), 0.02)
    for side, expect_kept in ((True, True), (False, False)):
        ctrl = NOMPC(_CandidatePlanner(problem, first, through), keep_better=True, side_candidates=side)
        ctrl.reset(DeliveryTask(x0, (0.9, 0.9, np.pi / 4, 0.0)))
        ctrl.act(_obs(0.0, x0))  # nothing seen: the first plan
        b = ctrl.act(_obs(0.9, x0, bumps=(ped,), visible=[0]))  # the pedestrian appears on the line
        assert b.replanned
        assert (b.info.get("kept") == "previous") == expect_kept, b.info
        if side:
            assert b.info["clear"] is True and "candidate" in b.info
