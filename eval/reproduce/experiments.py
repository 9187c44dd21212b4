"""``nomj reproduce EXPERIMENT``: an experiment of the paper regenerated, its claims beside nomj's numbers.

Each experiment evaluates shipped checkpoints on held-out seeds against the NLP references,
writes figures (matplotlib, Agg) and ``results.md`` / ``results.json`` under
``runs/reproduce/EXPERIMENT/``, and states every claim of the paper it touches with nomj's figure
and a verdict computed from the measured numbers (:class:`Claim`): *holds*, *does not hold*, or
*holds with nomj's changes* (and why).

Implemented so far: ``unicycle`` (§Unicycle: NO vs NLP on 100 tasks, the five-instance figure,
the cost-gap histogram, timing), ``maze`` (§Maze Navigation on nomj's closed mazes) and
``lqr-scaling`` (§Scaling Laws: one training per DOF and training-set size N, relative MSE
against the corrected closed form, log-log fits) and ``delivery`` (§MPC: the snapshot grid of
the first 15 plans, in MuJoCo); the Gaussian-bump experiments are :mod:`nomj.eval.reproduce.bumps`'.
``nomj reproduce --list`` lists every experiment with its expected run time.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nomj.eval.episode.spec import DEFAULT_FAMILY
from nomj.eval.reproduce import bumps as bumps
from nomj.eval.reproduce.claims import Claim, loglog_fit, scaling_runs, show_training
from nomj.eval.reproduce.claims import plt as pyplot


@dataclass
class Experiment:
    name: str
    summary: str
    run: Callable
    minutes: float  # expected run time at the default size, cold cache, on a 2-core machine (--list prints it)


# ---- unicycle -------------------------------------------------------------------------------
def unicycle_claims(n_better: int, n_tasks: int, speedup: float) -> list[Claim]:
    """The §Unicycle claims, judged from the measured numbers."""
    frac = n_better / n_tasks
    return [
        Claim(
            "NO reaches a lower cost than (zero-start) IPOPT on about 15 of 100 tasks",
            f"NO lower on {n_better} of {n_tasks} ({100 * frac:.0f} %)",
            abs(frac - 0.15) <= 0.10,
            "holds when within 10 points of 15 %"
            + ("; here NO is better more often than the paper saw" if frac > 0.25 else ""),
        ),
        Claim(
            "NO plans orders of magnitude faster than IPOPT",
            f"batch-1 speed-up {speedup:.0f}x",
            speedup >= 10.0,
            "holds at >= 10x",
        ),
    ]


def run_unicycle(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.bench.solve import operator_plans, time_operator
    from nomj.problems import make
    from nomj.solvers import NLPSolver
    from nomj.training import load_checkpoint

    n = n_tasks or 100
    problem, operator, _, _ = load_checkpoint(shipped_checkpoint("unicycle-v1"), family="unicycle-v1")
    tasks = problem.sample_tasks(n, seed=2024)
    no = operator_plans(problem, operator, tasks)
    solver = NLPSolver(make("unicycle-v1"), "ipopt")
    nlp = [solver.solve(t) for t in tasks]
    gap = np.array([p.cost for p in nlp]) - np.array([p.cost for p in no])
    timing = time_operator(problem, operator, tasks[: min(20, n)], repeats=2, batch=min(1000, 10 * n))
    speedup = float(np.median([p.wall_s for p in nlp]) * 1e3 / timing["batch1_end_to_end"]["median_ms"])
    plt = pyplot()
    fig, axs = plt.subplots(1, 5, figsize=(16, 3.4))
    for ax, i in zip(axs, range(min(5, n))):
        t = tasks[i]
        for b in t.bumps:
            ax.add_patch(plt.Circle(b.center, 2 * b.sigma, color="0.8"))
        ax.plot(*no[i].states[:, :2].T, label=f"NO J={no[i].cost:.3g}")
        ax.plot(*nlp[i].states[:, :2].T, "--", label=f"IPOPT J={nlp[i].cost:.3g}")
        ax.plot(*t.target[:2], "k*")
        ax.set_aspect("equal")
        ax.set_xlim(-0.1, 1.1)
        ax.set_ylim(-0.1, 1.1)
        ax.legend(fontsize=7)
    fig.suptitle("unicycle-v1: NO and zero-start IPOPT on five held-out instances (grey: 2σ of each bump)")
    fig.tight_layout()
    f1 = out / "unicycle_instances.png"
    fig.savefig(f1, dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(gap, bins=30)
    ax.axvline(0, color="k")
    ax.set_xlabel("J(IPOPT) - J(NO)  (> 0: NO better)")
    ax.set_ylabel("tasks")
    ax.set_title(f"cost gap on {n} held-out tasks: NO better on {int((gap > 0).sum())}")
    fig.tight_layout()
    f2 = out / "unicycle_gap_histogram.png"
    fig.savefig(f2, dpi=90)
    plt.close(fig)
    claims = unicycle_claims(int((gap > 0).sum()), n, speedup)
    return {
        "figures": [str(f1), str(f2)],
        "claims": claims,
        "numbers": {
            "tasks": n,
            "no_better": int((gap > 0).sum()),
            "gap_mean": float(gap.mean()),
            "gap_median": float(np.median(gap)),
            "no_mean_cost": float(np.mean([p.cost for p in no])),
            "ipopt_mean_cost": float(np.mean([p.cost for p in nlp])),
            "speedup_batch1": speedup,
        },
    }


# ---- maze -----------------------------------------------------------------------------------
def maze_claims(crossing: dict, loss: dict, route_crossing: dict | None = None) -> list[Claim]:
    """§Maze Navigation's claims from the NO crossing rate and median ∫B per maze size (App. C's
    operator, ``maze*-v2``); ``route_crossing``: the crossing rates of nomj's route-conditioned
    operator (``maze*-v3``) per size, judged against the first claim."""
    sizes = sorted(crossing)
    out = [
        Claim(
            "5x5: all NO paths lie in free space",
            f"NO paths crossing a wall at 5x5: {100 * crossing[5]:.0f} %",
            crossing[5] == 0.0,
            "nomj's closed maze5-v2 (the paper's open maze admits paths around it)",
            changed=True,
        )
    ]
    if len(sizes) > 1:
        grows = all(loss[a] < loss[b] for a, b in zip(sizes, sizes[1:]))
        more = all(crossing[a] <= crossing[b] for a, b in zip(sizes, sizes[1:]))
        out.append(
            Claim(
                "the obstacle loss grows with the maze size",
                ", ".join(f"{s}x{s}: {loss[s]:.3g}" for s in sizes) + " (median ∫B dt of NO)",
                grows,
                "closed mazes, nomj's w_B = 1000",
                changed=True,
            )
        )
        out.append(
            Claim(
                "larger mazes: more NO paths cross walls",
                ", ".join(f"{s}x{s}: {100 * crossing[s]:.0f} %" for s in sizes),
                more,
                "closed mazes",
                changed=True,
            )
        )
    if route_crossing:
        out.append(
            Claim(
                "5x5: all NO paths lie in free space (nomj's operator)",
                "NO paths crossing a wall, route-conditioned operator: "
                + ", ".join(f"{s}x{s}: {100 * route_crossing[s]:.0f} %" for s in sorted(route_crossing)),
                route_crossing.get(5, 1.0) == 0.0,
                "maze*-v3: the network bends the maze's fewest-cells route (a breadth-first search), "
                "App. C's walls and time features as its other inputs",
                changed=True,
            )
        )
    return out


def run_maze(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.checkpoint_arrays import CHECKPOINT_DIR
    from nomj.controllers.maze import wall_crossing
    from nomj.eval.bench.solve import operator_plans
    from nomj.eval.sweeps.eval_maze import obstacle_loss
    from nomj.solvers import NLPSolver
    from nomj.training import load_checkpoint

    n = n_tasks or 30
    plt = pyplot()
    crossing, route_crossing, loss, trajs, numbers, boxes = {}, {}, {}, {}, {}, []
    sizes = [s for s in (5, 7, 9) if (CHECKPOINT_DIR / f"maze{s}-v2.pt").is_file()]
    for size in sizes:
        fam = f"maze{size}-v2"
        problem, operator, _, _ = load_checkpoint(CHECKPOINT_DIR / f"{fam}.pt", family=fam)
        tasks = problem.sample_tasks(n, seed=2024)
        solver = NLPSolver(problem, "ipopt")
        ms = [solver.solve_multistart(t, k=3, seed=i) for i, t in enumerate(tasks)]
        ms_loss = [obstacle_loss(problem, t, p.states, p.horizon) for p, t in zip(ms, tasks)]
        plans = {"App. C": operator_plans(problem, operator, tasks)}
        route = CHECKPOINT_DIR / f"maze{size}-v3.pt"
        if route.is_file():  # the same tasks and cost (v3 = v2 + the route input)
            rp, rop, _, _ = load_checkpoint(route, family=f"maze{size}-v3")
            plans["route"] = operator_plans(rp, rop, tasks)
        numbers[fam] = {
            "tasks": n,
            "nlp_crossing_rate": float(
                np.mean([wall_crossing(p.states, t.walls) is not None for p, t in zip(ms, tasks)])
            ),
            "nlp_median_obstacle_loss": float(np.median(ms_loss)),
            "nlp_mean_cost": float(np.mean([p.cost for p in ms])),
        }
        for name, no in plans.items():
            cr = float(np.mean([wall_crossing(p.states, t.walls) is not None for p, t in zip(no, tasks)]))
            lo = [obstacle_loss(problem, t, p.states, p.horizon) for p, t in zip(no, tasks)]
            key = "no" if name == "App. C" else "route_no"
            numbers[fam].update(
                {
                    f"{key}_crossing_rate": cr,
                    f"{key}_median_obstacle_loss": float(np.median(lo)),
                    f"{key}_mean_cost": float(np.mean([p.cost for p in no])),
                }
            )
            (crossing if name == "App. C" else route_crossing)[size] = cr
            if name == "App. C":
                loss[size] = float(np.median(lo))
            boxes.append((f"NO {name}\n{size}x{size}", lo))
        boxes.append((f"NLP\n{size}x{size}", ms_loss))
        trajs[size] = (tasks[:3], plans, ms[:3])
    fig, axs = plt.subplots(len(sizes), 3, figsize=(10, 3.3 * len(sizes)), squeeze=False)
    for r, size in enumerate(sizes):
        tasks, plans, ms = trajs[size]
        for c, t in enumerate(tasks):
            ax = axs[r][c]
            for w in t.walls:
                ax.add_patch(
                    plt.Rectangle((w.x_left, w.y_bottom), w.x_right - w.x_left, w.y_top - w.y_bottom, color="0.3")
                )
            for name, no in plans.items():
                ax.plot(*no[c].states.T, label=f"NO ({name})")
            ax.plot(*ms[c].states.T, "--", label="IPOPT multi-start")
            ax.plot(*t.x0, "go")
            ax.plot(*t.target, "r*")
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.set_aspect("equal")
            ax.set_title(f"{size}x{size}", fontsize=9)
    axs[0][0].legend(fontsize=7)
    fig.tight_layout()
    f1 = out / "maze_trajectories.png"
    fig.savefig(f1, dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(boxes)), 3.8))
    ax.boxplot([np.maximum(v, 1e-7) for _, v in boxes], tick_labels=[k for k, _ in boxes])
    ax.tick_params(axis="x", labelsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("obstacle loss ∫B dt")
    ax.set_title("obstacle loss per maze size (held-out mazes)")
    fig.tight_layout()
    f2 = out / "maze_obstacle_loss.png"
    fig.savefig(f2, dpi=90)
    plt.close(fig)
    claims = maze_claims(crossing, loss, route_crossing)
    return {"figures": [str(f1), str(f2)], "claims": claims, "numbers": numbers}


# ---- scaling laws (LQR, bumps) ---------------------------------------------------------------
def lqr_claims(slopes: dict) -> list[Claim]:
    dofs = sorted(slopes)
    neg = all(slopes[d] < 0 for d in dofs)
    flatter = all(slopes[a] < slopes[b] for a, b in zip(dofs, dofs[1:]))
    fig = ", ".join(f"DOF {d}: {slopes[d]:+.2f}" for d in dofs)
    return [
        Claim(
            "the relative MSE decreases with the training-set size N (a negative log-log slope) for every DOF",
            fig,
            neg,
            "slopes of least-squares log-log fits; CPU-sized runs (6,000 Adam steps each at l_r = 3e-3, "
            "--full: 20,000)",
        ),
        Claim(
            "the decay is less steep as the DOF grows",
            fig,
            flatter,
            "holds when the slope increases (towards 0) with the DOF",
        ),
        Claim(
            "the paper's closed form of the optimal control",
            "nomj's corrected form (ζ = √(q/r), B = λ tanh(ζT)/(2√(qr)), absolute terminal cost)",
            True,
            "the references are computed with the corrected form (nomj.problems.lqr)",
            changed=True,
        ),
    ]


def run_lqr_scaling(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    import torch

    from nomj.problems import make

    n_val = n_tasks or 256

    def closed_form(problem, held):
        u_star = np.stack([problem.closed_form_controls(k) for k in held])
        env = problem.tensors(held, dtype=torch.float64)
        return u_star, problem.cost(env, torch.as_tensor(u_star)).numpy()

    problems = {dof: make(f"lqr{dof}-v1") for dof in (2, 3, 4)}
    results, steps, slopes = scaling_runs(problems, closed_form, n_val, 424242, full, steps)
    plt = pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    for d, rs in results.items():
        n = np.array([r["N"] for r in rs])
        for ax, key in zip(axs, ("relative_mse", "relative_cost_gap")):
            y = np.maximum([r[key] for r in rs], 1e-12)
            ax.loglog(n, y, "o-", label=f"DOF {d}" + (f" (slope {slopes[d]:+.2f})" if key == "relative_mse" else ""))
    axs[0].set_ylabel("relative MSE of u vs the closed form")
    axs[1].set_ylabel("relative cost error (J - J*)/J*")
    for ax in axs:
        ax.set_xlabel("training-set size N")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"LQR scaling laws (held-out {n_val} tasks, {steps} steps per run)")
    fig.tight_layout()
    f1 = out / "lqr_scaling.png"
    fig.savefig(f1, dpi=90)
    plt.close(fig)
    return {
        "figures": [str(f1)],
        "claims": lqr_claims(slopes),
        "numbers": {
            "slopes": {str(d): v for d, v in slopes.items()},
            "runs": {str(d): rs for d, rs in results.items()},
            "steps": steps,
        },
    }


# ---- delivery MPC snapshots ----------------------------------------------------------------
def delivery_claims(clearances: list[float]) -> list[Claim]:
    ok = [c for c in clearances if c is not None]
    return [
        Claim(
            "NO-MPC replans around a pedestrian once it is sensed (Fig. MPC snapshots)",
            "first plan after the detection clears the pedestrian by " + ", ".join(f"{c:+.2f} m" for c in ok)
            if ok
            else "no detection in these instances",
            bool(ok) and all(c > 0 for c in ok),
            f"MuJoCo robot, nomj's room family {DEFAULT_FAMILY} (the paper's analytic model has no room)",
            changed=True,
        )
    ]


def run_delivery(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import MAIN_SEED, EpisodeSpec

    plt = pyplot()
    seeds = (MAIN_SEED, 5003)
    figures, clearances = [], []
    for seed in seeds:
        ep = run(EpisodeSpec(seed=seed, video=False), write=False, progress=False)
        plans = ep.result.plans[:15]
        recs = {round(r["t"], 6): r for r in ep.result.records}
        fig, axs = plt.subplots(3, 5, figsize=(15, 9))
        for ax, p in zip(axs.flat, plans):
            for w in ep.task.walls:
                ax.add_patch(
                    plt.Rectangle((w.x_left, w.y_bottom), w.x_right - w.x_left, w.y_top - w.y_bottom, color="0.4")
                )
            rec = recs.get(round(p["t"], 6), {})
            seen = set(rec.get("detections", {}).get("visible", []))
            for j, b in enumerate(ep.task.bumps):
                ax.add_patch(plt.Circle(b.center, b.disc_radius, color="tab:red" if j in seen else "0.75"))
            st = np.asarray(p["states"])
            ax.plot(*st[:, :2].T, color="tab:blue")
            ax.plot(*np.asarray(rec.get("state", st[0]))[:2], "ko", ms=4)
            ax.plot(*ep.task.target[:2], "g*")
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1)
            ax.set_aspect("equal")
            ax.set_title(f"t = {p['t']:.1f} s", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        for ax in list(axs.flat)[len(plans) :]:
            ax.axis("off")
        fig.suptitle(f"{DEFAULT_FAMILY} seed {seed}: the first {len(plans)} NO-MPC plans (red: pedestrian seen)")
        fig.tight_layout()
        f = out / f"delivery_snapshots_s{seed}.png"
        fig.savefig(f, dpi=80)
        plt.close(fig)
        figures.append(str(f))
        from nomj.eval.episode.runner import encounter_lines

        line = [x for x in encounter_lines(ep) if "the new plan" in x]
        if line:
            clearances.append(float(line[0].split("the new plan")[1].split("m")[0]))
    return {
        "figures": figures,
        "claims": delivery_claims(clearances),
        "numbers": {"seeds": list(seeds), "clearance_after_m": clearances},
    }


#: experiments that evaluate the shipped checkpoints and train nothing (``--steps`` does not apply)
USES_SHIPPED = ("unicycle", "maze", "delivery")

EXPERIMENTS = {
    e.name: e
    for e in (
        Experiment(
            "unicycle",
            "§Unicycle: NO vs zero-start IPOPT on 100 tasks, five instances, the gap histogram",
            run_unicycle,
            0.1,
        ),
        Experiment(
            "maze",
            "§Maze Navigation on nomj's closed mazes (5x5, 7x7, 9x9): paths, crossings, obstacle loss",
            run_maze,
            2.0,
        ),
        Experiment(
            "lqr-scaling",
            "§Scaling Laws: LQR DOF 2/3/4, relative MSE vs the training-set size N, log-log fits",
            run_lqr_scaling,
            3.2,
        ),
        Experiment(
            "bumps-2d-nb1",
            "§2D Stationary, N_b = 1: bump height, initial state, w_t in {0.5, ..., 2.5}",
            bumps.run_bumps_nb1,
            3.2,
        ),
        Experiment(
            "bumps-2d",
            "§2D Stationary, N_b = 2, 3 instances and the overlapping -> separated two-bump sweep",
            bumps.run_bumps_2d,
            1.5,
        ),
        Experiment(
            "bumps-scaling",
            "relative MSE vs N for N_b = 1, 2, 3 against per-instance multi-start IPOPT",
            bumps.run_bumps_scaling,
            5.6,
        ),
        Experiment(
            "bumps-moving",
            "§2D/3D Moving: N_b = 2, 3 against the instantaneous frozen-bump predictions",
            bumps.run_bumps_moving,
            3.5,
        ),
        Experiment("bumps-3d", "§3D: stationary N_b = 2, 3 with XY / YZ / XZ projections", bumps.run_bumps_3d, 1.6),
        Experiment(
            "delivery", "§MPC: the first 15 NO-MPC plans of two MuJoCo episodes (snapshot grid)", run_delivery, 0.1
        ),
    )
}


def reproduce(
    name: str,
    out_dir=None,
    full: bool = False,
    n_tasks: int | None = None,
    steps: int | None = None,
    progress: bool = True,
) -> dict:
    """Run one experiment; ``n_tasks`` (held-out instances) and ``steps`` (optimizer steps per
    training) shrink it below its default size, for tests and quick looks."""
    if name not in EXPERIMENTS:
        raise ValueError(f"experiment: unknown {name!r}; valid: {', '.join(EXPERIMENTS)}")
    for field, v in (("n_tasks", n_tasks), ("steps", steps)):
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise ValueError(f"{field}: must be a positive integer, got {v!r}")
    exp = EXPERIMENTS[name]
    if steps is not None and name in USES_SHIPPED:
        raise ValueError(f"steps: the {name} experiment trains nothing (it uses the shipped operators); drop --steps")
    out = Path(out_dir or Path("runs") / "reproduce" / name)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with show_training(progress):
        res = exp.run(out, full=full, n_tasks=n_tasks, steps=steps)
    res["wall_s"] = time.perf_counter() - t0
    lines = [
        f"# nomj reproduce {name}",
        "",
        exp.summary,
        "",
        "| the paper's claim | nomj's figure | verdict | note |",
        "|---|---|---|---|",
    ]
    cell = lambda text: str(text).replace("|", "\\|")  # a norm's bars must not split the cell
    lines += [f"| {cell(c.claim)} | {cell(c.figure)} | {c.verdict} | {cell(c.note)} |" for c in res["claims"]]
    lines += [
        "",
        *[f"![{Path(f).stem}]({Path(f).name})" for f in res["figures"]],
        "",
        f"wall time {res['wall_s']:.0f} s",
    ]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    from nomj.jsonio import write_json

    write_json(
        out / "results.json",
        {**res, "claims": [{**dataclasses.asdict(c), "verdict": c.verdict} for c in res["claims"]]},
    )
    res["out"] = out
    return res


def listing() -> str:
    return "\n".join(f"{e.name:14s} {e.summary} (~{e.minutes:g} min on 2 cores)" for e in EXPERIMENTS.values())


__all__ = ["Claim", "EXPERIMENTS", "reproduce", "listing", "loglog_fit", "bumps_claims"]

bumps_claims = bumps.bumps_claims
