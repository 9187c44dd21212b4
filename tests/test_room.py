"""The room (issue 9): boundary walls, leaving the arena, pedestrians on the way, a robot that
does not rock, a lidar that sees what a real one would, and a main job that meets a pedestrian."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from conftest import assert_float32_close

from nomj.controllers.open_loop import OpenLoop
from nomj.plan import Plan
from nomj.problems import ROOM_WALLS, UNICYCLE, DeliveryTask, Wall, make
from nomj.problems.paths import distance_to_path, segment_hits_box, shortest_path
from nomj.sim.driver import run_episode
from nomj.sim.scene import ROBOT_RADIUS, SceneOptions, build_scene
from nomj.sim.sensing import LidarSensor, RadiusSensor
from nomj.sim.simulation import EpisodeConfig


def _tilt_deg(records) -> float:
    """Largest angle (deg) between the chassis' up axis and the vertical."""
    return max(
        math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (r["qpos"][4] ** 2 + r["qpos"][5] ** 2))))) for r in records
    )


def _straight(x0, heading, speed=0.6, horizon=2.0, n=40):
    """Accelerate to ``speed`` over the first quarter along ``heading``, then cruise (paper units)."""
    u = np.zeros((n, 2))
    u[: n // 4, 1] = speed / (horizon / 4)
    x0 = (x0[0], x0[1], heading, 0.0)
    return Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, horizon / n), horizon=horizon), x0


# ---- the room --------------------------------------------------------------------------------
def test_room_families_have_the_four_boundary_walls_and_starts_inside():
    for fid in ("delivery-v2", "delivery-onpath-v1", "delivery-v3", "delivery-onpath-v2"):
        for task in make(fid).sample_tasks(50, seed=1):
            assert [w.as_tuple() for w in task.walls[:4]] == [tuple(w) for w in ROOM_WALLS]
            for p in (task.x0[:2], task.target[:2]):  # start and target clear of every wall by > the robot
                assert min(w.distance(p) for w in task.walls) > 2 * ROBOT_RADIUS / 10
    # the old id keeps its three walls and no room
    assert len(make("delivery-v1").walls) == 3


def test_the_w3_versions_keep_the_tasks_and_change_only_the_planner():
    """delivery-onpath-v2 / delivery-v3 are the old tasks seed for seed, planned by delivery-robot-v4
    (w3 = 1000, otherwise v3's view); the old ids keep delivery-robot-v3, and the default is new."""
    from nomj.eval.episode.spec import DEFAULT_FAMILY, EpisodeSpec, scenario_of
    from nomj.problems.registry import ROBOT_TERMINAL_WEIGHT

    for old, new in (("delivery-onpath-v1", "delivery-onpath-v2"), ("delivery-v2", "delivery-v3")):
        pairs = zip(make(old).sample_tasks(30, seed=2), make(new).sample_tasks(30, seed=2))
        assert all(a.to_json() == b.to_json() for a, b in pairs)
        assert scenario_of(EpisodeSpec(family=old)).planner_id == "delivery-robot-v3"
        assert scenario_of(EpisodeSpec(family=new)).planner_id == "delivery-robot-v4"
        assert make(new).config.w3 == ROBOT_TERMINAL_WEIGHT == 5 * make(old).config.w3
    v3, v4 = (dataclasses.asdict(make(f).config) for f in ("delivery-robot-v3", "delivery-robot-v4"))
    changed = {k for k in v3 if v3[k] != v4[k]}
    assert changed == {"w3", "near_start", "near_start_placement", "min_bumps"}, changed
    assert v4["w3"] == ROBOT_TERMINAL_WEIGHT and DEFAULT_FAMILY == "delivery-onpath-v2"


def test_planner_view_grows_the_room_outwards_and_matches_the_family():
    """robot_view's walls (Wall.grown) are the walls delivery-robot-v3 trains on."""
    from nomj.eval.episode.spec import EpisodeSpec, planning_view, sample_task

    spec = EpisodeSpec(family="delivery-onpath-v1", seed=4)
    _, task = sample_task(spec)
    view = planning_view(spec)(task)
    fam = make("delivery-robot-v3")
    np.testing.assert_allclose([w.as_tuple() for w in view.walls], [w.as_tuple() for w in fam.walls], atol=1e-6)
    bottom = Wall(*ROOM_WALLS[0]).grown(0.05)
    assert bottom.y_bottom == pytest.approx(ROOM_WALLS[0][2] - 0.05) and bottom.y_top == pytest.approx(0.07)
    inner = Wall(0.01, 0.2, 0.3, 0.4).grown(0.05)
    assert inner.x_left == 0.0  # a side inside the square stops at its edge
    assert [b.sigma for b in view.bumps] == pytest.approx([fam.config.sigma] * len(view.bumps))
    assert [b.height for b in view.bumps] == pytest.approx([fam.config.bump_height] * len(view.bumps))


def test_a_robot_driven_at_a_boundary_wall_ends_as_a_wall_collision():
    room = make("delivery-v2").sample_tasks(1, seed=0)[0]
    plan, x0 = _straight((0.5, 0.9), math.pi / 2)  # up, into the top wall
    task = dataclasses.replace(room, x0=x0, bumps=())
    res = run_episode(build_scene(task), OpenLoop(plan=plan), config=EpisodeConfig(max_time=30.0))
    m = res.metrics
    assert m["termination"] == "collision" and m["collision_with"] == "wall_1", m
    assert res.records[-1]["state"][1] < 0.98  # stopped at the wall's face, inside the room


def test_a_plan_that_leaves_an_arena_without_walls_ends_as_left_arena():
    plan, x0 = _straight((0.5, 0.9), math.pi / 2)
    task = DeliveryTask(x0, (0.5, 0.1, 0.0, 0.0), tuple(Wall(*w) for w in make("delivery-v1").config.walls))
    res = run_episode(build_scene(task), OpenLoop(plan=plan), config=EpisodeConfig(max_time=30.0))
    m = res.metrics
    assert m["termination"] == "left_arena" and not m["success"], m
    assert 1.0 + ROBOT_RADIUS / 10 < res.records[-1]["state"][1] < 1.05


# ---- pedestrians on the way ------------------------------------------------------------------
def test_shortest_path_goes_around_a_wall_and_not_through_it():
    wall = (0.4, 0.6, 0.0, 0.7)
    path = shortest_path((0.2, 0.2), (0.8, 0.2), [wall], clearance=0.05)
    grown = (0.35, 0.65, -0.05, 0.75)
    assert not any(segment_hits_box(a, b, grown) for a, b in zip(path[:-1], path[1:]))
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length == pytest.approx(2 * math.hypot(0.15, 0.55) + 0.3, rel=1e-4)  # over the grown top corners
    # a start inside a grown wall may leave it
    out = shortest_path((0.37, 0.2), (0.1, 0.2), [wall], clearance=0.05)
    assert len(out) == 2


def test_onpath_sampler_puts_a_hidden_pedestrian_on_the_reference_path():
    problem = make("delivery-onpath-v1")
    c = problem.config
    for task in problem.sample_tasks(200, seed=7):
        assert c.min_bumps <= len(task.bumps) <= c.max_bumps and task.bumps
        path = problem.reference_path(task.x0, task.target)
        for b in task.bumps:
            assert distance_to_path(b.center, path) <= c.path_offset + 1e-9
            assert np.max(np.abs(np.subtract(b.center, task.x0[:2]))) > c.hidden_radius  # unseen from the start
            assert math.dist(b.center, task.target[:2]) > c.target_clearance
            assert min(w.distance(b.center) for w in task.walls) >= c.wall_clearance * c.sigma
    # the paper's placement stays its own family
    paper = make("delivery-v2").sample_tasks(200, seed=7)
    assert any(len(t.bumps) == 0 for t in paper)


def test_near_start_placement_ahead_puts_pedestrians_on_the_way():
    problem = make("delivery-robot-v3", near_start_placement="ahead")
    c = problem.config
    ahead = 0
    tasks = problem.sample_tasks(400, seed=3)
    for task in tasks:
        start, goal = np.array(task.x0[:2]), np.array(task.target[:2])
        e = (goal - start) / np.linalg.norm(goal - start)
        for b in task.bumps:
            rel = np.array(b.center) - start
            along, side = rel @ e, abs(rel @ np.array([-e[1], e[0]]))
            ahead += bool(1.5 * c.sigma <= along <= c.near_start_radius and side <= c.path_offset + 1e-12)
    n = sum(len(t.bumps) for t in tasks)
    assert 0.35 * n < ahead < 0.65 * n  # near_start = 0.5 of them, the rest anywhere in the box


def test_route_guess_finds_the_way_around_the_walls_that_the_zero_guess_misses():
    from nomj.controllers.mpc import plan_collides
    from nomj.solvers import NLPSolver

    problem = make("delivery-robot-v3")
    solver = NLPSolver(problem, "ipopt")
    task = dataclasses.replace(
        problem.sample_tasks(1, seed=0)[0], x0=(0.12, 0.12, 0.0, 0.0), target=(0.6, 0.9, math.pi / 2, 0.0), bumps=()
    )
    best = solver.solve_multistart(task, k=3)
    assert best.success and plan_collides(task, best) is None
    assert np.linalg.norm(best.states[-1, :2] - np.array(task.target[:2])) < 0.02


# ---- a robot, and a lidar ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def no_pedestrian_pair():
    """The same seeded room task without pedestrians, NO-MPC under radius and lidar sensing."""
    from nomj.controllers.mpc import NOMPC
    from nomj.eval.episode.runner import make_planner
    from nomj.eval.episode.spec import EpisodeSpec, planning_view, sample_task

    torch.set_num_threads(1)
    spec = EpisodeSpec(family="delivery-v2", seed=11)
    _, task = sample_task(spec)
    task = dataclasses.replace(task, bumps=())
    planner = make_planner(spec)
    out = {}
    for kind, sensor, rays in (("radius", RadiusSensor(0.15), 0), ("lidar", LidarSensor(), 72)):
        scene = build_scene(task, options=SceneOptions(lidar_rays=rays, lidar_range=1.5))
        ctrl = NOMPC(planner, task_view=planning_view(spec), keep_better=True)
        out[kind] = run_episode(scene, ctrl, config=EpisodeConfig(max_time=30.0), sensor=sensor)
    return out


def test_lidar_and_radius_episodes_without_pedestrians_execute_the_same_trajectory(no_pedestrian_pair):
    radius, lidar = no_pedestrian_pair["radius"], no_pedestrian_pair["lidar"]
    assert len(radius.records) == len(lidar.records) > 100
    np.testing.assert_allclose([r["qpos"] for r in lidar.records], [r["qpos"] for r in radius.records], atol=1e-9)
    assert all(r["detections"]["estimates"] == [] for r in lidar.records if "detections" in r)
    assert any(r["detections"]["returns"] > 0 for r in lidar.records if "detections" in r)  # it sees the walls
    assert lidar.metrics["interaction"] is False


def test_the_base_does_not_rock(no_pedestrian_pair):
    for res in no_pedestrian_pair.values():
        assert _tilt_deg(res.records) < 2.0


def test_lidar_drops_returns_and_discards_floor_hits():
    import mujoco

    task = DeliveryTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0, 0), tuple(Wall(*w) for w in ROOM_WALLS))
    scene = build_scene(task, options=SceneOptions(lidar_rays=90, lidar_range=7.0))  # corners 6.8 m away
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    assert len(LidarSensor().hits(scene, data)) == 90  # the room's walls, all around
    dropped = LidarSensor(dropout=0.5, seed=1).hits(scene, data)
    assert 25 < len(dropped) < 65
    # tilt the ring 15 deg: the rays on the low side now meet the floor, which is not an obstacle
    q = data.qpos[scene.root_qpos + 3 : scene.root_qpos + 7]
    q[:] = [math.cos(math.radians(7.5)), 0.0, math.sin(math.radians(7.5)), 0.0]
    mujoco.mj_forward(scene.model, data)
    visible, det = LidarSensor()(scene, data, np.array([5.0, 5.0, 0.0, 0.0]))
    assert visible == [] and det["phantoms"] == 0 and det["hits"] < 90
    with pytest.raises(ValueError, match="lidar_dropout"):
        LidarSensor(dropout=1.0)
    with pytest.raises(ValueError, match="lidar_noise"):
        LidarSensor(noise=float("nan"))


def test_noisy_lidar_sees_walls_as_walls_and_one_pedestrian_as_one():
    """With 0.2 m of range noise the wall filter and the clustering widen with the noise (3σ): near a
    wall and a pedestrian the scans report the pedestrian once, and no phantoms (with the fixed
    0.05 m / 0.25 m of before, 1-4 phantoms or fragments a scan)."""
    import mujoco

    from nomj.problems import Bump

    walls = tuple(Wall(*w) for w in ROOM_WALLS)
    task = DeliveryTask((0.12, 0.3, 0.0, 0.0), (0.9, 0.9, 0, 0), walls, (Bump((0.22, 0.3), 0.02, 1.0),))
    scene = build_scene(task, options=SceneOptions(lidar_rays=72, lidar_range=1.5))
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    counts = {}
    for label, kw in (("noisy", {}), ("fixed", dict(wall_tolerance=0.05, cluster_gap=0.25))):
        sensor = LidarSensor(noise=0.2, dropout=0.1, seed=3, **kw)
        counts[label] = [len(sensor(scene, data, np.array([1.2, 3.0, 0.0, 0.0]))[0]) for _ in range(40)]
    assert np.mean(np.array(counts["noisy"]) == 1) >= 0.8, counts["noisy"]
    assert np.mean(np.array(counts["fixed"]) == 1) < 0.5, counts["fixed"]  # the old defaults, for contrast
    assert LidarSensor().wall_tolerance == 0.05 and LidarSensor().cluster_gap == 0.25  # noise-free unchanged


# ---- the main job ---------------------------------------------------------------------------
def test_the_main_jobs_seed_meets_a_pedestrian_and_replans(tmp_path):
    from nomj.eval.episode.runner import run, summary
    from nomj.eval.episode.spec import EpisodeSpec

    torch.set_num_threads(1)
    ep = run(EpisodeSpec(video=False), out_root=tmp_path, progress=False)
    m = ep.metrics
    assert ep.task.bumps and m["interaction"] and m["first_detection_t"] > 0
    assert m["success"], m
    t_seen = m["first_detection_t"]
    assert any(p["t"] >= t_seen for p in ep.result.plans)  # a new plan after the detection
    assert _tilt_deg(ep.result.records) < 2.0
    xy = np.array([r["state"][:2] for r in ep.result.records])
    assert xy.min() > 0.02 and xy.max() < 0.98  # inside the room all the way
    text = summary(ep)
    assert "seen" in text and "replanned" in text and "side candidates: the new plan is candidate" in text


# ---- NO-MPC's side candidates ------------------------------------------------------------------
def test_side_views_put_a_ghost_beside_each_visible_pedestrian_across_the_line_of_sight():
    from nomj.controllers.mpc import SIDE_OFFSETS, side_views
    from nomj.problems import Bump

    x0 = (0.2, 0.2, 0.0, 0.0)
    ped = Bump((0.4, 0.2), 0.05)  # straight ahead along +x: the line of sight's normal is +y
    one = DeliveryTask(x0, (0.9, 0.9, 0.0, 0.0), (), (ped,))
    views = side_views(one, max_bumps=2)
    assert len(views) == len(SIDE_OFFSETS)
    for view, off in zip(views, SIDE_OFFSETS):
        assert view.bumps[0] == ped and view.x0 == x0 and view.target == one.target
        np.testing.assert_allclose(view.bumps[1].center, (0.4, 0.2 + off * 0.05), atol=1e-12)
        assert view.bumps[1].sigma == ped.sigma
    # two visible, two slots: the ghost views keep the pedestrian they flank, and the shifted views keep both
    other = Bump((0.2, 0.5), 0.02)
    two = dataclasses.replace(one, bumps=(ped, other))
    views = side_views(two, max_bumps=2)
    assert len(views) == 2 * 2 * len(SIDE_OFFSETS) and all(len(v.bumps) == 2 for v in views)
    ghosts, shifted = views[0::2], views[1::2]  # per pedestrian and offset: the ghost view, the shifted one
    for k, (g, sh) in enumerate(zip(ghosts, shifted)):
        j = k // len(SIDE_OFFSETS)
        flanked = (ped, other)[j]
        assert g.bumps[0] == flanked and g.bumps[1] not in (ped, other)  # the other pedestrian dropped
        assert sh.bumps[1 - j] == (ped, other)[1 - j] and sh.bumps[j] == g.bumps[1]  # j moved where the ghost stood
    assert side_views(dataclasses.replace(one, bumps=()), max_bumps=2) == []


def test_plan_and_score_returns_the_cheapest_candidate_under_the_true_view():
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.controllers.mpc import plan_costs, shift_plan, side_views
    from nomj.planners import OperatorPlanner

    planner = OperatorPlanner.from_checkpoint(shipped_checkpoint("delivery-robot-v3"))
    problem = planner.problem
    tasks = [t for t in problem.sample_tasks(12, seed=21) if t.bumps][:4]
    picked = set()
    for task in tasks:
        variants = side_views(task, problem.config.max_bumps)
        tail = shift_plan(planner(task), 0.04)
        plan, (c_plan, c_tail) = planner.plan_and_score(task, [tail], variants)
        candidates = [planner(v) for v in (task, *variants)]
        costs = plan_costs(problem, task, candidates)
        best = plan.extra["candidate"]
        picked.add(best)
        assert c_plan == pytest.approx(min(costs), rel=1e-4) and costs[best] == pytest.approx(min(costs), rel=1e-4)
        assert_float32_close(plan.controls, candidates[best].controls)
        assert c_tail == pytest.approx(plan_costs(problem, task, [tail])[0], rel=1e-4)
        assert c_plan <= costs[0] + 1e-6  # never worse than the single forward pass
    assert picked - {0}  # some task is planned better by a candidate than by its own view


def test_side_candidates_take_the_robot_round_a_pedestrian_the_single_pass_runs_into():
    """Seed 4010 (a selection seed): the single forward pass plans through the pedestrian it meets
    head-on 1.7 m ahead (J 137 against IPOPT's 31); with the side candidates the robot goes round."""
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    torch.set_num_threads(1)
    outcomes = {}
    for side in (False, True):
        spec = EpisodeSpec(seed=4010, video=False, side_candidates=side)
        outcomes[side] = run(spec, progress=False, write=False, t_ref=50.0).metrics
    assert outcomes[False]["termination"] == "collision" and outcomes[False]["collision_with"].startswith("ped")
    assert outcomes[True]["success"] and outcomes[True]["interaction"]


def test_companion_candidates_are_scored_under_the_main_cost():
    """OperatorEnsemble: v4's candidates then v3's for the same views, every cost J under v4's problem."""
    from nomj.controllers.mpc import side_views
    from nomj.eval.episode.runner import make_planners
    from nomj.eval.episode.spec import EpisodeSpec, planning_view, sample_task
    from nomj.planners import OperatorEnsemble
    from nomj.solvers import evaluate_costs

    spec = EpisodeSpec(seed=4022)
    planner = make_planners(spec).main
    assert isinstance(planner, OperatorEnsemble) and planner.problem.family_id == "delivery-robot-v4"
    assert not isinstance(make_planners(dataclasses.replace(spec, companions=False)).main, OperatorEnsemble)
    task = planning_view(spec)(sample_task(spec)[1])
    task = dataclasses.replace(task, bumps=task.bumps[:1], x0=(*task.bumps[0].center[:1], 0.2, 1.0, 0.3))
    variants = side_views(task, 2)
    plans, costs = planner.plan_candidates(task, [], variants)
    k = len(variants) + 1
    assert len(plans) == len(costs) == 2 * k
    assert [p.extra["candidate"] for p in plans] == list(range(2 * k))
    assert [p.extra.get("operator") for p in plans[k:]] == ["delivery-robot-v3"] * k
    np.testing.assert_allclose(costs, evaluate_costs(planner.problem, task, plans), rtol=1e-4)
    v3 = planner.companions[0]
    assert not np.allclose(costs[k:], evaluate_costs(v3.problem, task, plans[k:]), rtol=1e-3)  # w3 differs


