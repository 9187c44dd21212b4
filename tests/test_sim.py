"""MuJoCo world: scenes, units, tracking, physics parameters, episodes, contacts."""

import math

import mujoco
import numpy as np
import pytest

from nomj.controllers.open_loop import OpenLoop
from nomj.plan import Plan
from nomj.planners import NLPPlanner
from nomj.problems import UNICYCLE, DeliveryTask, UnicycleTask, Wall, make
from nomj.sim.driver import run_episode
from nomj.sim.physics import PhysicsParams
from nomj.sim.runfolder import read_run, write_run
from nomj.sim.scene import ROBOT_RADIUS, build_scene, inflate_task
from nomj.sim.simulation import EpisodeConfig
from nomj.units import DEFAULT_UNITS, Units


# ---- scenes ----------------------------------------------------------------------------------
def test_golden_structure_unicycle_scene():
    task = make("unicycle").sample_tasks(1, seed=0)[0]
    m = build_scene(task).model
    # free root (7 qpos / 6 dof) + two wheel hinges; pedestrians are mocap bodies (no dofs)
    assert (m.nq, m.nv, m.nu) == (9, 8, 2)
    assert m.nbody == 1 + 3 + 2  # world, robot + 2 wheels, 2 pedestrians
    assert m.ngeom == 1 + 6 + 2  # floor, chassis/mast/2 casters/2 wheels, 2 pedestrians
    assert m.nmocap == 2


def test_golden_structure_delivery_and_maze_scenes():
    task = DeliveryTask(
        (0.05, 0.05, 0.0, 0.0), (0.95, 0.95, 0.0, 0.0), tuple(Wall(*w) for w in make("delivery-v1").config.walls)
    )
    m = build_scene(task).model
    assert (m.nq, m.nv, m.nu, m.nbody, m.ngeom) == (9, 8, 2, 4, 1 + 6 + 3)
    room = make("delivery-onpath-v1").sample_tasks(1, seed=0)[0]
    m = build_scene(room).model
    assert m.ngeom == 1 + 6 + 4 + 3 + len(room.bumps)  # floor, robot, 4 room walls, 3 walls, pedestrians
    maze = make("maze5").sample_tasks(1, seed=0)[0]
    m = build_scene(maze).model
    assert m.ngeom == 1 + 6 + len(maze.walls) and m.nbody == 4


def test_scene_geometry_follows_units_and_sigma_rule():
    units = Units(length=8.0, time=10.0)
    task = DeliveryTask(
        (0.1, 0.2, 0.5, 0.0),
        (0.9, 0.9, 0.0, 0.0),
        (Wall(0.5, 0.7, 0.67, 0.7),),
        (make("delivery").sample_tasks(30, 1)[-1].bumps or ())[:1],
    )
    scene = build_scene(task, units)
    m, d = scene.model, mujoco.MjData(scene.model)
    mujoco.mj_forward(m, d)
    wall = scene.wall_geoms[0]
    np.testing.assert_allclose(m.geom_size[wall, :2], [0.1 * 8.0, 0.015 * 8.0])
    np.testing.assert_allclose(d.geom_xpos[wall, :2], [0.6 * 8.0, 0.685 * 8.0])
    np.testing.assert_allclose(d.qpos[:2], [0.8, 1.6])  # start pose in meters
    assert math.isclose(2 * math.atan2(d.qpos[6], d.qpos[3]), 0.5)  # heading
    if task.bumps:
        assert m.geom_size[scene.pedestrian_geoms[0], 0] == pytest.approx(1.5 * task.bumps[0].sigma * 8.0)


def test_units_round_trip():
    u = DEFAULT_UNITS
    s = np.array([0.3, 0.7, 1.2, 0.9])
    np.testing.assert_allclose(u.state_to_paper(u.state_to_si(s)), s)
    assert u.state_to_si(s)[3] == pytest.approx(0.9 * u.length / u.time)
    np.testing.assert_allclose(u.controls_to_si([[2.0, 3.0]])[0], [2.0 / u.time, 3.0 * u.length / u.time**2])
    with pytest.raises(ValueError, match="units"):
        Units(length=0.0)


def test_inflated_walls_grow_by_the_robot_radius():
    task = DeliveryTask((0.05, 0.05, 0, 0), (0.9, 0.9, 0, 0), (Wall(0.5, 0.7, 0.67, 0.7),))
    grown = inflate_task(task, ROBOT_RADIUS / 10.0)
    w = grown.walls[0]
    assert (w.x_left, w.x_right) == pytest.approx((0.482, 0.718)) and w.y_top == pytest.approx(0.718)


