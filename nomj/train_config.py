"""The settings of a training run (``nomj train``), apart from :mod:`nomj.training` so that the CLI's
parser (generated from these fields) does not import torch: a command that runs no network (``nomj
--help``, ``families``, a sweep's main process) starts without torch's ~2 s import."""

from __future__ import annotations

from dataclasses import dataclass

from nomj.config import documented
from nomj.fields import Range, check_ranges

#: the batch losses of :class:`TrainConfig` (``loss``)
LOSSES = ("mean", "log")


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
    views_file: str = documented(
        "",
        "navigation families: a file of local problems recorded from a controller's episodes on train seeds "
        "(`nomj record-views`), or several, comma-separated (a second round's views beside the first's), added "
        "to the sampled training set: the instances the controller meets, still trained on the cost J alone "
        "(no solver data); '' = the sampler's instances only",
    )
    views_val: int = documented(
        512,
        "the recorded views held out (each file's last ones) and added to the held-out set that picks the checkpoint",
    )
    mirror: bool = documented(
        False,
        "navigation families: each instance's loss is the smaller of J of the operator's plan and J of its plan "
        "for the instance's mirror image (y -> -y, the problem's one symmetry): the planner's mirror pass "
        "(nomj.controllers.nav.NavOperatorPlanner, which follows the cheaper of the two) trained for, so the "
        "network need only get one of the two right (the min-loss of multiple-choice learning, Guzman-Rivera "
        "et al. 2012); the held-out value is the same min",
    )
    hypotheses_weight: float = documented(
        0.05,
        "multiple-hypothesis operators (NavOperator hypotheses > 1): each instance's loss is J of its cheapest "
        "plan (the one the planner follows, the min-loss of multiple-choice learning) plus this weight x the "
        "mean of log(1 + J) over all its plans (the relaxed winner-takes-all: a plan that never wins still "
        "learns; on the log scale a plan into a wall, J in the thousands, does not rule the shared trunk)",
    )
    closed_loop_replans: int = documented(
        0,
        "navigation families: also train the operator inside its receding-horizon loop on the analytic model "
        "(nomj.training.closed_loop_costs): its plan followed for closed_loop_steps control periods, the "
        "instance re-posed there and planned again, this many times; that loop's cost (the periods' running "
        "cost plus J of the last plan) is added to the loss at closed_loop_weight, so that a plan's first "
        "controls answer for the replans they lead to (a receding-horizon MPC executes only them); the held-out "
        "value that picks the checkpoint includes the loop's term; 0 = off",
    )
    closed_loop_steps: int = documented(1, "control periods each replan of the closed loop is followed (0.1 s each)")
    closed_loop_weight: float = documented(1.0, "weight of the closed loop's batch loss beside the plan's own")
    closed_loop_away: bool = documented(
        False,
        "the closed loop's term on the instances without the target in the window alone (cruising, walkers, "
        "corners): detached, the loop braked early in the final approach, where the operator's plans are least "
        "exact and the envelope gradient is furthest off",
    )
    closed_loop_detach: bool = documented(
        False,
        "the closed loop's replans as if optimal: their controls detached, so the loop's gradient reaches the "
        "first plan through the states alone (the envelope theorem's gradient of the cost-to-go); attached, the "
        "operator also learns to avoid states where its own next plans are poor",
    )
    loss: str = documented(
        "mean",
        "the batch loss: 'mean' = the mean cost J (the paper's), 'log' = the mean of log(1 + J): every task's "
        "relative improvement counts alike, where the mean is ruled by the batch's costliest tasks (the held-out "
        "value the checkpoint is chosen by is the same loss)",
    )

    #: (low, high) of every number; ``None``: unbounded on that side (finite always); a
    #: :class:`~nomj.fields.Range` for an open end
    RANGES = {
        "steps": (1, None),
        "batch_size": (1, None),
        "lr": Range(0.0, None, lo_open=True),
        "decay_steps": (1, None),
        "decay_rate": Range(0.0, None, lo_open=True),
        "n_train": (0, None),
        "n_val": (1, None),
        "seed": (0, None),
        "eval_every": (1, None),
        "grad_clip": (0.0, None),
        "time_budget_s": (0.0, None),
        "threads": (0, None),
        "consistency_weight": (0.0, None),
        "restart_weight": (0.0, None),
        "sharpness_start": (0.0, None),
        "anneal_fraction": Range(0.0, 1.0, lo_open=True),
        "teacher_weight": (0.0, None),
        "teacher_fraction": (0.0, 1.0),
        "views_val": (0, None),
        "hypotheses_weight": (0.0, None),
        "closed_loop_replans": (0, None),
        "closed_loop_steps": (1, None),
        "closed_loop_weight": (0.0, None),
    }

    def validate(self):
        """Every number of its field's type, finite, within its range (:func:`nomj.fields.check_ranges`);
        the message names the field."""
        check_ranges(self)
        views_paths(self.views_file)
        if self.loss not in LOSSES:
            raise ValueError(f"loss: must be one of {', '.join(LOSSES)}, got {self.loss!r}")


