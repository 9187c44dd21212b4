"""The baselines: each against an answer known without running it, and the leaderboard's ranking."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from nomj.eval.episode.runner import run
from nomj.eval.episode.spec import EpisodeSpec


def test_dwa_never_leaves_the_robots_limits(monkeypatch):
    import nomj.eval.episode.runner as episodes
    from nomj.api import robot_limits
    from nomj.controllers.baselines import DWA

    made = []
    monkeypatch.setattr(episodes, "make_controller", lambda spec, units, planners=None: made.append(DWA()) or made[-1])
    ep = run(EpisodeSpec(controller="dwa", seed=7, max_time=20.0, video=False), write=False, progress=False)
    dwa, r = made[0], robot_limits()
    cmds = np.array(dwa.commands)
    assert len(cmds) > 100 and ep.metrics["termination"] != "fault"
    assert (cmds[:, 0] >= 0).all() and (cmds[:, 0] <= dwa.v_max + 1e-12).all()
    assert (np.abs(cmds[:, 1]) <= dwa.omega_max + 1e-12).all()
    dt = 0.05
    assert (np.abs(np.diff(cmds[:, 0])) <= dwa.accel * dt + 1e-9).all()  # the dynamic window
    assert (np.abs(np.diff(cmds[:, 1])) <= dwa.alpha * dt + 1e-9).all()
    wheels = np.array([r.wheel_speeds(v, w) for v, w in cmds])
    assert np.abs(wheels).max() <= r.wheel_speed_max
    with pytest.raises(ValueError, match="v_max: must lie in"):
        DWA(v_max=5.0).reset(ep_info(ep))


def ep_info(ep):
    from nomj.eval.episode.runner import task_info
    from nomj.units import DEFAULT_UNITS

    return task_info(ep.spec, ep.task, DEFAULT_UNITS, 30.0)


def test_route_pursuit_drives_the_shortest_route_of_an_empty_room():
    from nomj.controllers.baselines import carrot
    from nomj.problems.paths import shortest_path

    route = shortest_path((0.1, 0.5), (0.9, 0.5), [], 0.03)
    assert len(route) == 2  # nothing in the way: the straight segment
    point, off = carrot(route, np.array([0.3, 0.52]), 0.1)
    assert point == pytest.approx((0.4, 0.5)) and off == pytest.approx(0.02)
    ep = run(EpisodeSpec(controller="route-pursuit", seed=7, video=False), write=False, progress=False)
    assert ep.metrics["success"] and ep.metrics["closest_pedestrian_m"] > 0


def test_mppi_improves_on_its_cold_start_and_returns_its_best_sample():
    from nomj.controllers.baselines import MPPIPlanner
    from nomj.eval.episode.spec import planning_view, sample_task
    from nomj.problems import make

    p = make("delivery-robot-v4")
    _, task = sample_task(EpisodeSpec(seed=4003))
    view = planning_view(EpisodeSpec())(dataclasses.replace(task, bumps=()))
    mppi = MPPIPlanner(p, cold_iterations=20, seed=1)
    U, T = mppi._guess(view)
    env = p.tensors([view], dtype=torch.float64)
    guess_J = float(p.cost(env, torch.as_tensor(U[None]), torch.tensor([T], dtype=torch.float64)))
    plan = mppi(view)
    J = float(p.cost(env, torch.as_tensor(plan.controls[None]), torch.tensor([plan.horizon], dtype=torch.float64)))
    assert J == pytest.approx(plan.cost, rel=1e-9)  # the plan is what it claims, under the family's own cost
    assert J < guess_J  # better than where it started (it is still 2-15x IPOPT's J: docs/results.md)
    again = mppi(view, warm_start=plan)  # warm-started: never worse than the nominal it was given
    assert again.cost <= plan.cost + 1e-9


def test_the_leaderboard_ranks_by_a_score_never_above_one(tmp_path, monkeypatch):
    from nomj.cli import main
    from nomj.eval.board.leaderboard import load

    monkeypatch.chdir(tmp_path)
    example = (Path(__file__).resolve().parents[1] / "examples" / "pursuit.py").read_text()
    (tmp_path / "mine_delivery_only.py").write_text(
        example.replace('tasks = ("delivery", "maze", "unicycle")', 'tasks = ("delivery",)')
    )
    out = tmp_path / "lb"
    args = [
        "leaderboard",
        "--controllers",
        "route-pursuit,dwa,mine_delivery_only:PursuitController",
        "--suites",
        "static-v1,maze-v1",
    ]
    args += ["--episodes", "2"]
    assert main([*args, "--max-time", "30", "--workers", "0", "--out", str(out), "--quiet"]) == 0
    res = load(out / "results.json")
    rows = [__import__("json").loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert len(rows) == 10 and all(0.0 <= r["score"] <= 1.0 for r in rows)  # a user's delivery-only one: no maze
    scores = [res["controllers"][c]["all"]["score"] for c in res["ranking"]]
    assert scores == sorted(scores, reverse=True)
    assert set(res["ranking"]) == {"route-pursuit", "dwa", "mine_delivery_only:PursuitController"}
    assert res["meta"]["skipped"] == [["mine_delivery_only:PursuitController", "maze-v1"]]
    from nomj.eval.board.suites import get

    assert {r["suite_digest"] for r in rows if r["setting"] == "maze-v1"} == {get("maze-v1").digest()}
    assert sorted({r["seed"] for r in rows}) == [6000, 6001]  # the suites' test seeds
    assert (out / "leaderboard.html").is_file() and (out / "pareto.png").stat().st_size > 1000
