"""Record the shipped navigation planner's plans on fixed instances: ``tests/data/nav_planner_golden.npz``.

``tests/test_navigation.py::test_the_shipped_planner_plans_as_recorded`` replans the same instances and
asks for the same controls: a change anywhere on the path of a ``nav-no-mpc`` plan (the checkpoint's
loading, the features, the numpy forward pass, the mirror pass, the cost that picks between them)
fails it, where the compute calibration's hashes only see that a plan module's source changed. A new
shipped checkpoint is a deliberate change of every plan: re-record with

    python tools/record_planner_golden.py

and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "nav_planner_golden.npz"
#: the instances: the family's sampler (train-split layouts, walkers, the room), this seed
SEED, COUNT = 2026, 12


def plans():
    """``(checkpoint sha256, controls (COUNT, N, 2), J (COUNT,))`` of the shipped planner today."""
    from nomj.checkpoint_arrays import file_hash, shipped_checkpoint
    from nomj.controllers.nav import NavOperatorPlanner, nav_problem

    problem = nav_problem()
    planner = NavOperatorPlanner.shipped()
    tasks = problem.sample_tasks(COUNT, seed=SEED)
    u = np.stack([np.asarray(planner(t).controls, dtype=float) for t in tasks])
    J = np.array([problem.costs(t, [ui])[0] for t, ui in zip(tasks, u)])
    return file_hash(shipped_checkpoint("nav-v1")), u, J


def main() -> None:
    sha, u, J = plans()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    np.savez(OUT, sha256=np.array(sha), controls=u, J=J, seed=SEED)
    print(f"wrote {OUT} ({len(u)} plans of the checkpoint {sha[:12]}, J median {np.median(J):.3f})")


if __name__ == "__main__":
    main()
