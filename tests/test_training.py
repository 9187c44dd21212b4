"""Self-supervised training and checkpoints."""

import json
import time

import pytest
import torch

from nomj.operators import default_operator
from nomj.problems import make
from nomj.training import FORMAT_VERSION, TrainConfig, load_checkpoint, save_checkpoint, train


def test_training_decreases_held_out_cost_quickly(tmp_path):
    problem = make("bumps2d")
    op = default_operator(problem, enc_width=64, head_width=64)
    t0 = time.perf_counter()
    cfg = TrainConfig(steps=300, batch_size=64, lr=3e-3, eval_every=50, n_train=512, n_val=128, progress=False)
    result = train(problem, cfg, op, out=str(tmp_path / "m.pt"))
    assert time.perf_counter() - t0 < 60
    hist = [h["val_cost"] for h in result["history"]]
    assert result["history"][0]["step"] == 0  # the untrained operator
    # an untrained operator leaves x near x0 ≈ (1, 1): J ≈ w_t·|x0|² ≥ 1.25; trained plans must do far better
    assert hist[0] > 1.0 and hist[-1] < 0.5 * hist[0] and result["best_val_cost"] < 0.8
    # the best checkpoint holds the best held-out cost and reproduces it
    problem2, op2, meta, _ = load_checkpoint(tmp_path / "m.pt", family="bumps2d")
    assert meta["metrics"]["best_val_cost"] == pytest.approx(min(hist[1:]))
    env = problem.tensors(problem.sample_tasks(128, seed=1_000_003))
    with torch.no_grad():
        assert float(problem.cost(env, *op2.plan(problem2, env)).mean()) == pytest.approx(min(hist[1:]), rel=1e-5)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    problem = make("unicycle")
    op = default_operator(problem, enc_width=16, head_width=16)
    path = save_checkpoint(tmp_path / "c.pt", problem, op, TrainConfig(), {"note": 1})
    problem2, op2, meta, _ = load_checkpoint(path)
    env = problem.tensors(problem.sample_tasks(5, seed=0))
    assert torch.equal(op.eval().plan(problem, env)[0], op2.plan(problem2, env)[0])
    assert meta["family"] == "unicycle-v1" and meta["format_version"] == FORMAT_VERSION
    assert problem2.config == problem.config
    side = json.loads((tmp_path / "c.pt.json").read_text())
    assert side["operator"]["class"] == "DeepSetsOperator" and side["train_config"]["batch_size"] == 32


def test_checkpoint_of_another_family_or_version_fails_naming_both(tmp_path):
    problem = make("unicycle")
    path = save_checkpoint(tmp_path / "c.pt", problem, default_operator(problem, enc_width=8, head_width=8))
    with pytest.raises(ValueError, match=r"'unicycle-v1'.*'bumps2d-v1'"):
        load_checkpoint(path, family="bumps2d")
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["meta_json"])
    meta["format_version"] = 99
    payload["meta_json"] = json.dumps(meta)
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(ValueError, match=rf"format version 99.*version {FORMAT_VERSION}"):
        load_checkpoint(tmp_path / "old.pt")


def test_resume_continues_from_the_last_state(tmp_path):
    problem = make("lqr2")
    out = str(tmp_path / "l.pt")
    cfg = TrainConfig(steps=40, eval_every=20, n_train=64, n_val=32, progress=False, lr=1e-3)
    train(problem, cfg, default_operator(problem), out=out)
    result = train(
        problem,
        TrainConfig(steps=80, eval_every=20, n_train=64, n_val=32, progress=False, lr=1e-3),
        resume=out + ".last",
    )
    assert [h["step"] for h in result["history"]] == [0, 20, 40, 60, 80]


def test_bad_train_config_names_the_field():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0).validate()
    with pytest.raises(ValueError, match="lr"):
        TrainConfig(lr=-1.0).validate()


def test_a_fine_tuned_checkpoint_carries_its_lineage(tmp_path, capsys):
    """``nomj train --init`` (and ``--operator basis=K`` re-heading a navigation operator): the new
    checkpoint names what it started from, nearest first, with the parents' steps, hashes and configs."""
    from nomj.cli import main
    from nomj.training import save_checkpoint

    problem = make("nav-v1")
    root = tmp_path / "base.pt"
    save_checkpoint(root, problem, default_operator(problem), TrainConfig(steps=3), step=3)
    small = [
        "--steps",
        "1",
        "--n-train",
        "4",
        "--n-val",
        "2",
        "--batch-size",
        "2",
        "--eval-every",
        "1",
        "--threads",
        "1",
    ]
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    assert main(["train", "nav-v1", "--init", str(root), "--operator", "basis=8", *small, "--out", str(one)]) == 0
    assert main(["train", "nav-v1", "--init", str(one), *small, "--out", str(two)]) == 0
    _, op, meta, _ = load_checkpoint(two)
    assert op.basis == 8
    lineage = meta["lineage"]
    assert [entry["checkpoint"] for entry in lineage] == [str(one), str(root)]
    assert lineage[1]["re_headed"] == {"basis": 8} and lineage[1]["step"] == 3
    assert lineage[0]["weights_sha256"] == load_checkpoint(one)[2]["weights_sha256"]
    bad = ["train", "nav-v1", "--init", str(root), "--operator", "d_model=32", *small, "--out", str(tmp_path / "x.pt")]
    assert main(bad) == 2 and "only basis=K" in capsys.readouterr().err
    # grown to H plans a pass: the lineage says how, the grown operator loads with its H
    three = tmp_path / "three.pt"
    grow = ["train", "nav-v1", "--init", str(two), "--operator", "hypotheses=3", "--operator", "spread=0.3"]
    assert main([*grow, *small, "--out", str(three)]) == 0
    _, op3, meta3, _ = load_checkpoint(three)
    assert op3.hypotheses == 3 and op3.basis == 8
    assert meta3["lineage"][0]["re_headed"] == {"hypotheses": 3, "spread": 0.3}
    alone = ["train", "nav-v1", "--init", str(two), "--operator", "spread=0.3", *small, "--out", str(tmp_path / "y.pt")]
    assert main(alone) == 2 and "it needs hypotheses=H" in capsys.readouterr().err
    flag = [*grow[:-1], "spread=true", *small, "--out", str(tmp_path / "w.pt")]
    assert main(flag) == 2 and "operator: spread must be a number" in capsys.readouterr().err
    again = [
        "train",
        "nav-v1",
        "--init",
        str(three),
        "--operator",
        "hypotheses=2",
        *small,
        "--out",
        str(tmp_path / "z.pt"),
    ]
    assert main(again) == 2 and "single-plan NavOperator" in capsys.readouterr().err
