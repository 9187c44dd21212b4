"""On-policy replan views: the tasks an MPC controller actually hands its operator (DAgger-style data).

An operator trained on a family's sampled tasks meets, inside MPC, states the sampler rarely
draws: the robot already moving, 1.5-2 m from a pedestrian that has just become visible, the
previous plan running straight through it. Measured on ``delivery-onpath-v1`` (seeds
4000-4099, shipped ``delivery-robot-v3``): 18 of the 19 failures were such collisions, and at the
first replan after the detection the operator's plan passed 0.08 m from the pedestrian's centre
at cost J = 137 where multi-start IPOPT found J = 31 with 1.3 m clearance.

:func:`collect_views` runs seeded closed-loop episodes (training seeds, never the evaluation
ones) with a recording planner and keeps every view the planner was asked to plan for — the
planner family's task (obstacles already grown by the robot's margins) from the measured state —
in which a pedestrian is visible: all of those in the first ``burst_s`` seconds after the
visible set changed (the moment a plan must change), every ``every``-th one after that. Written as
JSON lines of tasks, they are the ``extra_tasks`` of :class:`nomj.training.TrainConfig`: training
stays cost-only (the paper's self-supervised loss, no solver data); only the distribution of
initial states moves toward the states the controller visits (Ross et al., DAgger, 2011).
"""

from __future__ import annotations

import dataclasses
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .spec import EpisodeSpec, planner_family

#: the reference time handed to episodes (their time limit is then the default 95 s); views need no T*
_T_REF = 50.0


class RecordingPlanner:
    """A planner that remembers the tasks (views) it was asked to plan for, with the episode time."""

    def __init__(self, inner):
        self.inner = inner
        self.problem = getattr(inner, "problem", None)
        self.views: list = []
        if hasattr(inner, "plan_and_score"):
            self.plan_and_score = self._plan_and_score

    def _plan_and_score(self, task, others):
        self.views.append(task)
        return self.inner.plan_and_score(task, others)

    def __call__(self, task, warm_start=None):
        self.views.append(task)
        return self.inner(task, warm_start=warm_start)


def select_views(views, every: int, burst: int) -> list:
    """The views with a visible pedestrian: the first ``burst`` after each change of the visible set,
    then every ``every``-th."""
    out, last_key, since = [], None, 0
    for v in views:
        key = tuple(b.center for b in v.bumps)
        if key != last_key:
            last_key, since = key, 0
        if v.bumps and (since < burst or since % every == 0):
            out.append(v)
        since += 1
    return out


def _views_of_seeds(args) -> list[str]:
    spec_dict, seeds, every, burst, threads = args
    import torch

    torch.set_num_threads(threads)
    from .episodes import Planners, make_planner
    from .episodes import run as run_episode

    out = []
    for seed in seeds:
        spec = EpisodeSpec(**{**spec_dict, "seed": seed})
        rec = RecordingPlanner(make_planner(spec, "operator"))
        run_episode(spec, planners=Planners(rec), write=False, progress=False, t_ref=_T_REF)
        out.extend(t.to_json() for t in select_views(rec.views, every, burst))
    return out


def collect_views(
    spec: EpisodeSpec,
    episodes: int,
    out,
    every: int = 1,
    burst: int = 0,
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """Run ``episodes`` seeded episodes of ``spec`` (seeds ``spec.seed ...``), write the selected views.

    Args:
        spec: the episode template (family, controller, sensing, checkpoint; its seed is the first).
        episodes: how many consecutive seeds.
        out: a ``.jsonl`` file: one task (the planner family's) per line.
        every: keep every ``every``-th view with a pedestrian visible ...
        burst: ... and the first ``burst`` views after each change of the visible set.
        workers: processes (default: the number of cores).

    Returns:
        ``{"views": n, "episodes": episodes, "seeds": [first, last], "planner_family": ...}``.
    """
    spec.validate()
    if spec.controller != "no-mpc":
        raise ValueError(f"controller: views are collected from the operator's MPC ('no-mpc'), got {spec.controller!r}")
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: must be a positive integer, got {episodes!r}")
    if every < 1 or burst < 0:
        raise ValueError(f"every/burst: need every >= 1 and burst >= 0, got {every}, {burst}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    workers = workers or os.cpu_count() or 1
    seeds = list(range(spec.seed, spec.seed + episodes))
    chunks = [seeds[i : i + 5] for i in range(0, len(seeds), 5)]
    spec_dict = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
    jobs = [(spec_dict, c, every, burst, 1) for c in chunks]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="replan views", unit="episode", dynamic_ncols=True)
    n = 0
    tmp = out.with_suffix(out.suffix + ".tmp")
    with open(tmp, "w") as f:
        if workers <= 1:
            results = map(_views_of_seeds, jobs)
            pool = None
        else:
            import multiprocessing as mp

            from .sweep import child_threads

            with child_threads(1):  # the workers start (at submission) with one BLAS thread each
                pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))
                results = pool.map(_views_of_seeds, jobs)
        try:
            for chunk, lines in zip(chunks, results):
                for line in lines:
                    f.write(line + "\n")
                n += len(lines)
                if bar is not None:
                    bar.update(len(chunk))
                    bar.set_postfix(views=n)
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
            if bar is not None:
                bar.close()
    os.replace(tmp, out)
    info = {
        "views": n,
        "episodes": episodes,
        "seeds": [seeds[0], seeds[-1]],
        "planner_family": planner_family(spec),
        "family": spec.family,
        "controller": spec.controller,
        "checkpoint": spec.checkpoint or "shipped",
        "every": every,
        "burst": burst,
    }
    out.with_suffix(".json").write_text(json.dumps(info, indent=1) + "\n")
    return info
