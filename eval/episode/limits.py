"""The time-limit policy of an episode, one definition for ``nomj episode``, the sweeps and
``nomj eval delivery``: free-time tasks get ``max(default, 1.5·T* + 20 s)`` from the NLP's
full-information optimum T*, mazes :data:`MAZE_TIME_LIMIT`, fixed-horizon tasks 1.5 × T + 20 s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from nomj.eval.episode.spec import planning_view, scenario_of

#: time limit of maze episodes, s: a 5x5 maze path is up to ~40 m at the reference's 0.8 m/s
MAZE_TIME_LIMIT = 120.0
#: an episode may take this many times its reference time (T, or the NLP's T*) ...
TIME_LIMIT_FACTOR = 1.5
#: ... plus this, s: time to turn, accelerate and replan that the analytic optimum does not spend
TIME_LIMIT_MARGIN_S = 20.0


def default_time_limit(problem, units=None) -> float:
    """1.5 x the horizon (free-time problems: 2.5 paper units, 50 s) + 20 s."""
    from nomj.units import DEFAULT_UNITS

    units = units or DEFAULT_UNITS
    return float(units.to_si_time(getattr(problem.config, "horizon", 2.5))) * TIME_LIMIT_FACTOR + TIME_LIMIT_MARGIN_S


def reference_time(spec, task, solver=None) -> float | None:
    """``T*`` (s) of the full-information NLP on the robot's view of the task. With a crowd model the
    NLP sees the walls alone: people who walk are not where they stood at t = 0, so their initial
    places would only make T* a function of a snapshot."""
    from nomj.problems import make
    from nomj.solvers import NLPSolver
    from nomj.units import DEFAULT_UNITS

    problem = make(scenario_of(spec).planner_id)
    solver = solver or NLPSolver(problem, "ipopt")
    if spec.crowd.active:
        task = dataclasses.replace(task, bumps=())
    plan = solver.solve_multistart(planning_view(spec)(task), k=4, seed=spec.seed)
    if not plan.success:
        return None
    return float(DEFAULT_UNITS.to_si_time(plan.horizon))


def episode_time_limit(spec, t_ref: float | None) -> float:
    """The episode's time limit, s: ``spec.max_time`` when set, else the default of
    :func:`nomj.eval.episode.runner.run` (95 s) raised to ``1.5·T* + 20 s`` for tasks whose
    full-information optimum alone takes longer — the same limit for every controller."""
    from nomj.problems import make

    if spec.max_time:
        return spec.max_time
    default = default_time_limit(make(spec.family))
    return max(default, TIME_LIMIT_FACTOR * t_ref + TIME_LIMIT_MARGIN_S) if t_ref else default


def time_limit(spec, problem, task, t_ref: float | None = None) -> tuple[float, float | None]:
    """``(max_time, T*)`` of an episode: ``spec.max_time`` when set; free-time tasks
    :func:`episode_time_limit` (T* solved here unless given); mazes :data:`MAZE_TIME_LIMIT`;
    others :func:`default_time_limit`."""
    if spec.max_time:
        return spec.max_time, t_ref
    if problem.free_time:
        t_ref = reference_time(spec, task) if t_ref is None else t_ref
        return episode_time_limit(spec, t_ref), t_ref
    if scenario_of(spec).maze:
        return MAZE_TIME_LIMIT, t_ref
    return default_time_limit(problem), t_ref


#: the reference speed of the bounded score, m/s: a brisk indoor delivery robot (nomj's maze
#: controllers cruise at 0.8 m/s; people walk at 1.0-1.4 m/s)
V_REF = 1.0
#: the bounded score's clip: a success slower than SCORE_CLIP x t_ref still scores 1 / SCORE_CLIP
SCORE_CLIP = 4.0


def route_time(task, units=None) -> float:
    """``t_ref`` of the bounded score, s: the shortest route from start to target around the known
    walls, kept the robot's radius from them (:func:`nomj.problems.paths.shortest_path`), at
    :data:`V_REF` — a function of the map alone, the same for every controller."""
    import numpy as np

    from nomj.problems.paths import shortest_path
    from nomj.sim.scene import ROBOT_RADIUS, task_geometry
    from nomj.units import DEFAULT_UNITS

    units = units or DEFAULT_UNITS
    walls, _, x0, target = task_geometry(task)
    route = shortest_path(x0[:2], target[:2], walls, ROBOT_RADIUS / units.length, bounds=(-0.5, 1.5))
    return float(np.hypot(*np.diff(route, axis=0).T).sum() * units.length / V_REF)


def score(success: bool, time_to_goal_s: float | None, t_ref: float | None) -> float | None:
    """The bounded score (BARN's form): ``success x t_ref / clip(t, t_ref, SCORE_CLIP x t_ref)``,
    in [1/SCORE_CLIP, 1] on success, 0 on failure; never above 1, so a fast reckless run cannot
    outrank a safe one. ``t_ref``: :func:`route_time`. One definition for the sweeps' rows and the
    Gym env's ``info``."""
    if not t_ref or t_ref <= 0:
        return None
    if not (success and time_to_goal_s):
        return 0.0
    return t_ref / min(max(time_to_goal_s, t_ref), SCORE_CLIP * t_ref)


def t_star_ratio(success: bool, time_to_goal_s: float | None, t_star: float | None) -> float | None:
    """``T*/T`` on success (T* the full-information NLP's optimal time), 0 on failure, None without
    T*: how the achieved time compares with the optimum of the cost J (unbounded: J also weighs
    control effort and the barrier, so a faster-than-optimal run exceeds 1)."""
    if not t_star:
        return None
    return t_star / time_to_goal_s if success and time_to_goal_s else 0.0


def cached_time_limit(spec, problem, task) -> tuple[float, float | None]:
    """:func:`time_limit` with T* read from (and written to) the :class:`ReferenceCache` of the
    sweeps: the Gym env's resets of seeds a sweep has solved cost nothing."""
    if spec.max_time or not problem.free_time:
        return time_limit(spec, problem, task)
    from nomj.problems import make

    cache = ReferenceCache(make(scenario_of(spec).planner_id))
    key = cache.key(task, spec.seed)
    if key in cache.table:
        return time_limit(spec, problem, task, cache.table[key])
    max_time, t_ref = time_limit(spec, problem, task)
    cache.table[key] = t_ref
    cache.save()
    return max_time, t_ref


class ReferenceCache:
    """``T*`` per (task, seed, planner config), kept in ``$NOMJ_CACHE/reference_times.json``
    (``NOMJ_CACHE`` defaults to ``runs/cache``): the
    multi-start NLP costs ~1 s a task, and several evaluations of one seed range share it. The
    key hashes the task's JSON and the planner family's resolved config, so a changed family or
    sampler never reads a stale entry."""

    def __init__(self, problem, path=None):
        import hashlib

        from nomj.config import cache_dir

        path = path or cache_dir() / "reference_times.json"
        self.path, self._hash = Path(path), hashlib.sha256
        self.salt = json.dumps([problem.family_id, dataclasses.asdict(problem.config)], sort_keys=True, default=str)
        try:
            self.table = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.table = {}

    def key(self, task, seed) -> str:
        return self._hash(f"{self.salt}|{task.to_json()}|{seed}".encode()).hexdigest()

    def save(self):
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:  # merge with what another process saved meanwhile
                table = {**json.loads(self.path.read_text()), **self.table}
            except (OSError, ValueError):
                table = self.table
            from nomj.jsonio import write_json

            write_json(self.path, table, indent=None)
        except OSError:  # a read-only place: the cache is an optimization only
            pass
