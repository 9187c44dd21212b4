"""Solver-labelled datasets (`nomj dataset`) and the teacher term of training."""

from pathlib import Path

import numpy as np
import pytest
import torch

from nomj.dataset import load_dataset, solve_dataset
from nomj.operators import default_operator
from nomj.problems import make
from nomj.solvers import NLPSolver
from nomj.training import TeacherTerm, TrainConfig, train


@pytest.fixture(scope="module")
def lqr_data(tmp_path_factory):
    problem = make("lqr2")
    path = tmp_path_factory.mktemp("data") / "lqr.npz"
    solve_dataset(problem, 12, path, seed=3, multistart=1, workers=1, chunk=5, progress=False)
    return problem, path


def test_dataset_holds_the_solvers_plans_for_the_sampled_tasks(lqr_data):
    problem, path = lqr_data
    data = load_dataset(path, problem)
    assert data["controls"].shape == (12, problem.n_steps, problem.nu) and data["success"].all()
    assert [t.to_json() for t in data["tasks"]] == [t.to_json() for t in problem.sample_tasks(12, 3)]
    # the stored plan is what the solver returns for that task (chunks keep the order)
    plan = NLPSolver(problem, "ipopt").solve(data["tasks"][7])
    np.testing.assert_allclose(data["controls"][7], plan.controls, atol=1e-6)
    assert data["cost"][7] == pytest.approx(plan.cost, rel=1e-6)
    assert data["meta"]["family"] == "lqr2-v1" and data["meta"]["n"] == 12


def test_dataset_of_another_family_fails_naming_both(lqr_data, tmp_path):
    _, path = lqr_data
    with pytest.raises(ValueError, match=r"'lqr2-v1'.*'unicycle-v1'"):
        load_dataset(path, make("unicycle"))
    with pytest.raises(ValueError, match="teacher: no such file"):
        load_dataset(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="multistart"):
        solve_dataset(make("lqr2"), 2, tmp_path / "x.npz", multistart=0)
    with pytest.raises(ValueError, match="out: a dataset is one .npz file"):
        solve_dataset(make("lqr2"), 2, tmp_path / "x.txt", multistart=1)


def test_a_dataset_written_to_a_folder_lands_inside_it(tmp_path):
    for out in (tmp_path, str(tmp_path / "new") + "/"):  # an existing folder, a folder to be made
        path = solve_dataset(make("lqr2"), 2, out, multistart=1, progress=False)
        assert path.parent == Path(str(out).rstrip("/")) and path.name == "lqr2-v1.npz"
        assert len(load_dataset(path)["tasks"]) == 2


def test_teacher_term_pulls_the_operator_to_the_solver_plans(lqr_data):
    problem, path = lqr_data
    teacher = TeacherTerm(problem, path)
    torch.manual_seed(0)
    op = default_operator(problem)
    idx = torch.arange(teacher.n)
    with torch.no_grad():
        before = float(teacher.loss(problem, op, idx))
    # teacher weight 1e4, J's weight 1: the regression dominates the first steps
    cfg = TrainConfig(
        steps=60,
        batch_size=12,
        lr=3e-3,
        eval_every=60,
        n_train=0,
        n_val=8,
        progress=False,
        teacher=str(path),
        teacher_weight=1e4,
        teacher_fraction=1.0,
    )
    op = train(problem, cfg, op)["operator"]
    with torch.no_grad():
        after = float(teacher.loss(problem, op, idx))
    assert after < 0.3 * before
    with pytest.raises(ValueError, match="teacher_fraction"):
        TrainConfig(teacher_fraction=2.0).validate()