def views_paths(views_file: str) -> list[str]:
    """The files of :attr:`TrainConfig.views_file` (comma-separated; '' = none), each named once."""
    if not views_file:
        return []
    paths = [p.strip() for p in views_file.split(",")]
    if any(not p for p in paths):
        raise ValueError(f"views_file: an empty file name in {views_file!r} (comma-separated files)")
    twice = sorted({p for p in paths if paths.count(p) > 1})
    if twice:
        raise ValueError(f"views_file: {', '.join(twice)} named twice (its views would count double)")
    return paths


@dataclass(frozen=True)
class Reward:
    """The shaped reward's weights (module docstring).

    progress: per metre of geodesic distance to the target made good (an episode's route is 5-20 m, so
        its progress is worth 5-20).
    time: per decision (0.1 s): 0.1 per second, so waiting 10 s costs what 1 m of progress earns.
    discomfort, gap0: the CrowdNav discomfort term (gap0 0.25 m; CrowdNav's 0.2 m on centre-to-body
        distances), weighted so that a second at half the gap costs 1.25.
    goal, collision: the end's reward, equal: reaching the target is worth what a contact (or leaving
        the room) costs, each about half a room's progress. CrowdNav's +1 / -0.25 pay little for a
        contact because its episodes have no route to follow; here progress already pays the way
        to the target, and a contact must cost more than the progress a shortcut through a walker wins.
    """

    progress: float = 1.0
    time: float = 0.01
    discomfort: float = 0.25
    gap0: float = 0.25
    goal: float = 5.0
    collision: float = 5.0


@dataclass(frozen=True)
class RLConfig:
    """A PPO run's settings (``nomj train-rl``'s flags are generated from these fields)."""

    steps: int = documented(1_000_000, "environment decisions (0.1 s each) to train for")
    seed: int = documented(0, "seed of the weights, the suites' and seeds' draws, the action noise")
    workers: int = documented(2, "environment processes (1 = in this process)")
    n_steps: int = documented(1024, "PPO rollout length per worker")
    batch_size: int = documented(256, "PPO minibatch")
    n_epochs: int = documented(10, "PPO epochs per rollout")
    lr: float = documented(3e-4, "Adam learning rate")
    gamma: float = documented(0.99, "discount per decision (0.1 s): a horizon of ~10 s")
    gae_lambda: float = documented(0.95, "GAE lambda")
    clip_range: float = documented(0.2, "PPO clip range")
    ent_coef: float = documented(0.0, "entropy bonus")
    width: int = documented(128, "hidden units of each of the two layers of the policy and value networks")
    max_time: float = documented(60.0, "an episode's time limit in training, s")
    checkpoint_every: int = documented(100_000, "decisions between checkpoints (0 = none)")
    progress: bool = documented(True, "show a progress bar")

    RANGES = {
        "steps": (1, None),
        "seed": (0, None),
        "workers": (1, 64),
        "n_steps": (8, None),
        "batch_size": (2, None),
        "n_epochs": (1, None),
        "lr": Range(0.0, None, lo_open=True),
        "gamma": Range(0.0, 1.0, lo_open=True),
        "gae_lambda": (0.0, 1.0),
        "clip_range": Range(0.0, None, lo_open=True),
        "ent_coef": (0.0, None),
        "width": (1, 4096),
        "max_time": Range(0.0, 3600.0, lo_open=True),
        "checkpoint_every": (0, None),
    }

    def validate(self) -> None:
        check_ranges(self)
