"""Reinforcement learning on nomj's env: the robot-frame wrapper, the shaped reward, and PPO training
(``nomj train-rl``), for the field's learned row :class:`nomj.controllers.ppo.PPO`.

:class:`RobotFrameEnv` is a Gymnasium env over ``nomj/Delivery-v4`` (:class:`nomj.envs.DeliveryEnv`:
MuJoCo, the suite's sensing, crowd, physics and disturbances, nomj's one step loop). Each ``reset``
draws one of :data:`TRAIN_SUITES` (uniformly) and one of its **train-split** seeds (0-3999, never a
selection or test seed); its observation is :class:`nomj.controllers.ppo.RobotFrame`'s, built from the
``TaskInfo`` and ``Observation`` the env hands a controller — exactly what the controller computes at
inference — and its action is the controller's ``(a_v, a_ω)``, held for two control steps.
maze-v1 is not among the suites (the env runs the delivery families); the policy runs there through
the route it observes, untrained on mazes.

**The reward** (per decision of 0.1 s; :class:`Reward`, every weight stated there):

* ``progress`` × the decrease of the geodesic distance to the target (m, :class:`GeodesicField`: the
  shortest way round the known walls, a function of the position alone), so that the progress of an
  episode sums to the distance made good whatever the path — no loop earns anything. (It is the
  undiscounted difference of a potential, as CrowdNav-style progress rewards are, rather than Ng,
  Harada and Russell's ``γΦ(s') − Φ(s)``, whose ``(1 − γ)Φ`` pays a robot standing far away. A first
  version measured the distance along the global route, re-planned every second; a review found
  that it paid driving away from a doorway by up to 15 m, the projection onto the route jumping to
  its far leg, and it was never shipped.)
* ``-time`` per decision;
* ``-discomfort`` × ``(gap0 − gap)/gap0`` when the nearest sensed pedestrian's body is within ``gap0``
  of the robot's (CrowdNav's discomfort term);
* at the end: ``+goal`` on reaching the target, ``-collision`` on a contact, leaving the room, a
  fault or a non-finite state, nothing at the time limit.

The env's own reward (the delivery family's ``-J``) is not used: with its time weight the optimum is
the paper's slow robot, and its barrier is blind beyond the sensed pedestrians.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nomj.train_config import Reward, RLConfig

#: the suites the policy is trained on (their train seeds), drawn uniformly at each reset
TRAIN_SUITES = ("static-v1", "walking-v1", "crowd-v1", "office-v1", "stress-medium-v1")

__all__ = ["TRAIN_SUITES", "RLConfig", "Reward", "RobotFrameEnv", "train"]


class GeodesicField:
    """The shortest distance to the target (m) through the free space of the known map, a fixed
    function of the position: the potential of the progress reward.

    Dijkstra (scipy) over a grid of ``cell``-metre cells on the room's square, 8-connected (a diagonal
    only between two free orthogonal neighbours), from the cell of the target; a cell is blocked when
    its centre lies within ``margin`` of a wall. Blocked cells take the value of their nearest free
    neighbour plus the step, so the field is finite everywhere, and :meth:`__call__` interpolates it
    bilinearly: continuous in the position, so that no motion earns more than the distance it makes
    good (to within the grid's octile metric, at most 8 % longer than the Euclidean).

    Args:
        walls: ``[x_left, x_right, y_bottom, y_top]`` rows, paper units.
        target: the target's position, paper units.
        length: metres per paper unit.
        margin: the walls' growth, m (the robot's radius: a centre closer than this has touched).
        cell: the grid's cell, m.
    """

    def __init__(self, walls, target, length: float, margin: float, cell: float = 0.1):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        n = int(math.ceil(length / cell))
        self.cell, self.n, self.length = cell, n, float(length)
        c = (np.arange(n) + 0.5) * cell
        X, Y = np.meshgrid(c, c, indexing="ij")
        blocked = np.zeros((n, n), bool)
        for w in walls:
            xl, xr, yb, yt = (float(v) * length for v in (w.as_tuple() if hasattr(w, "as_tuple") else w))
            blocked |= (X > xl - margin) & (X < xr + margin) & (Y > yb - margin) & (Y < yt + margin)
        free = ~blocked
        idx = np.arange(n * n).reshape(n, n)
        rows, cols, weights = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = idx[max(0, -di) : n - max(0, di), max(0, -dj) : n - max(0, dj)]
            b = idx[max(0, di) : n + min(0, di) or None, max(0, dj) : n + min(0, dj) or None]
            ok = free.ravel()[a] & free.ravel()[b]
            if di and dj:  # no corner cutting: both orthogonal neighbours free
                ai, aj = np.unravel_index(a, (n, n))
                ok &= free[ai + di, aj] & free[ai, aj + dj]
            rows.append(a[ok])
            cols.append(b[ok])
            weights.append(np.full(int(ok.sum()), cell * math.hypot(di, dj)))
        r, k, w_ = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        graph = coo_matrix((np.concatenate([w_, w_]), (np.concatenate([r, k]), np.concatenate([k, r]))), (n * n,) * 2)
        t = np.asarray(target, dtype=float)[:2] * length
        ti, tj = (np.clip((t / cell).astype(int), 0, n - 1)).tolist()
        if blocked[ti, tj]:  # the target's own cell blocked (a target hugging a wall): its nearest free cell
            fi, fj = np.nonzero(free)
            k0 = int(np.argmin((X[fi, fj] - t[0]) ** 2 + (Y[fi, fj] - t[1]) ** 2))
            ti, tj = int(fi[k0]), int(fj[k0])
        d = dijkstra(graph.tocsr(), indices=ti * n + tj).reshape(n, n)
        d += math.hypot(X[ti, tj] - t[0], Y[ti, tj] - t[1])
        finite = np.isfinite(d)
        top = float(d[finite].max()) if finite.any() else 0.0
        for _ in range(2 * n):  # blocked and unreachable cells: their nearest finite neighbour's value + a step
            if np.isfinite(d).all():
                break
            pad = np.pad(d, 1, constant_values=np.inf)
            near = np.min([pad[1 + di : n + 1 + di, 1 + dj : n + 1 + dj] for di in (-1, 0, 1) for dj in (-1, 0, 1)], 0)
            d = np.where(np.isfinite(d), d, near + cell)
        self.d = np.where(np.isfinite(d), d, top + cell)

    def __call__(self, p_paper) -> float:
        """The field at ``p_paper`` (paper units), m: bilinear between the cells' centres."""
        u = np.clip(np.asarray(p_paper, dtype=float)[:2] * self.length / self.cell - 0.5, 0.0, self.n - 1.0)
        i0, j0 = np.minimum(u.astype(int), self.n - 2)
        fi, fj = u[0] - i0, u[1] - j0
        d = self.d
        return float(
            (1 - fi) * (1 - fj) * d[i0, j0] + fi * (1 - fj) * d[i0 + 1, j0] + (1 - fi) * fj * d[i0, j0 + 1]
            + fi * fj * d[i0 + 1, j0 + 1]
        )  # fmt: skip


