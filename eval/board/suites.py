"""Frozen, versioned suites: named sets of episodes that a result can be quoted against.

A :class:`Suite` fixes everything of its episodes but the controller: the family, sensing, crowd
model, physics tier and time limit (``changes``, the :class:`~nomj.eval.episode.spec.EpisodeSpec` fields
it sets, written out in full: a stress tier is its values, not the name of a preset that may
change), and its seeds, split into ``train`` / ``selection`` / ``test`` ranges. Report on
``test``; choose models and settings on ``selection``; ``train`` is what a learned controller may
be trained on. The definition's SHA-256 (:meth:`Suite.digest`) enters every row's key, so a row
is never quoted against a suite it did not run; ``tests/test_crowd.py`` holds the digests of the
shipped suites, so changing one fails until it is given a new version (a new name).

nomj's own operators were trained on their planner families' task samplers (streams seeded by
``nomj train --seed``), not on episode seeds: no suite seed was ever trained on. Their settings
were selected on seeds 4000-4299 (docs/results.md), the ``selection`` split of every suite here.

``nomj suite list / show NAME / run NAME`` (``nomj leaderboard`` runs several).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

SPLITS = ("train", "selection", "test")
#: the seed ranges [first, last) of every suite's splits
SEEDS = {"train": (0, 4000), "selection": (4000, 4300), "test": (6000, 6500)}

#: the medium stress tier (``nomj stress --preset medium`` when the suite was made), frozen as values
STRESS_MEDIUM = {
    "pedestrian_speed": 0.25,
    "physics": {
        "floor_friction": 0.5,
        "mass_scale": 1.5,
        "wheel_radius_error": 0.05,
        "actuator_gain": 0.5,
        "force_limit": 1.5,
        "timestep": 0.0125,
    },
    "disturbances": {
        "action_delay": 2,
        "observation_delay": 2,
        "state_noise": 0.02,
        "command_noise": 1.0,
        "detection_dropout": 0.3,
        "detection_stuck": 0.3,
        "push_force": 20.0,
        "slip_friction": 0.3,
    },
}


@dataclass(frozen=True)
class Suite:
    name: str
    summary: str
    changes: dict
    seeds: dict = field(default_factory=lambda: dict(SEEDS))

    def definition(self) -> dict:
        return {"name": self.name, "changes": self.changes, "seeds": {k: list(v) for k, v in self.seeds.items()}}

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the definition (name, changes, seed splits)."""
        text = json.dumps(self.definition(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def seed_list(self, split: str = "test", episodes: int | None = None, first: int | None = None) -> list[int]:
        if split not in SPLITS:
            raise ValueError(f"split: must be one of {', '.join(SPLITS)}, got {split!r}")
        lo, hi = self.seeds[split]
        start = lo if first is None else first
        if not lo <= start < hi:
            raise ValueError(f"seed: {self.name}'s {split} seeds are {lo}-{hi - 1}, got {start}")
        n = hi - start if episodes is None else episodes
        if not 1 <= n <= hi - start:
            raise ValueError(
                f"episodes: {self.name}'s {split} split has {hi - start} seeds from {start}, asked for {n}"
            )
        return list(range(start, start + n))

    def spec(self, base, controller: str | None = None, seed: int | None = None, compute: str | None = None):
        """``base`` (an EpisodeSpec) with the suite's changes, the controller, the seed and the board's
        compute mode (which a suite's changes never name), as one new spec: validated once."""
        from nomj.sim.crowd import CrowdParams
        from nomj.sim.physics import Disturbances, PhysicsParams

        kw = {}
        for k, v in self.changes.items():
            if isinstance(v, dict):
                cls = {"physics": PhysicsParams, "disturbances": Disturbances, "crowd": CrowdParams}[k]
                v = dataclasses.replace(getattr(base, k), **v) if isinstance(getattr(base, k), cls) else cls(**v)
            kw[k] = v
        if controller is not None:
            kw["controller"] = controller
        if seed is not None:
            kw["seed"] = seed
        if compute is not None:
            kw["compute"] = compute
        return dataclasses.replace(base, **kw)


#: the walkers' attention: the probability that one sees the robot and yields to it. 0.9: 1 walker
#: in 10 does not look up, so a reactive controller still needs a plan (with 1.0 everyone yields;
#: chosen on selection seeds: docs/results.md, The crowd's attention).
ATTENTION = 0.9


def _crowd(lo: int, hi: int, speed: float, attention: float = 1.0) -> dict:
    return {
        "crowd_model": "jupedsim",
        "crowd_min": lo,
        "crowd_max": hi,
        "crowd_speed": speed,
        "crowd_attention": attention,
    }


SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            "static-v1",
            "today's task: the room (delivery-onpath-v2), 1-2 standing pedestrians on the way, radius sensing",
            {"family": "delivery-onpath-v2", "sensing": "radius"},
        ),
        Suite(
            "walking-v1",
            "the room (delivery-crowd-v1), 2-6 people walking at 1.0 m/s, 9 in 10 of whom see the robot, radius "
            "sensing",
            {"family": "delivery-crowd-v1", "sensing": "radius", "crowd": _crowd(2, 6, 1.0, ATTENTION)},
        ),
        Suite(
            "crowd-v1",
            "the room (delivery-crowd-v1), 8-12 people walking at 1.3 m/s, 9 in 10 of whom see the robot, 72-ray lidar",
            {"family": "delivery-crowd-v1", "sensing": "lidar", "crowd": _crowd(8, 12, 1.3, ATTENTION)},
        ),
        Suite(
            "stress-medium-v1",
            "today's task under the medium stress tier (every axis at once, frozen at the suite's making)",
            {"family": "delivery-onpath-v2", "sensing": "radius", **STRESS_MEDIUM},
        ),
        Suite("maze-v1", "maze5-v3: a closed 5x5 maze, start anywhere", {"family": "maze5-v3"}),
        Suite(
            "office-v1",
            "generated floor plans (delivery-office-v1: rooms, corridor, doorways, furniture), 2-6 people walking "
            "at 1.0 m/s, 9 in 10 of whom see the robot, radius sensing; a seed's layout is its own",
            {"family": "delivery-office-v1", "sensing": "radius", "crowd": _crowd(2, 6, 1.0, ATTENTION)},
        ),
    )
}
#: what ``nomj leaderboard`` runs without ``--suites``: the published board (README, docs/results.md).
#: Named, not every suite: a suite added later (``office-v1``) is run by name until the board's
#: numbers are re-published with it
DEFAULT_SUITES = ("static-v1", "walking-v1", "crowd-v1", "stress-medium-v1", "maze-v1")


def get(name: str) -> Suite:
    if name not in SUITES:
        raise ValueError(f"suite: unknown {name!r}; valid: {', '.join(SUITES)}")
    return SUITES[name]


def describe(suite: Suite) -> str:
    from nomj.eval.episode.spec import EpisodeSpec

    base = EpisodeSpec()
    spec = suite.spec(base)
    lines = [
        f"{suite.name}: {suite.summary}",
        f"  digest  {suite.digest()}",
        *(f"  {k:9s} seeds {lo}-{hi - 1} ({hi - lo})" for k, (lo, hi) in suite.seeds.items()),
        "  spec (changes from the defaults):",
    ]
    d0, d1 = dataclasses.asdict(base), dataclasses.asdict(spec)
    for k, v in d1.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if d0[k][kk] != vv:
                    lines.append(f"    {k}.{kk} = {vv!r}")
        elif d0[k] != v:
            lines.append(f"    {k} = {v!r}")
    return "\n".join(lines)
