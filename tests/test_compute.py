"""compute = "modelled": the work meter, the calibrated models, deterministic rows (nomj.compute)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from nomj import compute
from nomj.eval.board.suites import get
from nomj.eval.episode.runner import run
from nomj.eval.episode.spec import EpisodeSpec

#: fields every row has that are wall-clock readings, in every compute mode
WALL_FIELDS = {"wall_time_s", "real_time_factor", "replan_ms_p50", "replan_ms_p99", "step_ms_p50", "step_ms_p99"}


def test_the_meter_counts_ipopt_iterations_and_forward_passes():
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.planners import NLPPlanner, OperatorPlanner
    from nomj.problems import make

    problem = make("unicycle-v1")
    task = problem.sample_tasks(1, seed=3)[0]
    compute.take()
    plan = NLPPlanner(problem)(task)
    work = compute.take()
    assert work["nlp_solves"] == 1 and work["ipopt_iterations"] == plan.iterations > 0
    op = OperatorPlanner.from_checkpoint(shipped_checkpoint("unicycle-v1"))
    op(task)
    assert compute.take() == {"forward_passes": 1, "forward_rows": 1, "forward_tokens": len(task.bumps)}
    assert compute.take() == {}  # taking resets


def test_the_fit_recovers_a_linear_cost_and_never_a_negative_one():
    rng = np.random.default_rng(0)
    calls = []
    for _ in range(300):
        it = int(rng.integers(0, 40))
        replanned = bool(it)
        t = 2e-4 + (1e-3 if replanned else 0.0) + 5e-4 * it + rng.normal(0, 1e-5)
        calls.append({"act_s": t, "replanned": replanned, "work": {"ipopt_iterations": it} if it else {}})
    f = compute.fit(calls)
    assert f["intercept_s"] == pytest.approx(2e-4, rel=0.05)
    assert f["per_unit_s"]["ipopt_iterations"] == pytest.approx(5e-4, rel=0.01)
    assert min(f["intercept_s"], f["replan_s"], *f["per_unit_s"].values()) >= 0.0
    m = compute.ComputeModel("x", f["intercept_s"], f["replan_s"], f["per_unit_s"])
    assert m.cost({"ipopt_iterations": 10}, True) == pytest.approx(2e-4 + 1e-3 + 5e-3, rel=0.02)


def test_a_shared_unit_priced_elsewhere_is_fixed_and_cannot_soak_up_other_work():
    """The route search's price is measured on the search itself and fixed in every controller's fit.
    Here route checks come with every replan (so replans and checks are nearly collinear, as in the
    walking and crowd rooms the nav MPCs were calibrated on): free, the fit can hand the replan's
    cost to the checks; fixed, the checks cost what they cost and the replan keeps its own."""
    rng = np.random.default_rng(2)
    calls = []
    for _ in range(400):
        replanned = bool(rng.random() < 0.3)
        checks = float(rng.integers(995, 1005)) if replanned else 0.0
        rows = float(rng.integers(1, 8)) if replanned else 0.0
        t = 3e-5 + (5e-4 if replanned else 0.0) + 1e-4 * rows + 1e-7 * checks + rng.normal(0, 2e-5)
        work = {"route_checks": checks, "forward_rows": rows} if replanned else {}
        calls.append({"act_s": max(t, 1e-6), "replanned": replanned, "work": work})
    from nomj.eval.board.calibrate import fit_fixed

    f = fit_fixed(calls, {"route_checks": 1e-7})
    assert f["per_unit_s"]["route_checks"] == 1e-7
    assert f["replan_s"] == pytest.approx(5e-4, rel=0.1)
    assert f["per_unit_s"]["forward_rows"] == pytest.approx(1e-4, rel=0.1)
    free = compute.fit(calls)
    # free, the collinear checks are priced by the noise (here 0: an office's search of ~100x the
    # checks would cost nothing; the shipped nav fits went the other way, 40-200x too dear)
    assert abs(free["per_unit_s"]["route_checks"] - 1e-7) > 0.5e-7
    with pytest.raises(ValueError, match="fixed"):
        fit_fixed(calls, {"route_checks": -1.0})


def test_the_route_search_is_priced_on_itself():
    from nomj.eval.board.calibrate import route_search_costs

    r = route_search_costs(queries=30, repeats=1)
    assert r["calls"] == 30 and r["route_checks"] > 0
    # a search is ~1e3 checks, a check is a few vector operations per box: well under 10 µs, above 1 ns
    assert 1e-9 < r["route_checks"] < 1e-5


def test_the_fit_keeps_the_total_of_skewed_cheap_calls():
    """Tracker steps whose times have a long tail (most calls of a replanning controller): the model's
    total is the measured total (a median intercept put it 9 % low)."""
    rng = np.random.default_rng(1)
    calls = [{"act_s": 3e-5 * float(rng.lognormal(0.0, 0.6)), "replanned": False} for _ in range(2000)]
    calls += [
        {"act_s": 1e-3 + 2e-5 * n + float(rng.normal(0, 5e-5)), "replanned": True, "work": {"forward_tokens": n}}
        for n in rng.integers(9, 200, 100).tolist()
    ]
    f = compute.fit(calls)
    assert abs(f["total_error"]) < 0.01
    assert f["intercept_s"] > float(np.median([c["act_s"] for c in calls[:2000]]))  # the tail is priced


def test_the_shipped_calibration_models_every_builtin_on_its_current_version():
    """A controller edited since the calibration fails here until ``nomj compute calibrate`` is rerun."""
    from nomj.eval.board.calibrate import DEFAULT_CONTROLLERS
    from nomj.eval.episode.spec import compute_model

    data = compute.load()
    assert data["machine"]["cores"] and data["machine"]["cpu"]
    for name in DEFAULT_CONTROLLERS:
        assert name in data["controllers"], name
    for name in data["controllers"]:  # and every one the file holds (the navigation rows were added to it)
        compute_model(EpisodeSpec(controller=name, compute="modelled", video=False))  # raises on a stale one
        e = data["controllers"][name]
        assert e["calls"] > 50 and e["intercept_s"] >= 0


def _spec(controller="no-mpc", scale=10.0):
    base = EpisodeSpec(video=False, max_time=12.0)
    spec = get("walking-v1").spec(base, controller=controller, seed=4001)
    return dataclasses.replace(spec, compute="modelled", compute_scale=scale)


@pytest.mark.parametrize("controller", ["no-mpc", "route-pursuit"])
def test_modelled_compute_gives_identical_rows(controller):
    a, b = (run(_spec(controller), write=False, progress=False) for _ in range(2))
    ra = {k: v for k, v in a.metrics.items() if k not in WALL_FIELDS}
    rb = {k: v for k, v in b.metrics.items() if k not in WALL_FIELDS}
    assert ra == rb
    assert [r["state"] for r in a.result.records] == [r["state"] for r in b.result.records]
    m = a.metrics
    assert m["compute"] == "modelled" and m["delay_ms_p50"] > 0 and m["deadline_misses"] is not None
    # each call's delay is the model's cost of its counted work, x the scale
    model = compute.model_for(controller)
    for r in a.result.records[:-1]:
        if "compute_s" in r:
            assert r["compute_s"] == pytest.approx(10.0 * model.cost(r.get("work", {}), bool(r["replanned"])))


def test_modelled_compute_costs_the_robot_time():
    """At compute_scale 300 even a fast controller's commands come late: busy periods hold the last one."""
    slow = run(_spec("route-pursuit", scale=300.0), write=False, progress=False)
    assert any(r.get("busy") for r in slow.result.records)
    assert slow.metrics["deadline_misses"] > 0


