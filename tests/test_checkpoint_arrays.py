"""Checkpoints read without torch (nomj.checkpoint_arrays) and the planners built from them: the same
arrays as torch.load, the same checks, the same plans; a NO-MPC episode that never imports torch."""

import inspect
import json
import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from nomj.checkpoint_arrays import CHECKPOINT_DIR, read_checkpoint, shipped_checkpoint
from nomj.checkpoint_arrays import weights_hash as array_hash
from nomj.fastpath import NumpyDeepSets
from nomj.operators import DeepSetsOperator, default_operator
from nomj.problems import make
from nomj.training import load_checkpoint, save_checkpoint, weights_hash

SHIPPED = sorted(CHECKPOINT_DIR.glob("*.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_checkpoint_reads_as_torch_loads_it(path):
    meta, state = read_checkpoint(path)
    _, operator, meta_t, payload = load_checkpoint(path)
    assert meta == meta_t and sorted(state) == sorted(payload["state_dict"])
    for name, t in payload["state_dict"].items():
        a = np.asarray(state[name])
        assert a.dtype == t.numpy().dtype and a.shape == tuple(t.shape) and a.tobytes() == t.numpy().tobytes()
    assert array_hash(state) == weights_hash(payload["state_dict"]) == meta["weights_sha256"]
    net = NumpyDeepSets.from_state(meta["operator"], state)
    if isinstance(operator, DeepSetsOperator) and operator.time_mode == "grid":
        ref = NumpyDeepSets(operator)  # the twin from the module: the same float32 arrays, bit for bit
        for layers in ("g1", "g2"):
            got, want = getattr(net, layers) or [], getattr(ref, layers) or []
            assert len(got) == len(want)
            for (w, b), (w0, b0) in zip(got, want):
                assert w.tobytes() == w0.tobytes() and w.flags.c_contiguous and b.tobytes() == b0.tobytes()
        for k in ("n_steps", "nu", "out_scale", "free_time", "t_min", "u_bound", "time_scaled"):
            assert getattr(net, k) == getattr(ref, k), k
    else:
        assert net is None  # mazes: no numpy DeepSets twin


def test_the_twins_defaults_are_the_operators():
    sig = inspect.signature(DeepSetsOperator).parameters
    assert {k: sig[k].default for k in NumpyDeepSets.DEFAULTS} == NumpyDeepSets.DEFAULTS


def test_the_reader_checks_what_load_checkpoint_checks(tmp_path):
    problem = make("unicycle")
    path = save_checkpoint(tmp_path / "c.pt", problem, default_operator(problem, enc_width=8, head_width=8))
    for fn in (read_checkpoint, load_checkpoint):
        with pytest.raises(ValueError, match=r"'unicycle-v1'.*'bumps2d-v1'"):
            fn(path, family="bumps2d")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(ValueError, match="not a readable nomj checkpoint"):
        read_checkpoint(bad)
    with pytest.raises(ValueError, match="no such file"):
        read_checkpoint(tmp_path / "missing.pt")
    # weights changed behind the hash: refused, as load_checkpoint refuses them
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["g1.0.bias"] += 1.0
    torch.save(payload, tmp_path / "tampered.pt")
    with pytest.raises(ValueError, match="do not match their hash"):
        read_checkpoint(tmp_path / "tampered.pt")
    # a pickle that names any other global is refused, not run
    evil = tmp_path / "evil.pt"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("evil/data.pkl", pickle.dumps({"meta_json": json.dumps({}), "state_dict": print}))
    with pytest.raises(ValueError, match="refused"):
        read_checkpoint(evil)


def test_a_planner_from_the_arrays_plans_as_the_modules_and_loads_it_on_demand():
    from nomj.planners import OperatorPlanner

    fam = "delivery-robot-v4"
    fast = OperatorPlanner.from_checkpoint(shipped_checkpoint(fam), family=fam)
    assert fast._operator is None and fast._compiled_views is not None  # no module read
    problem, operator, _, _ = load_checkpoint(shipped_checkpoint(fam), family=fam)
    ref = OperatorPlanner(problem, operator)
    for task in problem.sample_tasks(4, seed=5):
        a, b = fast(task), ref(task)
        assert np.array_equal(a.controls, b.controls) and np.array_equal(a.states, b.states) and a.horizon == b.horizon
        pa, ca = fast.plan_and_score(task, [b])
        pb, cb = ref.plan_and_score(task, [b])
        assert ca == cb and np.array_equal(pa.states, pb.states)
    module = fast.operator  # a torch path asks: the module, loaded now, the checkpoint's
    assert isinstance(module, DeepSetsOperator) and not module.training
    assert all(torch.equal(v, operator.state_dict()[k]) for k, v in module.state_dict().items())


def test_a_no_mpc_sweep_episode_never_imports_torch():
    code = (
        "import dataclasses, sys\n"
        "from nomj.eval.sweeps import runner as sweep\n"
        "from nomj.eval.episode.spec import EpisodeSpec\n"
        "spec = EpisodeSpec(video=False, controller='no-mpc', seed=5001, max_time=8.0)\n"
        "row = sweep.episode_row({'spec': dataclasses.asdict(spec), 'labels': {}, 'key': 'k', 't_ref': None})\n"
        "assert row['termination'] != 'fault', row\n"
        "print('torch' in sys.modules, row['replans'] > 0, row['executed_cost'] is not None)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.split() == ["False", "True", "True"], out.stdout + out.stderr


def test_the_executed_cost_in_numpy_is_the_torch_definitions_to_rounding():
    """executed_cost evaluates the problem's own integrand and terminal cost in numpy (it was torch's):
    the same number to float64 rounding, on a recorded episode."""
    import dataclasses

    from nomj.eval.episode.runner import _smooth, executed_cost, run
    from nomj.eval.episode.spec import EpisodeSpec, scenario_of
    from nomj.problems.ops import TorchOps
    from nomj.units import DEFAULT_UNITS

    ep = run(EpisodeSpec(video=False, seed=5002, max_time=10.0), write=False, progress=False)
    problem, recs = make(scenario_of(ep.spec).planner_id), ep.result.records
    states = np.array([r["state"] for r in recs])
    states[:, 2] = np.unwrap(states[:, 2])
    t = DEFAULT_UNITS.to_paper_time(np.array([r["t"] for r in recs]))
    w = int(round(0.5 / np.median(np.diff([r["t"] for r in recs]))))
    u = np.stack([np.diff(_smooth(states[:, 2], w)) / np.diff(t), np.diff(_smooth(states[:, 3], w)) / np.diff(t)], 1)
    env = problem.tensors([dataclasses.replace(ep.task, x0=tuple(states[0]))], dtype=torch.float64)
    run_t = problem.integrand(
        torch.as_tensor(t[None, :-1]), torch.as_tensor(states[None, :-1]), torch.as_tensor(u[None]), env, TorchOps
    )
    want = float((run_t[0] * torch.as_tensor(np.diff(t))).sum())
    want += float(problem.terminal(torch.as_tensor(states[None, -1]), env, float(t[-1]), TorchOps)[0])
    assert executed_cost(problem, ep.task, recs, DEFAULT_UNITS) == pytest.approx(want, rel=1e-13)