@pytest.mark.parametrize(
    "seed,alone,family",
    [(4038, dict(companions=False), "delivery-onpath-v2"), (4169, {}, "delivery-onpath-v1")],
    ids=["v4-alone-collides", "v3-alone-stalls"],
)
def test_both_operators_candidates_reach_the_target_where_either_alone_fails(seed, alone, family):
    """Selection seeds: v4's operator alone runs into a pedestrian (4038), v3's alone stands still
    beside one until the time limit (4169); the default, v4 with v3 as companion, reaches the target.
    (4038 since the sprung casters, scenes/robot.xml: on 4022 both now collide; of the selection seeds
    where v4 alone collides, the pair reaches the target on 11 of 17.)"""
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    torch.set_num_threads(1)
    single = run(EpisodeSpec(family=family, seed=seed, video=False, **alone), progress=False, write=False, t_ref=50.0)
    assert single.metrics["termination"] == ("collision" if seed == 4038 else "timeout"), single.metrics
    both = run(EpisodeSpec(seed=seed, video=False), progress=False, write=False, t_ref=50.0)
    assert both.metrics["success"] and both.metrics["interaction"], both.metrics


def test_a_plan_that_brakes_to_rest_far_from_the_target_triggers_the_nlp_recovery():
    """NLP-MPC's recovery check: a plan ending short of the target, or one that reaches it but
    first stands still (brake-first local optimum of warm-started IPOPT), asks for cold starts;
    a plan that moves on does not; the check runs on every recover_every-th replan only."""
    from nomj.controllers.mpc import MPCController

    x0, target = (0.2, 0.2, math.pi / 4, 0.0), (0.8, 0.8, math.pi / 4, 0.0)
    view = DeliveryTask(x0, target, ())
    dt = 1.414 / 80
    moving, _ = _straight(x0[:2], math.pi / 4, speed=0.8485 / (1.414 * 0.875), horizon=1.414, n=80)
    short, _ = _straight(x0[:2], math.pi / 4, speed=0.3, horizon=1.414, n=80)
    u = np.zeros((80, 2))  # stand still for a quarter of the plan, then accelerate and cruise to the target
    u[20:30, 1] = 0.8485 / (55 * dt) / (10 * dt)
    brake = Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, dt), horizon=1.414)
    for p in (moving, brake):  # both reach the target
        assert np.hypot(*(p.states[-1, :2] - np.asarray(target[:2]))) < 0.02

    def check(plan):
        c = MPCController(planner=None)
        c.reset(view)
        return c._short(plan, view)

    assert not check(moving)
    assert check(short) and check(brake)
    c = MPCController(planner=None)
    c.reset(view)
    assert [c._short(brake, view) for _ in range(5)] == [True, False, False, False, True]


def test_the_nlp_plans_around_more_pedestrians_than_its_family_samples():
    """A lidar's estimates or NLP-MPC's memory can hold more pedestrians than max_bumps (2): the
    NLP hands such a view to a wider NLP, built once (before: 'bump_c has shape (3, 2), the NLP was
    built for (2, 2)', 2 faults in 100 held-out NLP-MPC lidar episodes)."""
    from nomj.problems import Bump
    from nomj.solvers import NLPSolver

    problem = make("delivery-robot-v4")
    task = problem.sample_tasks(1, seed=3)[0]
    bumps = tuple(
        Bump(c, problem.config.sigma, problem.config.bump_height) for c in ((0.4, 0.3), (0.45, 0.5), (0.7, 0.6))
    )
    task = dataclasses.replace(task, bumps=bumps)
    solver = NLPSolver(problem, "ipopt")
    plan = solver.solve(task)
    assert plan.success and (solver._pad["max_walls"], 3) in solver._larger
    xy = plan.states[:, :2]
    for b in bumps:  # every pedestrian is in the cost: the plan keeps out of each one's disc
        assert np.min(np.hypot(*(xy - np.asarray(b.center)).T)) > b.sigma