class RobotFrameEnv(gym.Env):
    """The robot-frame env of PPO's training (module docstring).

    Args:
        suites: the suites drawn from (their train seeds only).
        max_time: each episode's time limit, s (the board's limits are the suites').
        reward: the shaped reward's weights (default :class:`Reward`'s).
        split: the seeds' split; ``"train"`` in training (another is for evaluating on the same terms).
        stream: mixed into the seed of the suites' and seeds' draws (``train`` passes the run's seed and
            the worker's rank: SB3 seeds worker k of the run of seed s with s + k, so without it the runs
            of seeds 0 and 1 would share a worker's draws).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        suites=TRAIN_SUITES,
        max_time: float = 60.0,
        reward: Reward | None = None,
        split: str = "train",
        stream: tuple[int, ...] = (),
    ):
        from nomj.controllers.ppo import N_FEATURES, RobotFrame
        from nomj.envs import DeliveryEnv
        from nomj.eval.board.suites import SPLITS, get
        from nomj.eval.episode.spec import EpisodeSpec

        if isinstance(suites, str) or not suites:
            raise ValueError(f"suites: give a non-empty list of suite names, got {suites!r}")
        if split not in SPLITS:
            raise ValueError(f"split: must be one of {', '.join(SPLITS)}, got {split!r}")
        self.suites = [get(s) for s in suites]
        self.envs = []
        for suite in self.suites:
            spec = suite.spec(EpisodeSpec(video=False), seed=suite.seeds[split][0])
            self.envs.append(DeliveryEnv(spec=dataclasses.replace(spec, max_time=float(max_time)), reward="none"))
        self.split, self.reward, self.stream = split, reward or Reward(), tuple(int(k) for k in stream)
        self.frame = RobotFrame()
        self.observation_space = spaces.Box(-np.inf, np.inf, (N_FEATURES,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.env = None
        self._draws = np.random.default_rng([*self.stream, 0x5EED])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from nomj.controllers.ppo import DECISION_S

        super().reset(seed=seed)
        if seed is not None:
            self._draws = np.random.default_rng([int(seed), *self.stream, 0x5EED])
        k = int(self._draws.integers(len(self.suites)))
        lo, hi = self.suites[k].seeds[self.split]
        task_seed = int(self._draws.integers(lo, hi))
        self.env, self.suite = self.envs[k], self.suites[k].name
        _, info = self.env.reset(seed=task_seed)
        self.info = info["task_info"]
        self.frame.reset(self.info)
        self.field = GeodesicField(self.info.walls, self.info.target, self.info.units.length, self.info.robot.radius_m)
        self.hold = max(1, round(DECISION_S / self.info.control_dt))
        self._obs = info["observation"]  # a delayed sensor replays its first observation: never None here
        self._x = self.frame.features(self._obs)
        return self._x, {"suite": self.suite, "seed": task_seed}

    def step(self, action):
        from nomj.controllers.ppo import action_to_command

        w = self.reward
        v, omega = action_to_command(action)
        self.frame.commanded(v, omega)
        wheels = self.info.robot.wheel_speeds(v, omega)
        before = self.field(self._obs.state[:2])
        for _ in range(self.hold):
            _, _, terminated, truncated, info = self.env.step(wheels)
            if terminated or truncated:
                break
        r = -w.time
        end = info["termination"]
        if info["observation"] is not None:
            self._obs = info["observation"]
            # progress: the fall of the geodesic distance to the target, a function of the position alone
            # (the sum over an episode is the distance made good, whatever the path)
            r += w.progress * (before - self.field(self._obs.state[:2]))
            self._x = self.frame.features(self._obs)
            gap = self.frame.nearest_gap
            if gap < w.gap0:
                r -= w.discomfort * (w.gap0 - gap) / w.gap0
        elif end == "goal":  # the episode ends without an observation: the target's own distance
            r += w.progress * (before - self.field(self.info.target[:2]))
        if end == "goal":
            r += w.goal
        elif terminated:
            r -= w.collision
        out = {"suite": self.suite, "termination": end}
        if "episode" in info:
            out["success"] = bool(info["episode"]["success"])
        return self._x, float(r), bool(terminated), bool(truncated), out


def _git_commit() -> str | None:
    import subprocess

    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _make_env(rank: int, seed: int, max_time: float):
    def build():
        import torch

        torch.set_num_threads(1)
        env = RobotFrameEnv(max_time=max_time, stream=(seed, rank))
        return env

    return build


def train(config: RLConfig, out: Path, command: str = "") -> dict:
    """Train PPO (:class:`RLConfig`) and write ``out`` (the SB3 ``.zip``), ``out.json`` (config,
    steps, wall time, lineage, the training episodes' success by suite) and checkpoints every
    ``checkpoint_every`` decisions under ``<out stem>.checkpoints/``. Returns the meta."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from nomj.controllers.ppo import file_sha256

    config.validate()
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    n_steps = min(config.n_steps, max(8, math.ceil(config.steps / config.workers)))
    batch = min(config.batch_size, n_steps * config.workers)
    makers = [_make_env(k, config.seed, config.max_time) for k in range(config.workers)]
    venv = SubprocVecEnv(makers, start_method="forkserver") if config.workers > 1 else DummyVecEnv(makers)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch,
        n_epochs=config.n_epochs,
        learning_rate=config.lr,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        clip_range=config.clip_range,
        ent_coef=config.ent_coef,
        policy_kwargs={"net_arch": {"pi": [config.width] * 2, "vf": [config.width] * 2}},
        seed=config.seed,
        device="cpu",
        verbose=0,
    )
    ckpt_dir = out.with_name(out.stem + ".checkpoints")
    stats: dict[str, list[int]] = {}
    recent: list[int] = []

    class Progress(BaseCallback):
        def _on_training_start(self):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=config.steps, unit="step", desc="train-rl", disable=not config.progress)
            self.next_ckpt = config.checkpoint_every or math.inf

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done and "success" in info:
                    stats.setdefault(info["suite"], []).append(int(info["success"]))
                    recent.append(int(info["success"]))
            self.bar.update(self.training_env.num_envs)
            if recent:
                self.bar.set_postfix(success=f"{np.mean(recent[-200:]):.2f}", episodes=len(recent), refresh=False)
            if self.num_timesteps >= self.next_ckpt:
                ckpt_dir.mkdir(parents=True, exist_ok=True)
                self.model.save(ckpt_dir / f"step-{self.num_timesteps}.zip")
                self.next_ckpt += config.checkpoint_every
            return True

        def _on_training_end(self):
            self.bar.close()

    t0 = time.time()
    try:
        model.learn(total_timesteps=config.steps, callback=Progress())
    except (BrokenPipeError, EOFError, ConnectionError) as exc:
        # a worker died (killed, out of memory): keep what was learnt, and fail loudly (the CLI reads a bare
        # BrokenPipeError as a closed stdout and exits 0)
        partial = out.with_name(out.stem + ".partial.zip")
        model.save(partial)
        raise RuntimeError(
            f"workers: an environment process died at decision {model.num_timesteps:,} ({type(exc).__name__}); "
            f"the policy so far is in {partial}"
        ) from None
    finally:
        try:
            venv.close()
        except (BrokenPipeError, EOFError, ConnectionError, OSError):
            pass  # a dead worker's pipe: the error that matters is the one above
    wall = time.time() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    from nomj.controllers import ppo as ppo_module

    meta = {
        "kind": "sb3-ppo",
        "command": command,
        "config": dataclasses.asdict(config),
        "reward": dataclasses.asdict(Reward()),
        "observation": {
            "route_ahead_m": list(ppo_module.ROUTE_AHEAD),
            "rays": ppo_module.N_RAYS,
            "ray_range_m": ppo_module.RAY_RANGE,
            "pedestrians": ppo_module.N_PEDESTRIANS,
            "features": ppo_module.N_FEATURES,
        },
        "action": {
            "v_range_mps": list(ppo_module.V_RANGE),
            "omega_max_rps": ppo_module.OMEGA_MAX,
            "decision_s": ppo_module.DECISION_S,
        },  # fmt: skip
        "suites": list(TRAIN_SUITES),
        "seeds": "train split (0-3999) of each suite",
        "steps": int(model.num_timesteps),
        "wall_time_s": round(wall, 1),
        "episodes": len(recent),
        "train_success_by_suite": {k: round(float(np.mean(v)), 3) for k, v in sorted(stats.items())},
        "train_success_last_500": round(float(np.mean(recent[-500:])), 3) if recent else None,
        "lineage": [],
        "git_commit": _git_commit(),
        "python": sys.version.split()[0],
        "sha256": file_sha256(out),
    }
    Path(str(out) + ".json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta
