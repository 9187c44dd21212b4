"""The field's learned row: the PPO policy's robot-frame observation, its shaped reward, its training
command's files, and its controller through the public door (nomj.controllers.ppo, nomj.rl)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nomj.api.types import Observation, TaskInfo, robot_limits
from nomj.controllers import ppo
from nomj.problems.tasks import Bump, DeliveryTask, Wall
from nomj.units import DEFAULT_UNITS

L = DEFAULT_UNITS.length


def test_ray_ranges_hit_the_nearest_box_and_the_room_edge():
    boxes = np.array([[5.0, 6.0, 4.0, 6.0], [7.0, 8.0, 4.0, 6.0]])  # two walls ahead (+x), m
    r = ppo.ray_ranges((4.0, 5.0), 0.0, boxes, (0.0, 10.0))
    assert r[0] == pytest.approx(1.0)  # straight ahead: the nearer wall's face
    assert r[ppo.N_RAYS // 2] == pytest.approx(ppo.RAY_RANGE)  # behind: nothing within range
    near_edge = ppo.ray_ranges((1.0, 5.0), 0.0, np.zeros((0, 4)), (0.0, 10.0))
    assert near_edge[ppo.N_RAYS // 2] == pytest.approx(1.0)  # behind: the room's edge 1 m off
    # turned by a quarter: the wall ahead is now on the robot's right (the ray at -90 degrees)
    turned = ppo.ray_ranges((4.0, 5.0), math.pi / 2, boxes, (0.0, 10.0))
    assert turned[3 * ppo.N_RAYS // 4] == pytest.approx(1.0)
    assert ppo.ray_ranges((5.5, 5.0), 0.0, boxes, None)[0] == 0.0  # inside a wall


def test_route_points_ahead_and_distance_to_go():
    route = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    points, rest, off = ppo._along(route, np.array([1.0, 0.5]), (1.0, 5.0, 99.0))
    np.testing.assert_allclose(points, [[2.0, 0.0], [4.0, 2.0], [4.0, 3.0]])
    assert rest == pytest.approx(6.0) and off == pytest.approx(0.5)


def _info(task, sensing="radius"):
    return TaskInfo("delivery-onpath-v2", task, sensing, 0.3, robot_limits())


def _obs(t, state, task, bumps=()):
    s = np.asarray(state, dtype=float)
    return Observation(t, s, DEFAULT_UNITS.state_to_si(s), np.asarray(task.target), task.walls, tuple(bumps))


def test_the_observation_is_in_the_robots_frame():
    """The same scene turned by 90 degrees about the robot (route, walls, a walker and its motion)
    gives the same numbers, the room's edge aside: the robot's frame, not the map's."""
    sigma = 0.03

    def features(theta):
        c, s = math.cos(theta), math.sin(theta)
        at = lambda x, y: (0.5 + c * x - s * y, 0.5 + s * x + c * y)  # noqa: E731  around (0.5, 0.5)
        wall = at(0.2, 0.12)
        walls = (Wall(wall[0] - 0.01, wall[0] + 0.01, wall[1] - 0.01, wall[1] + 0.01),)
        task = DeliveryTask((0.5, 0.5, theta, 0.0), (*at(0.35, 0.0), 0.0, 0.0), walls)
        frame = ppo.RobotFrame()
        frame.reset(_info(task))
        frame.room = None  # the room's edges do not turn with the scene
        f0 = frame.features(_obs(0.0, (0.5, 0.5, theta, 0.1), task, [Bump(at(0.15, -0.05), sigma, 1.0)]))
        f1 = frame.features(_obs(0.05, (0.5, 0.5, theta, 0.1), task, [Bump(at(0.15, -0.04), sigma, 1.0)]))
        return f0, f1

    a0, a1 = features(0.0)
    b0, b1 = features(math.pi / 2)
    np.testing.assert_allclose(a1, b1, atol=1e-5)
    np.testing.assert_allclose(a0, b0, atol=1e-5)
    start = 5 + 2 * len(ppo.ROUTE_AHEAD) + ppo.N_RAYS
    ped = a1[start : start + 6]
    assert ped[0] > 0 and ped[1] < 0  # the walker is ahead and to the right
    assert ped[3] > 0  # moving to the robot's left, 0.01 paper units per 0.05 s = 2 m/s
    assert ped[3] * 1.5 == pytest.approx(0.01 * L / 0.05, rel=1e-3) and ped[5] == 1.0
    route = a1[5 : 5 + 2 * len(ppo.ROUTE_AHEAD)].reshape(-1, 2)
    assert route[0, 0] * ppo.ROUTE_AHEAD[-1] == pytest.approx(0.5, abs=1e-3) and abs(route[0, 1]) < 1e-6


def test_action_to_command_spans_the_stated_ranges():
    assert ppo.action_to_command([-1, -1]) == (pytest.approx(ppo.V_RANGE[0]), pytest.approx(-ppo.OMEGA_MAX))
    assert ppo.action_to_command([5, 1]) == (pytest.approx(ppo.V_RANGE[1]), pytest.approx(ppo.OMEGA_MAX))


def test_the_progress_potential_is_the_way_round_the_walls():
    """The progress reward's potential (nomj.rl.GeodesicField) is the shortest way round the known
    walls, a function of the position: driving away from the only way round a wall loses what it
    drives, and a closed loop earns nothing. (A route-projection potential paid +15 m for the 3 m
    driven away here.)"""
    from nomj.rl import GeodesicField

    walls = [(0.2, 1.6, 0.49, 0.51)]  # a wall from x = 2 m to the room's edge: the way round is at x < 2 m
    field = GeodesicField(walls, (0.7, 0.56), L, margin=0.18)
    start = field((0.40, 0.45))
    # round the wall's end grown by the margin (x 1.82 m, y 4.72..5.28 m): from (4, 4.5) m to (7, 5.6) m
    way = math.hypot(4.0 - 1.82, 4.72 - 4.5) + 0.56 + math.hypot(7.0 - 1.82, 5.6 - 5.28)
    assert way <= start <= way * 1.09  # the octile grid's metric: at most 8 % longer
    xs = np.linspace(0.40, 0.70, 21)  # 3 m away from the way round, along the wall
    d = [field((x, 0.45)) for x in xs]
    assert np.all(np.diff(d) > 0) and d[-1] - d[0] == pytest.approx(3.0, rel=0.1)
    loop = [(0.4, 0.45), (0.6, 0.3), (0.2, 0.2), (0.4, 0.45)]
    assert sum(field(a) - field(b) for a, b in zip(loop, loop[1:])) == pytest.approx(0.0, abs=1e-9)
    assert field((0.7, 0.56)) < 0.2  # ~0 at the target (within a cell diagonal: 0.14 m)
    # continuous: no step of 1 cm changes it by more than ~1 cm (the octile grid's 8 %)
    pts = np.stack([np.linspace(0.05, 0.95, 901), np.full(901, 0.3)], 1)
    assert np.max(np.abs(np.diff([field(q) for q in pts]))) <= 0.01 * 1.1


def test_the_training_env_draws_train_seeds_and_pays_the_progress_made():
    """Progress is the fall of the potential: over an episode's decisions the progress paid sums to
    the potential's fall from the first observation to the last, whatever the path."""
    from nomj.eval.board.suites import SEEDS
    from nomj.rl import RobotFrameEnv
    from nomj.train_config import Reward

    env = RobotFrameEnv(suites=("static-v1",), max_time=20.0, reward=Reward(time=0.0, discomfort=0.0))
    for a in ([1.0, 0.0], [-1.0, 0.6]):
        x, info = env.reset(seed=3)
        assert x.shape == (ppo.N_FEATURES,) and SEEDS["train"][0] <= info["seed"] < SEEDS["train"][1]
        start, total = env.field(env._obs.state[:2]), 0.0
        for _ in range(15):
            _, r, term, trunc, _ = env.step(np.array(a))
            total += r
            assert not (term or trunc)
        assert total == pytest.approx(start - env.field(env._obs.state[:2]), abs=1e-9)
        assert abs(total) > 0.1  # 1.5 s at 0.5-1.5 m/s
    seeds = {env.reset()[1]["seed"] for _ in range(20)}
    assert all(SEEDS["train"][0] <= s < SEEDS["train"][1] for s in seeds) and len(seeds) > 1
    # the draws of the runs of seeds 0 and 1 differ, worker for worker
    draws = [[RobotFrameEnv(suites=("static-v1",), stream=(run, 1)).reset(seed=run + 1)[1]["seed"]] for run in (0, 1)]
    assert draws[0] != draws[1]


def test_a_collision_costs_the_stated_reward():
    from nomj.rl import RobotFrameEnv
    from nomj.train_config import Reward

    w = Reward()
    env = RobotFrameEnv(suites=("office-v1",), max_time=30.0)
    env.reset(seed=0)
    for _ in range(300):  # full speed, turning: into a wall or a walker
        _, r, term, trunc, out = env.step(np.array([1.0, 0.3]))
        if term or trunc:
            break
    assert term and out["termination"] in ("collision", "left_arena")
    assert r < -w.collision + 1.0  # the end's -collision, with at most a decision's progress


def test_the_controller_refuses_a_policy_it_cannot_tie_to_its_rows(tmp_path):
    f = tmp_path / "p.zip"
    f.write_bytes(b"not a policy")
    with pytest.raises(ValueError, match="sha256"):
        ppo.PPO(policy=str(f))
    with pytest.raises(ValueError, match="sha256: the policy"):
        ppo.PPO(policy=str(f), sha256="0" * 16)
    with pytest.raises(ValueError, match="policy: no such file"):
        ppo.PPO(policy=str(tmp_path / "none.zip"), sha256="0" * 16)
    with pytest.raises(ValueError, match="sha256: give it with policy"):
        ppo.PPO(sha256="0" * 16)


def test_train_rl_writes_a_policy_the_door_runs(tmp_path):
    """A short ``nomj train-rl`` writes the policy, its meta (config, steps, wall time, lineage,
    hash) and checkpoints; the reference it prints runs an episode through the public door, and
    its identity carries the weights' hash."""
    from nomj.cli import main
    from nomj.controllers.registry import resolve
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    out = tmp_path / "p.zip"
    args = ["train-rl", "--steps", "64", "--workers", "1", "--n-steps", "32", "--checkpoint-every", "32"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    meta = json.loads((tmp_path / "p.zip.json").read_text())
    assert meta["steps"] == 64 and meta["lineage"] == [] and meta["config"]["seed"] == 0
    assert meta["sha256"] == ppo.file_sha256(out) and meta["wall_time_s"] > 0
    assert sorted(p.name for p in (tmp_path / "p.checkpoints").iterdir()) == ["step-32.zip", "step-64.zip"]
    ref = f"nomj.controllers.ppo:PPO(policy='{out}', sha256='{meta['sha256'][:16]}')"
    ep = run(EpisodeSpec(controller=ref, seed=4000, max_time=3.0, video=False), write=False, progress=False)
    assert ep.metrics["termination"] in ("timeout", "collision", "goal", "left_arena")
    assert ep.metrics["path_length_m"] > 0.05  # it drove
    assert meta["sha256"][:16] in str(ep.metrics["controller_identity"])
    assert meta["sha256"][:16] in str(resolve(ref).identity())
    assert main([*args, "--out", str(tmp_path / "p.pt")]) == 2  # not a .zip: refused before any work


def test_the_shipped_policys_version_changes_with_its_weights(tmp_path, monkeypatch):
    a, b = tmp_path / "a.zip", tmp_path / "b.zip"
    a.write_bytes(b"weights a")
    b.write_bytes(b"weights b")
    monkeypatch.setattr(ppo, "SHIPPED", a)
    monkeypatch.setattr(ppo, "SHIPPED_SHA", ppo._shipped_sha())
    va = ppo._version()
    monkeypatch.setattr(ppo, "SHIPPED", b)
    monkeypatch.setattr(ppo, "SHIPPED_SHA", ppo._shipped_sha())
    assert ppo._version() != va and va.startswith("ppo-v1-")
    # what PPO() loads is what the version was made of: bytes changed since are refused
    b.write_bytes(b"weights c")
    with pytest.raises(ValueError, match="sha256: the policy"):
        ppo.PPO()


def test_the_shipped_policy_carries_its_command_steps_and_hash():
    meta = json.loads((ppo.SHIPPED.parent / (ppo.SHIPPED.name + ".json")).read_text())
    assert meta["sha256"] == ppo.file_sha256(ppo.SHIPPED)
    assert ppo.SHIPPED.stat().st_size <= 5 * 2**20
    assert meta["command"].startswith("nomj train-rl ") and f"--steps {meta['config']['steps']}" in meta["command"]
    assert meta["steps"] >= meta["config"]["steps"] and meta["wall_time_s"] > 0 and meta["lineage"] == []
    assert meta["observation"]["features"] == ppo.N_FEATURES and meta["seeds"].startswith("train split")
