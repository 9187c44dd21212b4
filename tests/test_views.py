"""Recorded views (``nomj record-views``) and training on them (``nomj train --views``)."""

import gzip
import json

import pytest

from nomj.cli import main
from nomj.problems import make
from nomj.views import read_views, write_views


def _tasks(n=6):
    return make("nav-v1").sample_tasks(n, seed=3)


def test_views_round_trip_to_the_bit(tmp_path):
    tasks = _tasks()
    path = tmp_path / "v.jsonl.gz"
    write_views(path, tasks, {"controller": "nav-no-mpc", "split": "train"})
    meta, back = read_views(path)
    assert meta["split"] == "train" and back == tasks


def test_a_bad_views_file_is_refused_naming_the_file_and_line(tmp_path):
    path = tmp_path / "v.jsonl.gz"
    write_views(path, _tasks(2), {})
    lines = gzip.open(path, "rt").read().splitlines()
    lines[2] = lines[2].replace('"v_ref": ', '"v_ref": -')
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"line 3: v_ref"):
        read_views(path)
    other = tmp_path / "o.jsonl.gz"
    with gzip.open(other, "wt") as f:
        f.write(json.dumps({"hello": 1}) + "\n")
    with pytest.raises(ValueError, match="not a file of recorded views"):
        read_views(other)


def test_record_views_writes_the_controllers_views_of_train_seeds(tmp_path, capsys):
    out = tmp_path / "views.jsonl.gz"
    args = [
        "record-views",
        "--views",
        "3",
        "--every",
        "25",
        "--suites",
        "static-v1",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    meta, views = read_views(out)
    assert len(views) == 3 and meta["split"] == "train" and meta["first_seed"] == 0
    assert meta["controller"] == "nav-no-mpc" and len(meta["checkpoint"]["sha256"]) == 64
    assert all(v.x0[:3] == (0.0, 0.0, 0.0) for v in views)  # robot-frame local problems
    later = tmp_path / "later.jsonl.gz"  # --first-seed: other episodes of the split (a second round's)
    assert main([*args[:-1], str(later), "--views", "1", "--first-seed", "7"]) == 0
    later_meta, (first_later,) = read_views(later)
    assert later_meta["first_seed"] == 7 and first_later != views[0]
    assert main(["record-views", "--first-seed", "4000", "--out", str(later)]) == 2
    assert "first_seed: 4000 is not a train seed (the train split is 0-3999)" in capsys.readouterr().err
    assert main(["record-views", "--suites", "maze-v1", "--out", str(tmp_path / "m.jsonl.gz")]) == 2
    assert "maze-v1 is not a navigation suite" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the test split is never recorded
        main(["record-views", "--split", "test"])
    assert main(["record-views", "--checkpoint", str(tmp_path / "nope.pt"), "--out", str(out)]) == 2
    assert "checkpoint: no such file" in capsys.readouterr().err


def test_record_views_plans_with_the_checkpoint_it_is_given(tmp_path):
    """``--checkpoint``: the episodes are driven by that operator (a fine-tune's parent), and the file says so."""
    from nomj.operators import default_operator
    from nomj.training import TrainConfig, save_checkpoint

    problem = make("nav-v1")
    other = tmp_path / "untrained.pt"
    save_checkpoint(other, problem, default_operator(problem), TrainConfig(steps=1), step=0)
    runs = []
    for ckpt in ("", str(other)):
        out = tmp_path / f"v{len(runs)}.jsonl.gz"
        extra = ["--checkpoint", ckpt] if ckpt else []
        assert (
            main(
                [
                    "record-views",
                    "--views",
                    "4",
                    "--every",
                    "5",
                    "--suites",
                    "static-v1",
                    "--no-progress",
                    *extra,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        runs.append(read_views(out))
    (shipped_meta, shipped), (other_meta, theirs) = runs
    assert other_meta["checkpoint"]["path"] == str(other)
    assert shipped_meta["checkpoint"]["sha256"] != other_meta["checkpoint"]["sha256"]
    assert shipped[0] == theirs[0]  # the same first replan: the same episode start
    assert shipped[1:] != theirs[1:]  # then another operator drove


def test_training_on_views_holds_the_last_out_and_names_the_file(tmp_path):
    from nomj.training import TrainConfig, load_checkpoint, train

    path = tmp_path / "v.jsonl.gz"
    write_views(path, _tasks(5), {"split": "train"})
    problem = make("nav-v1")
    small = dict(steps=1, n_train=2, n_val=2, batch_size=2, eval_every=1, threads=1, progress=False)
    out = tmp_path / "op.pt"
    train(problem, TrainConfig(**small, views_file=str(path), views_val=2), out=str(out))
    meta = load_checkpoint(out)[2]
    (entry,) = meta["metrics"]["views"]
    assert entry["trained"] == 3 and entry["held_out"] == 2 and entry["path"] == str(path)
    assert meta["train_config"]["views_file"] == str(path)
    with pytest.raises(ValueError, match="views_file: .* holds 5 views, not more than views_val = 5"):
        train(problem, TrainConfig(**small, views_file=str(path), views_val=5))


def test_training_on_two_views_files_holds_out_the_last_of_each(tmp_path, monkeypatch):
    from nomj.training import TrainConfig, load_checkpoint, train

    first, second = tmp_path / "a.jsonl.gz", tmp_path / "b.jsonl.gz"
    write_views(first, _tasks(5), {"split": "train", "round": 1})
    write_views(second, _tasks(4)[::-1], {"split": "train", "round": 2})
    problem = make("nav-v1")
    seen = {}
    tensors = type(problem).tensors

    def spy(self, tasks):  # which tasks were trained on and which held out: the two tensors() calls
        seen.setdefault("calls", []).append(list(tasks))
        return tensors(self, tasks)

    monkeypatch.setattr(type(problem), "tensors", spy)
    small = dict(steps=1, n_train=2, n_val=2, batch_size=2, eval_every=1, threads=1, progress=False)
    out = tmp_path / "op.pt"
    train(problem, TrainConfig(**small, views_file=f"{first}, {second}", views_val=1), out=str(out))
    entries = load_checkpoint(out)[2]["metrics"]["views"]
    assert [(e["path"], e["trained"], e["recorded"]["round"]) for e in entries] == [
        (str(first), 4, 1),
        (str(second), 3, 2),
    ]
    (val,) = [c for c in seen["calls"] if len(c) == 2 + 2]  # n_val sampled + one view of each file
    (trained,) = [c for c in seen["calls"] if len(c) == 2 + 4 + 3]  # n_train sampled + the rest
    a, b = _tasks(5), _tasks(4)[::-1]
    assert val[2:] == [a[4], b[3]]  # each file's last view held out, after the sampled held-out tasks
    assert trained[2:] == a[:4] + b[:3]
    for bad, msg in ((f"{first},,{second}", "an empty file name"), (f"{first},{first}", "named twice")):
        with pytest.raises(ValueError, match=f"views_file: .*{msg}"):
            TrainConfig(**small, views_file=bad).validate()