# ---- tracking -------------------------------------------------------------------------------
def _straight_plan(x0, speed, horizon=1.0, n=40):
    """Accelerate to ``speed`` over the first quarter, then cruise (paper units)."""
    u = np.zeros((n, 2))
    u[: n // 4, 1] = speed / (horizon / 4)
    states = UNICYCLE.rollout_numpy(x0, u, horizon / n)
    return Plan(controls=u, states=states, horizon=horizon)


def test_nominal_tracking_ends_where_the_analytic_rollout_ends():
    problem = make("unicycle")
    planner = NLPPlanner(problem)
    for task in problem.sample_tasks(3, seed=21):
        scene = build_scene(task)
        ctrl = OpenLoop(planner)
        res = run_episode(
            scene, ctrl, config=EpisodeConfig(max_time=20.0, stop_on_collision=False, goal_tolerance=1e-9)
        )
        end = ctrl.plan.states[-1, :2] * DEFAULT_UNITS.length
        final = np.array(res.records[-1]["qpos"][:2])
        assert np.linalg.norm(final - end) < 0.02 * DEFAULT_UNITS.length  # 2 % of the arena


def test_a_plan_into_a_wall_is_a_collision_and_one_5cm_clear_is_not():
    x0 = (0.2, 0.5, 0.0, 0.0)
    plan = _straight_plan(x0, speed=0.5)  # ends at x ≈ 0.2 + 0.5·0.875 ≈ 0.64
    into = DeliveryTask(x0, (0.9, 0.5, 0, 0), (Wall(0.5, 0.55, 0.3, 0.7),))
    res = run_episode(build_scene(into), OpenLoop(plan=plan), config=EpisodeConfig(max_time=25.0))
    assert res.metrics["termination"] == "collision" and res.metrics["collision_with"] == "wall_0"
    gap = 0.05  # meters between the footprint disc and the wall
    y_bottom = 0.5 + (ROBOT_RADIUS + gap) / DEFAULT_UNITS.length
    clear = DeliveryTask(x0, (0.9, 0.5, 0, 0), (Wall(0.4, 0.6, y_bottom, 0.8),))
    res = run_episode(build_scene(clear), OpenLoop(plan=plan), config=EpisodeConfig(max_time=25.0))
    assert res.metrics["termination"] != "collision"
    assert 0.0 < res.metrics["min_clearance_m"] < gap + 0.02
    assert res.metrics["min_clearance_with"] == "wall_0"


# ---- physics parameters ---------------------------------------------------------------------
class _Constant:
    name = "constant"

    def __init__(self, wheels):
        self.wheels = np.asarray(wheels, float)

    def reset(self, task):
        pass

    def act(self, obs):
        from nomj.api.types import Action

        return Action(self.wheels)


def _spin_up_slip(friction):
    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0, 0))
    scene = build_scene(task)
    params = PhysicsParams(floor_friction=friction, force_limit=2.0)
    res = run_episode(scene, _Constant([35.0, 35.0]), params, EpisodeConfig(max_time=0.4, goal_tolerance=1e-9))
    q = np.array(res.records[-1]["qpos"])
    travelled = np.hypot(*(q[:2] - np.array([5.0, 5.0])))
    wheel_angle = 0.5 * (q[7] + q[8])
    return 1.0 - travelled / (wheel_angle * 0.08)


@pytest.mark.parametrize("timestep", [0.005, 0.0125])  # the default step and the stress tier's
def test_the_robot_rolls_at_its_wheel_command_without_hopping(timestep):
    """A constant 1.36 m/s wheel command on the flat floor: after the ramp the base rolls at it, both
    wheels on the floor. With MuJoCo's stiff default contact on the casters the base bounced off a
    caster and the wheels left the floor (5 ms: 0.89 m/s mean, swinging 0.17-1.24 m/s, the wheels
    off 56 % of the time; 12.5 ms: 0.28 m/s); the casters are sprung (scenes/robot.xml)."""
    from types import SimpleNamespace

    from nomj.sim.scene import robot_model
    from nomj.sim.simulation import robot_state

    model, actuators, _ = robot_model()
    root = SimpleNamespace(root_qpos=0, root_qvel=0)  # the arena's one free joint: the robot's
    model.opt.timestep = timestep
    data = mujoco.MjData(model)
    wheels = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("wheel_left", "wheel_right")}
    speeds, grounded = [], []
    while data.time < 4.0:
        data.ctrl[actuators] = min(data.time / 0.45, 1.0) * 17.0  # rad/s: 1.36 m/s at the rim
        mujoco.mj_step(model, data)
        if data.time > 1.0:
            speeds.append(robot_state(root, data)[3])  # the forward speed a controller is told
            touching = {int(g) for c in data.contact[: data.ncon] for g in (c.geom1, c.geom2)}
            grounded.append(wheels <= touching)
    speeds = np.array(speeds)
    assert speeds.mean() > 1.2 and speeds.min() > 0.9, (speeds.mean(), speeds.min())
    assert np.mean(grounded) > 0.75, np.mean(grounded)


def test_doubling_friction_reduces_wheel_slip():
    low, high = _spin_up_slip(0.4), _spin_up_slip(0.8)
    assert low > 0.5  # 25 N at each rim spins the wheels out on a μ = 0.4 floor
    assert high < 0.7 * low  # and they grip measurably better with twice the friction


def test_physics_params_write_the_model_arrays_they_name():
    scene = build_scene(make("unicycle").sample_tasks(1, seed=0)[0])
    m = scene.model
    base_mass = m.body_mass[scene.robot_body]
    base_gain = m.actuator_gainprm[scene.wheel_actuators[0], 0]
    p = PhysicsParams(mass_scale=1.5, wheel_radius_error=0.1, actuator_gain=2.0, force_limit=2.5, timestep=0.004)
    p.apply(scene)
    assert m.body_mass[scene.robot_body] == pytest.approx(1.5 * base_mass)
    assert m.geom_size[scene.wheel_geoms[0], 0] == pytest.approx(0.088)
    assert m.actuator_gainprm[scene.wheel_actuators[0], 0] == pytest.approx(2 * base_gain)
    assert m.actuator_biasprm[scene.wheel_actuators[0], 2] == pytest.approx(-2 * base_gain)
    assert tuple(m.actuator_forcerange[scene.wheel_actuators[1]]) == (-2.5, 2.5)
    assert m.opt.timestep == 0.004
    PhysicsParams().apply(scene)  # applying nominal restores the model
    assert m.body_mass[scene.robot_body] == pytest.approx(base_mass)
    assert m.geom_size[scene.wheel_geoms[0], 0] == pytest.approx(0.08)
    with pytest.raises(ValueError, match="mass_scale"):
        PhysicsParams(mass_scale=0.0)


def test_latency_delays_the_response():
    from nomj.sim.physics import Disturbances

    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0, 0))
    cfg = EpisodeConfig(max_time=0.5, goal_tolerance=1e-9)
    now = run_episode(build_scene(task), _Constant([10.0, 10.0]), PhysicsParams(), cfg)
    late = run_episode(
        build_scene(task), _Constant([10.0, 10.0]), PhysicsParams(), cfg, disturbances=Disturbances(action_delay=6)
    )
    moved = lambda r: abs(r.records[-1]["qpos"][0] - 5.0)  # noqa: E731
    assert moved(now) > 0.1 and moved(late) < 0.5 * moved(now)
    assert late.records[3]["applied"] == [0.0, 0.0] and now.records[3]["applied"] == [10.0, 10.0]


# ---- episodes -------------------------------------------------------------------------------
def test_controller_fault_is_recorded_and_nothing_is_lost(tmp_path):
    class Faulty(_Constant):
        calls = 0

        def act(self, obs):
            self.calls += 1
            if self.calls > 5:
                raise RuntimeError("planner exploded")
            return super().act(obs)

    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0, 0))
    res = run_episode(build_scene(task), Faulty([5.0, 5.0]), config=EpisodeConfig(max_time=5.0))
    assert res.metrics["termination"] == "fault" and "planner exploded" in res.metrics["fault"]
    assert len(res.records) == 6
    run_dir = write_run(tmp_path / "run", res, task, {"note": "fault"})
    task2, cfg, steps, plans = read_run(run_dir)
    assert task2 == task and len(steps) == 6 and cfg["note"] == "fault"


def test_goal_termination_and_metrics():
    x0 = (0.2, 0.5, 0.0, 0.0)
    plan = _straight_plan(x0, speed=0.5)
    task = UnicycleTask(x0, (0.5, 0.5, 0.0, 0.0))
    res = run_episode(build_scene(task), OpenLoop(plan=plan), config=EpisodeConfig(max_time=25.0))
    m = res.metrics
    assert m["termination"] == "goal" and m["success"] and m["final_distance"] <= 0.03
    assert m["path_length_m"] == pytest.approx(10 * (0.5 - 0.2 - 0.03), abs=0.15)
    assert m["real_time_factor"] > 1


