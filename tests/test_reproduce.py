"""nomj reproduce: verdicts computed from measured numbers, figures written as real PNGs."""

import json
import re

import pytest

from nomj.eval.reproduce.experiments import EXPERIMENTS, listing, maze_claims, reproduce, unicycle_claims


def test_verdicts_follow_the_numbers():
    near, far = unicycle_claims(14, 100, 50.0)[0], unicycle_claims(53, 100, 50.0)[0]
    assert near.verdict == "holds" and far.verdict == "does not hold"
    assert unicycle_claims(14, 100, 3.0)[1].verdict == "does not hold"
    free = maze_claims({5: 0.0, 7: 0.2}, {5: 1e-4, 7: 1e-2})
    assert [c.verdict for c in free] == ["holds with nomj's changes"] * 3
    crossing = maze_claims({5: 0.4, 7: 0.2}, {5: 1e-2, 7: 1e-4})
    assert [c.verdict for c in crossing] == ["does not hold"] * 3
    route = maze_claims({5: 0.4, 7: 0.2}, {5: 1e-2, 7: 1e-4}, {5: 0.0, 7: 0.02})
    assert len(route) == 4 and route[-1].verdict == "holds with nomj's changes"
    assert maze_claims({5: 0.4}, {5: 1e-2}, {5: 0.01})[-1].verdict == "does not hold"


def test_the_loglog_fit_recovers_a_known_slope():
    import numpy as np

    from nomj.eval.reproduce.experiments import loglog_fit, lqr_claims

    n = np.array([8, 32, 128, 512, 2048])
    slope, a = loglog_fit(n, 3.0 * n**-0.7 * np.exp(np.random.default_rng(0).normal(0, 0.01, 5)))
    assert slope == pytest.approx(-0.7, abs=0.02) and a == pytest.approx(np.log(3.0), abs=0.1)
    assert [c.verdict for c in lqr_claims({2: -0.9, 3: -0.6, 4: -0.3})][:2] == ["holds", "holds"]
    assert [c.verdict for c in lqr_claims({2: 0.01, 3: -0.2, 4: -0.18})][:2] == ["does not hold"] * 2


def test_unicycle_experiment_end_to_end_at_a_tiny_size(tmp_path):
    import matplotlib.image

    res = reproduce("unicycle", out_dir=tmp_path, n_tasks=5, progress=False)
    for f in res["figures"]:
        img = matplotlib.image.imread(f)
        assert img.shape[0] > 200 and img.shape[1] > 400
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["numbers"]["tasks"] == 5 and {c["verdict"] for c in data["claims"]} <= {
        "holds",
        "does not hold",
        "holds with nomj's changes",
    }
    assert "| the paper's claim |" in (tmp_path / "results.md").read_text()


def test_unknown_experiments_and_bad_sizes_are_named():
    with pytest.raises(ValueError, match="experiment"):
        reproduce("lqr-scalingz")
    with pytest.raises(ValueError, match="steps"):
        reproduce("bumps-3d", steps=0)
    assert set(EXPERIMENTS) == {
        "unicycle",
        "maze",
        "lqr-scaling",
        "bumps-2d-nb1",
        "bumps-2d",
        "bumps-scaling",
        "bumps-moving",
        "bumps-3d",
        "delivery",
    }
    assert all(name in listing() for name in EXPERIMENTS)


@pytest.mark.slow
def test_the_delivery_snapshot_grid_is_drawn(tmp_path):
    import matplotlib.image

    res = reproduce("delivery", out_dir=tmp_path, progress=False)
    assert len(res["figures"]) == 2
    for f in res["figures"]:
        assert matplotlib.image.imread(f).shape[:2] == (720, 1200)
    assert res["claims"][0].verdict in ("holds with nomj's changes", "does not hold")


def test_bump_claims_judge_the_cost_gap_too():
    from nomj.eval.reproduce.experiments import bumps_claims

    c = bumps_claims({1: 0.2, 2: 0.1, 3: 0.3}, {1: -0.5, 2: -0.4, 3: -0.3})
    assert c[0].verdict == "holds with nomj's changes" and c[1].verdict == "does not hold"