def test_a_controller_without_a_model_is_a_clear_error(tmp_path):
    data = compute.load()
    data["controllers"] = {k: v for k, v in data["controllers"].items() if k != "dwa"}
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(
        ValueError, match=r"compute_calibration: .*no model of controller 'dwa'.*nomj compute calibrate"
    ):
        dataclasses.replace(_spec("dwa"), compute_calibration=str(path))  # refused as the spec is made
    with pytest.raises(ValueError, match="compute_calibration: no such file"):
        dataclasses.replace(_spec(), compute_calibration=str(tmp_path / "none.json"))
    with pytest.raises(ValueError, match="compute: must be"):
        dataclasses.replace(_spec(), compute="guessed")
    stale = compute.load()
    stale["controllers"]["no-mpc"]["identity"]["version"] = "0" * 16
    path.write_text(json.dumps(stale))
    with pytest.raises(ValueError, match="compute_calibration: its model of no-mpc was fitted on another version"):
        dataclasses.replace(_spec("no-mpc"), compute_calibration=str(path))


def test_the_calibration_enters_modelled_rows_keys_only(tmp_path):
    from nomj.eval.sweeps.runner import spec_key

    free = EpisodeSpec(video=False)
    assert spec_key(free) == spec_key(dataclasses.replace(free, compute_calibration=str(compute.SHIPPED_CALIBRATION)))
    modelled = dataclasses.replace(free, compute="modelled")
    other = tmp_path / "cal.json"
    other.write_text(compute.SHIPPED_CALIBRATION.read_text().replace('"split"', '"split" ', 1))
    assert spec_key(modelled) != spec_key(dataclasses.replace(modelled, compute_calibration=str(other)))


def test_the_leaderboard_takes_a_user_s_calibration_file(tmp_path):
    """`nomj leaderboard / suite run --compute-calibration FILE`: the board's episodes are priced by that
    file, not silently by the shipped one, and only the board's controllers need a model in it (a
    file of route pursuit alone: DWA is refused by name, NO-MPC — the spec's default — never asked)."""
    from nomj.cli import build_parser
    from nomj.eval.board.leaderboard import run_board

    data = compute.load()
    data["controllers"] = {k: v for k, v in data["controllers"].items() if k == "route-pursuit"}
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    args = build_parser().parse_args(
        ["suite", "run", "static-v1", "--compute", "modelled", "--compute-calibration", str(path)]
    )
    assert args.compute_calibration == str(path)
    with pytest.raises(ValueError, match=r"no model of controller 'dwa'"):
        run_board(
            ["dwa"], ["static-v1"], 1, None, tmp_path / "board", compute="modelled", compute_calibration=str(path)
        )
