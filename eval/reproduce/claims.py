"""What every ``nomj reproduce`` experiment shares: claims with computed verdicts, figures,
log-log fits, NLP references, and operators trained once and cached.

Kept apart from :mod:`nomj.eval.reproduce.experiments` (the registry and the runner) so that the
experiment modules import it and the registry imports them, with no cycle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nomj.config import cache_dir


@dataclass
class Claim:
    """A claim of the paper, nomj's measured figure, and the verdict a rule computes from it."""

    claim: str
    figure: str
    holds: bool
    note: str = ""
    changed: bool = False  # holds only with a documented nomj change (errata, closed mazes, ...)

    @property
    def verdict(self) -> str:
        if not self.holds:
            return "does not hold"
        return "holds with nomj's changes" if self.changed else "holds"


def plt():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot

    return pyplot


def save(fig, path: Path, dpi: int = 90) -> str:
    fig.savefig(path, dpi=dpi)
    plt().close(fig)
    return str(path)


def loglog_fit(n, err) -> tuple[float, float]:
    """Least-squares ``log err = a + slope · log n``; returns ``(slope, a)``."""
    x, y = np.log(np.asarray(n, float)), np.log(np.asarray(err, float))
    slope, a = np.polyfit(x, y, 1)
    return float(slope), float(a)


#: the training of each run of a scaling law (all but the steps): the CPU recipe of
#: :mod:`nomj.eval.reproduce.bumps` (at the paper's l_r = 1e-4 and 2,000 steps the curves
#: flattened from N = 128: the optimizer, not the data, limited them)
SCALING_TRAINING = dict(batch_size=64, lr=3e-3, decay_rate=0.8)


def scaling_grid(full: bool) -> tuple[tuple[int, ...], int]:
    """Training-set sizes N and optimizer steps per run: CPU-sized, or ``--full``."""
    return ((8, 32, 128, 512, 2048, 8192), 20_000) if full else ((8, 32, 128, 512, 2048), 6000)


_SHOW_TRAINING = [False]


@contextlib.contextmanager
def show_training(on: bool):
    """Progress bars for the trainings an experiment runs (off in tests)."""
    old, _SHOW_TRAINING[0] = _SHOW_TRAINING[0], on
    try:
        yield
    finally:
        _SHOW_TRAINING[0] = old


def trained_operator(
    problem,
    n: int,
    steps: int,
    lr: float = 1e-4,
    batch_size: int = 32,
    decay_rate: float = 0.9,
    decay_every: int | None = None,
    seed: int = 0,
):
    """The family's default operator trained on a fixed, seeded set of ``n`` tasks.

    A run is cached under ``$NOMJ_CACHE/operators/`` as a regular checkpoint (with its config),
    keyed by the family, its resolved config and the training settings: a rerun of an
    experiment, or another experiment that needs the same operator, loads it instead of training.
    """
    import torch

    from nomj.operators import default_operator
    from nomj.training import TrainConfig, load_checkpoint, save_checkpoint, train

    cfg = TrainConfig(
        steps=steps,
        n_train=n,
        batch_size=min(batch_size, n),
        lr=lr,
        n_val=64,
        eval_every=steps,
        progress=False,
        seed=seed,
        decay_steps=decay_every or max(steps // 10, 1),
        decay_rate=decay_rate,
    )
    key = hashlib.sha256(
        json.dumps(
            [problem.family_id, dataclasses.asdict(problem.config), dataclasses.asdict(cfg)],
            sort_keys=True,
            default=str,
        ).encode()
    ).hexdigest()
    path = cache_dir() / "operators" / f"{problem.family_id}-{key[:16]}.pt"
    if path.is_file():
        try:
            return load_checkpoint(path, family=problem.family_id)[1].eval()
        except (ValueError, OSError, RuntimeError):
            path.unlink(missing_ok=True)  # a torn or stale cache entry: train again
    torch.manual_seed(seed)
    op = default_operator(problem)
    train(problem, dataclasses.replace(cfg, progress=_SHOW_TRAINING[0]), op)
    tmp = path.with_suffix(".tmp.pt")
    save_checkpoint(tmp, problem, op, cfg)
    os.replace(tmp, path)
    Path(str(tmp) + ".json").replace(str(path) + ".json")
    return op.eval()


def nlp_references(problem, tasks, k: int = 4) -> list:
    """Per-instance references: multi-start IPOPT (best of ``k`` starts), the NLP built once."""
    from nomj.solvers import NLPSolver

    solver = NLPSolver(problem, "ipopt")
    return [solver.solve_multistart(t, k=k, seed=i) for i, t in enumerate(tasks)]


def relative_gaps(plans, refs) -> np.ndarray:
    """``(J - J_ref) / |J_ref|`` per task (> 0: the reference is better)."""
    J, R = np.array([p.cost for p in plans]), np.array([p.cost for p in refs])
    return (J - R) / np.maximum(np.abs(R), 1e-12)


def scaling_runs(problems: dict, references, n_val: int, seed: int, full: bool, steps: int | None):
    """One scaling law: for each setting (``problems``: label -> problem) and each training-set
    size N of :func:`scaling_grid`, an operator trained on N tasks, evaluated on ``n_val``
    held-out tasks against ``references(problem, tasks) -> (u_ref (B, N, nu), J_ref (B,))``.

    Returns ``({label: [{"N", "relative_mse", "relative_cost_gap"}, ...]}, steps, slopes)``; the
    slopes are the least-squares log-log fits of the relative MSE."""
    from nomj.eval.bench.solve import operator_plans

    grid, default_steps = scaling_grid(full)
    steps = steps or default_steps
    results: dict = {}
    for label, problem in problems.items():
        held = problem.sample_tasks(n_val, seed=seed)
        u_ref, J_ref = references(problem, held)
        for n in grid:
            plans = operator_plans(problem, trained_operator(problem, n, steps, **SCALING_TRAINING), held)
            u = np.stack([p.controls for p in plans])
            rel = float(np.mean(np.sum((u - u_ref) ** 2, (1, 2)) / np.maximum(np.sum(u_ref**2, (1, 2)), 1e-12)))
            J = np.array([p.cost for p in plans])
            gap = float(np.mean((J - J_ref) / np.abs(J_ref)))
            results.setdefault(label, []).append({"N": n, "relative_mse": rel, "relative_cost_gap": gap})
    slopes = {k: loglog_fit([r["N"] for r in rs], [r["relative_mse"] for r in rs])[0] for k, rs in results.items()}
    return results, steps, slopes
