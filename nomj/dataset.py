"""Solver-labelled task sets: ``nomj dataset FAMILY`` (optional teacher for ``nomj train``).

The paper trains its operators on the cost alone. A set of tasks solved by the NLP
(multi-start IPOPT on the same discretized problem) gives a reference: the optimal costs and
horizons a learned operator should approach, and an optional teacher — ``nomj train --teacher
FILE`` adds a fading regression toward the solver's trajectories (see
:class:`nomj.training.TeacherTerm`). On the delivery family the teacher did not beat cost-only
training, so the shipped delivery operator is trained on the cost alone (docs/results.md, Cost-only
training).

A dataset is one ``.npz`` file: ``tasks`` (JSON strings), ``controls`` ``(n, N, nu)``,
``horizon`` ``(n,)``, ``cost`` ``(n,)``, ``success`` ``(n,)`` and ``meta`` (JSON: family, problem
config, solver settings, seed). It is written in chunks as the solves finish, so an interrupted
run keeps what it has.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np

DATASET_VERSION = 1


def _solve_chunk(args):
    family, config, task_json, multistart, seed = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from .problems import make_from_config, task_from_json
    from .solvers import NLPSolver

    problem = make_from_config(family, config)
    solver = _solver_cache.get(family)
    if solver is None:
        solver = _solver_cache[family] = NLPSolver(problem, "ipopt")
    out = []
    for i, s in enumerate(task_json):
        task = task_from_json(s)
        plan = solver.solve_multistart(task, k=multistart, seed=seed + i) if multistart > 1 else solver.solve(task)
        out.append((np.asarray(plan.controls, float), float(plan.horizon), float(plan.cost), bool(plan.success)))
    return out


_solver_cache: dict = {}


def solve_dataset(
    problem,
    n: int,
    out,
    seed: int = 12345,
    multistart: int = 4,
    workers: int = 1,
    chunk: int = 20,
    progress: bool = True,
) -> Path:
    """Sample ``n`` tasks of ``problem`` (seed ``seed``), solve each with the NLP, write ``out``.

    Args:
        problem: the family (its sampler and its NLP).
        n: number of tasks.
        out: ``.npz`` path (rewritten after every chunk); a folder (existing, or written with a
            trailing ``/``) gets ``<family>.npz`` inside it.
        seed: task seed (keep it apart from the training seed stream).
        multistart: IPOPT starts per task (best converged plan kept); 1 = zero guess only.
        workers: solver processes (each builds the NLP once).
        chunk: tasks per work item.
    """
    if n < 1:
        raise ValueError(f"n: must be >= 1, got {n!r}")
    if multistart < 1:
        raise ValueError(f"multistart: must be >= 1, got {multistart!r}")
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers!r}")
    folder = str(out).endswith(("/", os.sep)) or Path(out).is_dir()
    out = Path(out) / f"{problem.family_id}.npz" if folder else Path(out)
    if out.suffix != ".npz":  # checked before any solve: a bad name must not cost the work
        raise ValueError(f"out: a dataset is one .npz file (or a folder for it), got {str(out)!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tasks = problem.sample_tasks(n, seed)
    task_json = [t.to_json() for t in tasks]
    config = dataclasses.asdict(problem.config)
    items = [(problem.family_id, config, task_json[i : i + chunk], multistart, seed + i) for i in range(0, n, chunk)]
    meta = {
        "version": DATASET_VERSION,
        "family": problem.family_id,
        "problem_config": config,
        "solver": "ipopt",
        "multistart": multistart,
        "seed": seed,
        "n": n,
    }
    results: list = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=f"solve {problem.family_id}", unit="task")
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        for part in pool.imap(_solve_chunk, items):  # in order, so results line up with task_json
            results.extend(part)
            _write(out, task_json[: len(results)], results, dict(meta, wall_s=time.perf_counter() - t0))
            if bar is not None:
                bar.update(len(part))
                bar.set_postfix(
                    ok=f"{np.mean([r[3] for r in results]):.0%}", J=f"{np.median([r[2] for r in results]):.3g}"
                )
    if bar is not None:
        bar.close()
    return out


def _write(out: Path, task_json, results, meta):
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        tasks=np.array(task_json),
        controls=np.stack([r[0] for r in results]),
        horizon=np.array([r[1] for r in results]),
        cost=np.array([r[2] for r in results]),
        success=np.array([r[3] for r in results]),
        meta=np.array(json.dumps(meta)),
    )
    os.replace(tmp, out)


def load_dataset(path, problem=None) -> dict:
    """Read a dataset; with ``problem``, check it was solved for that family.

    Returns a dict with ``tasks`` (Task objects), ``controls``, ``horizon``, ``cost``, ``success``
    and ``meta``.
    """
    from .problems import task_from_json

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"teacher: no such file {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            data = {k: z[k] for k in ("controls", "horizon", "cost", "success")}
            tasks = [task_from_json(str(s)) for s in z["tasks"]]
    except Exception as exc:  # noqa: BLE001 - truncated, text or foreign files
        raise ValueError(
            f"teacher {str(path)!r}: not a readable nomj dataset (truncated or another format: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    if meta.get("version") != DATASET_VERSION:
        raise ValueError(f"teacher {path.name}: dataset version {meta.get('version')} is not {DATASET_VERSION}")
    if problem is not None:
        if meta["family"] != problem.family_id:
            raise ValueError(f"teacher {path.name}: solved for family {meta['family']!r}, not {problem.family_id!r}")
        if data["controls"].shape[1:] != (problem.n_steps, problem.nu):
            raise ValueError(
                f"teacher {path.name}: controls of shape {data['controls'].shape[1:]}, the problem "
                f"has (n_steps, nu) = {(problem.n_steps, problem.nu)}"
            )
    data["tasks"], data["meta"] = tasks, meta
    return data
