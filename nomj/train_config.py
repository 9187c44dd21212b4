"""The settings of a training run (``nomj train``), apart from :mod:`nomj.training` so that the CLI's
parser (generated from these fields) does not import torch: a command that runs no network (``nomj
--help``, ``families``, a sweep's main process) starts without torch's ~2 s import."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from nomj.config import documented


@dataclass(frozen=True)
class TrainConfig:
    """Training run settings (the CLI of ``nomj train`` is generated from these fields)."""

    steps: int = documented(4000, "optimizer steps")
    batch_size: int = documented(32, "tasks per batch B_s (paper: 32)")
    lr: float = documented(1e-4, "Adam learning rate l_r (paper: 1e-4)")
    decay_steps: int = documented(400, "steps between learning-rate decays D_s (paper: 400)")
    decay_rate: float = documented(0.9, "learning-rate decay factor D_r (paper: 0.9)")
    n_train: int = documented(2000, "size n of the fixed training set (paper: 2000); 0 = fresh tasks every batch")
    n_val: int = documented(256, "held-out tasks for the progress bar and the best-checkpoint choice")
    seed: int = documented(0, "seed of the training set, batch order and weights")
    eval_every: int = documented(200, "steps between held-out evaluations")
    grad_clip: float = documented(10.0, "clip the gradient norm (0 = off)")
    time_budget_s: float = documented(0.0, "stop after this many seconds (0 = no limit)")
    threads: int = documented(0, "torch threads (0 = torch's default)")
    consistency_weight: float = documented(
        0.0,
        "free-time problems: weight of the time-to-go consistency loss "
        "(restarted from x_k of its own plan, T' should be T(1 - k/N) and u'(0) = u_k)",
    )
    restart_weight: float = documented(
        0.0,
        "free-time problems: weight of the cost J of the plans restarted from "
        "states x_k on the operator's own plans (on-policy initial states)",
    )
    sharpness_start: float = documented(
        0.0,
        "wall problems: start training at this sigmoid sharpness lambda and "
        "anneal geometrically to the family's value (0 = off); see anneal_fraction",
    )
    anneal_fraction: float = documented(0.5, "fraction of the steps over which the sharpness is annealed")
    teacher: str = documented(
        "",
        "solver-labelled dataset (`nomj dataset`) to regress toward early in training; "
        "'' = the paper's cost-only training",
    )
    teacher_weight: float = documented(100.0, "initial weight of the teacher regression term (fades linearly to 0)")
    teacher_fraction: float = documented(
        0.3, "fraction of the steps after which the teacher term is 0 and the loss is the paper's cost J alone"
    )
    progress: bool = documented(True, "show a progress bar")

    def validate(self):
        for name in ("steps", "batch_size", "decay_steps", "eval_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: must be a positive integer, got {v!r}")
        for name in ("lr", "decay_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{name}: must be > 0, got {v!r}")
        for f in dataclasses.fields(self):  # every number finite, of its field's type
            v, d = getattr(self, f.name), f.default
            if isinstance(d, bool) or not isinstance(d, (int, float)):
                continue
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or (isinstance(d, int) and not isinstance(v, int))
            ):
                raise ValueError(f"{f.name}: must be {'an integer' if isinstance(d, int) else 'a number'}, got {v!r}")
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{f.name}: must be finite, got {v!r}")
        for name in (
            "grad_clip",
            "time_budget_s",
            "threads",
            "consistency_weight",
            "restart_weight",
            "sharpness_start",
            "seed",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0 (0 = off), got {getattr(self, name)!r}")
        if not 0 < self.anneal_fraction <= 1:
            raise ValueError(f"anneal_fraction: must lie in (0, 1], got {self.anneal_fraction!r}")
        if self.teacher_weight < 0 or not 0 <= self.teacher_fraction <= 1:
            raise ValueError(
                f"teacher_weight/teacher_fraction: need >= 0 and in [0, 1], got "
                f"{self.teacher_weight!r}, {self.teacher_fraction!r}"
            )
        if self.n_train < 0 or self.n_val < 1:
            raise ValueError(f"n_train/n_val: need n_train >= 0 and n_val >= 1, got {self.n_train}, {self.n_val}")
