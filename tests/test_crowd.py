"""People who walk (nomj.sim.crowd): never inside a wall, at their speed, yielding or not, and
MuJoCo's contacts when they do not; velocities estimated from tracks; the frozen suites."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nomj.eval.board.suites import SUITES, get
from nomj.eval.episode.spec import EpisodeSpec, sample_task
from nomj.sim.crowd import CROWD_DT, CrowdParams, JuPedSimCrowd, pedestrian_motion, wall_overlaps
from nomj.sim.scene import ROBOT_RADIUS
from nomj.units import DEFAULT_UNITS as U

#: the digests of the shipped suites: a change to a definition must come with a new name
FROZEN = {
    "static-v1": "9264b64fcc77",
    "walking-v1": "1d911505e649",
    "crowd-v1": "4a5ceb82942e",
    "stress-medium-v1": "8fbf3fbd05a2",
    "maze-v1": "88c55898d76b",
    "office-v1": "277837994701",
}


def _walk(spec: EpisodeSpec, seconds: float, dt: float = 0.05):
    """Step the crowd of ``spec``'s task with a robot driving the straight line to the target at
    0.5 m/s; yield (positions, radii, task) every control step."""
    _, task = sample_task(spec)
    radii = [1.5 * b.sigma * U.length for b in task.bumps]
    crowd = pedestrian_motion(task, U, spec.crowd, spec.seed, radii)
    start, goal = np.array(task.x0[:2]) * U.length, np.array(task.target[:2]) * U.length
    heading = (goal - start) / np.linalg.norm(goal - start)
    for k in range(1, int(seconds / dt) + 1):
        robot = start + heading * min(0.5 * k * dt, np.linalg.norm(goal - start))
        yield crowd.positions(k * dt, robot), radii, task


def _crowd_steps(suite: str, seeds, seconds: float) -> tuple[int, int]:
    inside = steps = 0
    for seed in seeds:
        spec = get(suite).spec(EpisodeSpec(video=False), controller="route-pursuit", seed=seed)
        for pos, radii, task in _walk(spec, seconds):
            inside += wall_overlaps(pos, radii, task.walls, U.length)
            steps += 1
    return inside, steps


def test_walking_pedestrians_never_enter_a_wall():
    inside, steps = _crowd_steps("crowd-v1", range(6000, 6010), 30.0)
    assert steps == 10 * 600 and inside == 0


@pytest.mark.slow
def test_walking_pedestrians_never_enter_a_wall_over_100_crowd_episodes():
    inside, steps = _crowd_steps("crowd-v1", range(6000, 6100), 60.0)
    assert steps == 100 * 1200 and inside == 0


def test_a_crowd_walks_at_its_desired_speed_from_goal_to_goal():
    spec = get("walking-v1").spec(EpisodeSpec(video=False), controller="route-pursuit", seed=6001)
    prev, speeds = None, []
    track = []
    for pos, _, _ in _walk(spec, 40.0):
        if prev is not None:
            speeds.append(np.hypot(*(pos - prev).T) / 0.05)
        prev = pos.copy()
        track.append(pos.copy())
    v = np.median(np.concatenate(speeds))
    assert 0.7 <= v <= 1.1  # desired 1.0 m/s +- 10 %; the model slows near walls and others
    span = np.ptp(np.array(track), axis=0)  # each walks across the room, not in place
    assert span.max(axis=1).min() > 2.0


def _corridor_episode(sees_robot: bool):
    """One pedestrian walking straight at a robot that stands still."""
    from nomj.api.types import Action
    from nomj.problems import make
    from nomj.problems.tasks import Bump, DeliveryTask
    from nomj.sim.driver import run_episode
    from nomj.sim.scene import build_scene
    from nomj.sim.simulation import EpisodeConfig

    walls = make("delivery-crowd-v1").walls
    task = DeliveryTask((0.5, 0.12, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0), walls, (Bump((0.85, 0.12), 0.02, 1.0),))
    scene = build_scene(task)
    params = CrowdParams(
        crowd_model="jupedsim", crowd_speed=1.0, crowd_speed_spread=0.0, crowd_attention=float(sees_robot)
    )
    crowd = JuPedSimCrowd(task, params, U, scene.pedestrian_radii, 0, ROBOT_RADIUS, first_goals=[(1.5, 1.2)])

    class Still:
        def reset(self, info):
            pass

        def act(self, obs):
            return Action(np.zeros(2))

    return run_episode(scene, Still(), config=EpisodeConfig(max_time=12.0), pedestrian_motion=crowd).metrics


def test_a_pedestrian_who_does_not_see_the_robot_walks_into_it_and_mujoco_counts_the_contact():
    blind = _corridor_episode(sees_robot=False)
    assert blind["termination"] == "collision" and blind["collision_with"] == "ped_0"
    seeing = _corridor_episode(sees_robot=True)
    assert seeing["termination"] == "timeout" and seeing["closest_pedestrian_m"] > 0.0
    assert seeing["pedestrian_wall_steps"] == 0


def test_a_crowd_episode_is_reproducible_and_its_pedestrians_stay_out_of_walls():
    from nomj.eval.episode.runner import run

    spec = get("crowd-v1").spec(EpisodeSpec(video=False, max_time=15.0), controller="route-pursuit", seed=6002)
    a, b = run(spec, write=False, progress=False), run(spec, write=False, progress=False)
    assert [r["pedestrians"] for r in a.result.records] == [r["pedestrians"] for r in b.result.records]
    assert a.metrics["pedestrians"] >= 8 and a.metrics["pedestrian_wall_steps"] == 0
    moved = np.ptp(np.array([r["pedestrians"] for r in a.result.records]), axis=0)
    assert np.all(moved.max(axis=1) > 1.0)  # every one of them walked


def test_crowd_fields_are_checked_and_named():
    with pytest.raises(ValueError, match="crowd_min: must be <= crowd_max"):
        CrowdParams(crowd_model="jupedsim", crowd_min=5, crowd_max=3)
    with pytest.raises(ValueError, match="crowd_max: must lie in"):
        CrowdParams(crowd_max=13)
    with pytest.raises(ValueError, match="crowd_model: must be one of"):
        CrowdParams(crowd_model="socialforce")
    walking = {"crowd_model": "jupedsim"}
    with pytest.raises(ValueError, match="crowd_model: a crowd walks in the delivery rooms"):
        EpisodeSpec(family="maze5-v3", crowd=walking, video=False)
    with pytest.raises(ValueError, match="pedestrian_speed: the crowd model moves"):
        EpisodeSpec(family="delivery-crowd-v1", crowd=walking, pedestrian_speed=0.1, video=False)
    with pytest.raises(ValueError, match="crowd: unknown field"):
        EpisodeSpec.from_dict({"crowd": {"model": "jupedsim"}})


def test_velocities_are_estimated_from_the_sensed_tracks():
    from nomj.controllers.mpc import PedestrianTracks
    from nomj.problems.tasks import Bump

    tracks = PedestrianTracks(U)
    v_true = np.array([[1.0, -0.5], [0.0, 0.8]])  # paper units per paper time
    c0 = np.array([[0.3, 0.5], [0.6, 0.2]])
    rng = np.random.default_rng(0)
    for k in range(60):
        t = 0.05 * k
        c = c0 + v_true * float(U.to_paper_time(t)) + rng.normal(0, 2e-4, c0.shape)  # lidar-like noise
        order = [1, 0] if k % 2 else [0, 1]  # the sensor knows no identities
        out = tracks.update(t, [Bump(tuple(c[j]), 0.02, 1.0) for j in order])
    est = {tuple(np.round(b.center, 1)): np.array(b.velocity) for b in out}
    for j in range(2):
        got = min(est.items(), key=lambda kv: np.hypot(*(np.array(kv[0]) - c[j])))[1]
        assert np.linalg.norm(got - v_true[j]) < 0.15 * np.linalg.norm(v_true[j])


def test_the_suites_are_frozen_and_their_digest_keys_every_row():
    from nomj.eval.board.leaderboard import leaderboard_jobs

    assert {n: s.digest()[:12] for n, s in SUITES.items()} == FROZEN
    for s in SUITES.values():  # the splits are disjoint
        (a0, a1), (b0, b1), (c0, c1) = (s.seeds[k] for k in ("train", "selection", "test"))
        assert a1 <= b0 and b1 <= c0
    jobs, _ = leaderboard_jobs(["route-pursuit"], ["static-v1"], 2, None, EpisodeSpec(video=False))
    assert [j.spec.seed for j in jobs] == [6000, 6001]
    changed = dataclasses.replace(get("static-v1"), seeds={**get("static-v1").seeds, "test": (6000, 6400)})
    assert changed.digest() != get("static-v1").digest()
    job = jobs[0]
    other = dataclasses.replace(job, labels={**job.labels, "suite_digest": changed.digest()})
    assert other.key != job.key
    with pytest.raises(ValueError, match="static-v1's test seeds are 6000-6499"):
        get("static-v1").seed_list("test", 2, 100)
    assert math.isfinite(len(get("crowd-v1").seed_list("selection")))


def test_the_gym_env_and_the_stress_sweeps_take_the_crowd():
    import gymnasium as gym

    from nomj.eval.episode.axes import AXES

    crowd = CrowdParams(crowd_model="jupedsim", crowd_min=6, crowd_max=6, crowd_speed=1.3)
    env = gym.make("nomj.envs:nomj/Delivery-v4", family="delivery-crowd-v1", crowd=crowd)
    env.reset(seed=6003)
    sim = env.unwrapped.sim
    start = sim.data.mocap_pos[sim._ped_rows, :2].copy()
    for _ in range(40):  # 2 s standing still
        env.step(np.zeros(2))
    moved = np.hypot(*(sim.data.mocap_pos[sim._ped_rows, :2] - start).T)
    env.close()
    assert len(moved) == 6 and np.median(moved) > 1.0  # ~1.3 m/s for 2 s, less where they meet
    assert "crowd_attention" in {a.target.split(".")[-1] for a in AXES.values()}


def _jupedsim_takes_time_gap(time_gap: float) -> bool:
    import jupedsim as jps

    sim = jps.Simulation(
        model=jps.CollisionFreeSpeedModelV2(), geometry=[(0, 0), (10, 0), (10, 10), (0, 10)], dt=CROWD_DT
    )
    exit_ = sim.add_exit_stage([(9, 9), (10, 9), (10, 10), (9, 10)])
    journey = sim.add_journey(jps.JourneyDescription([exit_]))
    agent = jps.CollisionFreeSpeedModelV2AgentParameters(
        position=(5, 5), journey_id=journey, stage_id=exit_, desired_speed=1.0, radius=0.2, time_gap=time_gap
    )
    try:
        sim.add_agent(agent)
    except Exception:  # noqa: BLE001 - JuPedSim's own refusal, whatever its type
        return False
    return True


def test_the_crowd_time_gap_range_is_the_one_jupedsim_accepts():
    """A spec that passes nomj's check never fails inside JuPedSim (and nomj refuses no value it takes)."""
    lo, hi = CrowdParams.RANGES["crowd_time_gap"]
    for v in (lo, hi):
        assert _jupedsim_takes_time_gap(v)
        CrowdParams(crowd_model="jupedsim", crowd_time_gap=v)
    for v in (lo - 0.01, hi + 0.01):
        assert not _jupedsim_takes_time_gap(v)
        with pytest.raises(ValueError, match="^crowd_time_gap: must lie in"):
            CrowdParams(crowd_model="jupedsim", crowd_time_gap=v)