def test_robot_planning_view_is_the_grown_delivery_task():
    from nomj.problems.registry import PEDESTRIAN_PLANNING_HEIGHT, PEDESTRIAN_PLANNING_MARGIN, ROBOT_PLANNING_MARGIN
    from nomj.sim.scene import planning_margin, robot_view

    assert ROBOT_PLANNING_MARGIN == pytest.approx(planning_margin(extra=0.3))
    tasks = make("delivery-v1").sample_tasks(6, seed=0)
    assert any(t.bumps for t in tasks)
    robot = make("delivery-robot-v2")
    assert robot.family_id == "delivery-robot-v2"
    for task in tasks:
        grown = robot_view(task)
        np.testing.assert_allclose([w.as_tuple() for w in grown.walls], [w.as_tuple() for w in robot.walls], atol=1e-9)
        for b, g in zip(task.bumps, grown.bumps):
            assert 1.5 * g.sigma == pytest.approx(1.5 * b.sigma + PEDESTRIAN_PLANNING_MARGIN)
            assert g.sigma == pytest.approx(robot.config.sigma, abs=1e-6) and g.height == robot.config.bump_height
            assert g.height == PEDESTRIAN_PLANNING_HEIGHT and g.center == b.center


def test_young_gc_sets_the_old_objects_aside_and_gives_them_back():
    import gc
    import weakref

    from nomj.sim.driver import young_gc

    class Node:
        pass

    a = Node()
    a.self = a  # a reference cycle: only the cyclic collector frees it
    dead = weakref.ref(a)
    gc.collect()
    with young_gc():
        assert gc.get_freeze_count() > 0  # the objects alive at entry are out of the collector's walk
        with young_gc():  # nested: the outer block keeps the freeze
            pass
        assert gc.get_freeze_count() > 0
        del a
        gc.collect()
        assert dead() is not None  # frozen: the cycle is not collected inside the block
    assert gc.get_freeze_count() == 0
    gc.collect()
    assert dead() is None  # given back: the cycle that became garbage inside is collected after


def test_a_walker_who_walks_into_a_robot_at_rest_is_at_fault_and_the_episode_fails_the_same():
    from nomj.eval.episode.runner import pedestrian_motion
    from nomj.metrics import ending_counts
    from nomj.problems.tasks import Bump

    walker = Bump((0.2, 0.5), 0.02, velocity=(0.6, 0.0))  # 0.3 m/s along +x through where the robot is
    task = DeliveryTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0), (), (walker,))
    ends = {}
    # at rest; backing into it; creeping (0.05 m/s) toward it, which is still at rest
    for name, wheels in (("still", [0.0, 0.0]), ("toward", [-20.0, -20.0]), ("creep", [-1.0, -1.0])):
        res = run_episode(
            build_scene(task),
            _Constant(wheels),
            config=EpisodeConfig(max_time=30.0),
            pedestrian_motion=pedestrian_motion(task, DEFAULT_UNITS),
        )
        m = res.metrics
        assert m["termination"] == "collision" and m["collision_with"] == "ped_0" and not m["success"]
        ends[name] = m["collision_fault"]
    assert ends == {"still": "walker", "toward": "robot", "creep": "walker"}
    # a pedestrian who stands (in a task where another walks) is never at fault: the robot creeps into it
    standing = DeliveryTask(
        (0.5, 0.5, 0.0, 0.0),
        (0.9, 0.9, 0.0, 0.0),
        (),
        (Bump((0.56, 0.5), 0.02), Bump((0.1, 0.9), 0.02, velocity=(0.1, 0.0))),
    )
    res = run_episode(
        build_scene(standing),
        _Constant([1.0, 1.0]),
        config=EpisodeConfig(max_time=30.0),
        pedestrian_motion=pedestrian_motion(standing, DEFAULT_UNITS),
    )
    assert res.metrics["collision_with"] == "ped_0" and res.metrics["collision_fault"] == "robot"
    rows = [
        {"termination": "collision", "collision_with": "ped_0", "collision_fault": "walker"},
        {"termination": "collision", "collision_with": "ped_1", "collision_fault": "robot"},
        {"termination": "goal", "collision_with": "", "collision_fault": ""},
    ]
    counts = ending_counts(rows)
    assert counts["collisions_pedestrian"] == 2 and counts["collisions_walker_fault"] == 1
