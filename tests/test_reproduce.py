"""nomj reproduce: verdicts computed from measured numbers, figures written as real PNGs."""

import json

import pytest

from nomj.eval.reproduce import EXPERIMENTS, listing, maze_claims, reproduce, unicycle_claims


def test_verdicts_follow_the_numbers():
    near, far = unicycle_claims(14, 100, 50.0)[0], unicycle_claims(53, 100, 50.0)[0]
    assert near.verdict == "holds" and far.verdict == "does not hold"
    assert unicycle_claims(14, 100, 3.0)[1].verdict == "does not hold"
    free = maze_claims({5: 0.0, 7: 0.2}, {5: 1e-4, 7: 1e-2})
    assert [c.verdict for c in free] == ["holds with nomj's changes"] * 3
    crossing = maze_claims({5: 0.4, 7: 0.2}, {5: 1e-2, 7: 1e-4})
    assert [c.verdict for c in crossing] == ["does not hold"] * 3


def test_the_loglog_fit_recovers_a_known_slope():
    import numpy as np

    from nomj.eval.reproduce import lqr_claims, loglog_fit
    n = np.array([8, 32, 128, 512, 2048])
    slope, a = loglog_fit(n, 3.0 * n ** -0.7 * np.exp(np.random.default_rng(0).normal(0, 0.01, 5)))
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
        "holds", "does not hold", "holds with nomj's changes"}
    assert "| the paper's claim |" in (tmp_path / "results.md").read_text()


def test_unknown_and_unimplemented_experiments_are_named():
    with pytest.raises(ValueError, match="experiment"):
        reproduce("lqr-scalingz")
    with pytest.raises(ValueError, match="not reproducible yet"):
        reproduce("bumps-3d")
    assert "ready" in listing() and set(EXPERIMENTS) >= {"unicycle", "maze", "lqr-scaling"}


def test_the_delivery_snapshot_grid_is_drawn(tmp_path):
    import matplotlib.image
    res = reproduce("delivery", out_dir=tmp_path, progress=False)
    assert len(res["figures"]) == 2
    for f in res["figures"]:
        assert matplotlib.image.imread(f).shape[:2] == (720, 1200)
    assert res["claims"][0].verdict in ("holds with nomj's changes", "does not hold")


def test_bump_claims_judge_the_cost_gap_too():
    from nomj.eval.reproduce import bumps_claims
    c = bumps_claims({1: 0.2, 2: 0.1, 3: 0.3}, {1: -0.5, 2: -0.4, 3: -0.3})
    assert c[0].verdict == "holds with nomj's changes" and c[1].verdict == "does not hold"