def test_pedestrian_memory_keeps_a_pedestrian_out_of_range_and_forgets_it_when_stale_or_not_seen_near():
    from nomj.api.types import Observation
    from nomj.controllers.mpc import MPCController
    from nomj.problems.tasks import Bump

    def obs(t, x, bumps):
        state = np.array([x[0], x[1], 0.0, 0.0])
        return Observation(t, state, state, np.array([0.9, 0.9, 0.0, 0.0]), (), tuple(bumps))

    ped = Bump((0.5, 0.5), 0.02)
    paper = MPCController(lambda task, warm_start=None: None)
    paper.reset(None)
    assert paper._remember(obs(0.0, (0.36, 0.5), [ped])) == (ped,)
    assert paper._remember(obs(0.1, (0.34, 0.5), [])) == ()  # the paper's B_k: sensed now only
    mem = MPCController(lambda task, warm_start=None: None, pedestrian_memory=5.0, sensing_radius=0.15)
    mem.reset(None)
    mem._remember(obs(0.0, (0.36, 0.5), [ped]))
    assert mem._remember(obs(1.0, (0.34, 0.5), [])) == (ped,)  # just out of range: remembered
    moved = Bump((0.51, 0.5), 0.02)
    assert mem._remember(obs(2.0, (0.36, 0.5), [moved])) == (moved,)  # sensed again: one pedestrian, new estimate
    assert mem._remember(obs(6.9, (0.34, 0.5), [])) == (moved,)
    assert mem._remember(obs(7.1, (0.34, 0.5), [])) == ()  # not sensed for more than 5 s
    mem._remember(obs(8.0, (0.36, 0.5), [ped]))
    assert mem._remember(obs(8.1, (0.45, 0.5), [])) == ()  # near it and sensing nothing there: gone
    with pytest.raises(ValueError, match="pedestrian_memory"):
        MPCController(lambda task, warm_start=None: None, pedestrian_memory=-1.0)


def test_pedestrian_memory_defaults_per_controller_and_names_the_field_when_bad():
    from nomj.controllers.registry import mpc_options
    from nomj.eval.episode.spec import EpisodeSpec, scenario_of
    from nomj.units import DEFAULT_UNITS

    def memory(**kw):
        return mpc_options(scenario_of(EpisodeSpec(video=False, **kw)), DEFAULT_UNITS, None)["pedestrian_memory"]

    assert memory(controller="nlp-mpc") == math.inf  # a map of what it has seen
    assert memory(controller="no-mpc") == 0.0  # the paper's B_k
    assert memory(controller="no-mpc", pedestrian_memory=3.0) == 3.0
    assert memory(controller="nlp-mpc", pedestrian_memory=0.0) == 0.0
    with pytest.raises(ValueError, match="pedestrian_memory"):
        EpisodeSpec(video=False, pedestrian_memory=-2.0).validate()


def test_the_grown_walls_cache_answers_for_the_walls_and_margin_it_is_given():
    from nomj.problems.tasks import Wall
    from nomj.sim.scene import _grown_walls

    a, b = (Wall(0.1, 0.2, 0.1, 0.2),), (Wall(0.3, 0.5, 0.3, 0.4), Wall(-0.2, 0.0, 0.0, 1.0))
    ga = _grown_walls(a, 0.05)
    assert ga == tuple(w.grown(0.05) for w in a) and _grown_walls(a, 0.05) is ga  # the last call, by identity
    assert _grown_walls(b, 0.05) == tuple(w.grown(0.05) for w in b)  # other walls: not the last answer
    assert _grown_walls(a, 0.1) == tuple(w.grown(0.1) for w in a)  # another margin
    assert _grown_walls(tuple(a), 0.05) == ga