@pytest.mark.parametrize(
    "name,n_figures",
    [
        ("bumps-2d-nb1", 1),
        ("bumps-2d", 3),
        pytest.param("bumps-moving", 5, marks=pytest.mark.slow),
        ("bumps-3d", 2),
        ("lqr-scaling", 1),
        ("bumps-scaling", 1),
    ],
)
def test_training_experiments_end_to_end_at_a_tiny_size(tmp_path, monkeypatch, name, n_figures):
    import matplotlib.image

    monkeypatch.setenv("NOMJ_CACHE", str(tmp_path / "cache"))
    res = reproduce(name, out_dir=tmp_path / "out", n_tasks=2, steps=5, progress=False)
    assert len(res["figures"]) == n_figures
    for f in res["figures"]:
        img = matplotlib.image.imread(f)
        assert img.ndim == 3 and img.shape[0] >= 150 and img.shape[1] >= 600
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["claims"] and all(
        c["verdict"] in ("holds", "does not hold", "holds with nomj's changes") for c in data["claims"]
    )
    assert list((tmp_path / "cache" / "operators").glob("*.pt"))  # the trainings were cached
    rows = [line for line in (tmp_path / "out" / "results.md").read_text().splitlines() if line.startswith("| ")]
    assert len(rows) == 1 + len(data["claims"])  # the header and a row a claim
    assert all(len(re.split(r"(?<!\\)\|", line)) == 6 for line in rows)  # 4 cells: a norm's bars are escaped


def test_a_trained_operator_is_cached_and_reloaded(tmp_path, monkeypatch):
    import torch

    from nomj.eval.reproduce.claims import trained_operator
    from nomj.problems import make

    monkeypatch.setenv("NOMJ_CACHE", str(tmp_path))
    p = make("bumps2d-v1", n_bumps=1)
    a = trained_operator(p, 8, 3)
    (path,) = (tmp_path / "operators").glob("*.pt")
    stamp = path.stat().st_mtime_ns
    b = trained_operator(p, 8, 3)
    assert path.stat().st_mtime_ns == stamp  # loaded, not retrained
    for x, y in zip(a.state_dict().values(), b.state_dict().values()):
        assert torch.equal(x, y)
    trained_operator(p, 8, 4)  # other settings: another entry
    assert len(list((tmp_path / "operators").glob("*.pt"))) == 2


def test_bump_geometry_helpers():
    import numpy as np

    from nomj.eval.reproduce.bumps import crosses_segment, nearest_approach, rank_correlation, sweep_centers

    line = np.array([[1.0, 1.0], [0.0, 0.0]])
    assert crosses_segment(line, (0.6, 0.4), (0.4, 0.6))
    assert not crosses_segment(line, (0.6, 0.4), (0.55, 0.45))
    d, side = nearest_approach(np.array([[1.0, 1.0], [0.5, 0.5], [0.0, 0.0]]), (0.6, 0.4))
    assert d == pytest.approx(np.hypot(0.1, 0.1)) and side == nearest_approach(line, (0.6, 0.4))[1]
    assert nearest_approach(line, (0.4, 0.6))[1] == -side
    assert rank_correlation([1, 2, 3], [5, 7, 9]) == pytest.approx(1.0)
    assert rank_correlation([1, 2, 3], [9, 7, 5]) == pytest.approx(-1.0)
    a, b = sweep_centers(0.2)
    assert np.linalg.norm(np.subtract(a, b)) == pytest.approx(0.2) and np.mean([a, b], 0) == pytest.approx(0.45)


def test_bump_verdicts_follow_the_numbers():
    from nomj.eval.reproduce.bumps import bumps2d_claims, bumps3d_claims, moving_claims, nb1_claims

    good = {"s": {"median": 0.01, "near_optimal": 0.9}}
    bad = {"s": {"median": 0.2, "near_optimal": 0.1}}
    h = [0.1, 0.5, 1.0]
    ok = nb1_claims(h, [0.05, 0.1, 0.2], [0.05, 0.11, 0.2], 1.0, (0.5, 1.0), [0.3, 0.2], good)
    assert [c.verdict for c in ok] == ["holds"] * 4
    flip = nb1_claims(h, [0.2, 0.1, 0.05], [0.05, 0.11, 0.2], 0.5, (0.5, 1.0), [0.2, 0.3], bad)
    assert [c.verdict for c in flip] == ["does not hold"] * 4
    sep = [False, False, True, True]
    assert [c.holds for c in bumps2d_claims(sep, sep, good)] == [True, True, True]
    assert [c.holds for c in bumps2d_claims([True, False, False, False], sep, good)] == [False, False, True]
    assert [c.holds for c in moving_claims({"a": [0.2, 0.0]}, {"a": [0.3, 0.01]}, good)] == [True, True, True]
    assert [c.holds for c in moving_claims({"a": [-0.1, 0.0]}, {"a": [0.3, 0.4]}, bad)] == [False, False, False]
    assert [c.holds for c in bumps3d_claims(good, {"s": 0.01})] == [True, True]
    assert [c.holds for c in bumps3d_claims(bad, {"s": 0.05})] == [False, False]
