"""The Gaussian-bump experiments of the paper (§Gaussian Bump Barrier, §Scaling Laws).

* ``bumps-2d-nb1`` — the N_b = 1 parameter studies: bump height, initial state, terminal weight;
* ``bumps-2d`` — N_b = 2, 3 instances and the overlapping → separated two-bump sweep;
* ``bumps-scaling`` — relative MSE vs the training-set size N for N_b = 1, 2, 3, with fits;
* ``bumps-moving`` — moving bumps in 2D and 3D against the frozen-bump predictions;
* ``bumps-3d`` — stationary 3D bumps with XY / YZ / XZ projections.

The paper's figures are qualitative ("the trajectory varies in the expected way"); each claim
here is made measurable (a rank correlation, the side a path passes a bump on, a cost gap
against per-instance multi-start IPOPT) and judged from the numbers.

Training sizes. The default is CPU-sized: the paper's training-set sizes n (500 for N_b = 1,
1600 otherwise) but 10,000 Adam steps at batch 64 with l_r = 3e-3 decayed ×0.8 ten times
(~40 s a run on 2 cores). The paper's own schedule (l_r = 1e-4, batch 32, 4000 epochs) is
``--full``; at its learning rate the CPU-sized budget leaves the operator far from converged
(median cost gap 90 % after 2,000 steps against 3 % at l_r = 3e-3, measured on 32 held-out
N_b = 1 tasks), which is why the default departs from it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nomj.eval.reproduce.claims import (
    Claim,
    loglog_fit,
    nlp_references,
    relative_gaps,
    save,
    scaling_runs,
    trained_operator,
)
from nomj.eval.reproduce.claims import plt as pyplot

#: the paper's training-set sizes (§2D Stationary: n = 500 for N_b = 1; Table hyper: 1600)
N_PAPER, N_PAPER_NB1 = 1600, 500
#: a near-optimal plan: within this relative cost of the multi-start IPOPT reference
NEAR_OPTIMAL = 0.05


def recipe(full: bool, n: int, steps: int | None = None) -> dict:
    """Training settings of an experiment's operators (see the module docstring)."""
    if full:
        per_epoch = -(-n // 32)
        return dict(n=n, steps=steps or 4000 * per_epoch, batch_size=32, lr=1e-4, decay_every=500, decay_rate=0.95)
    return dict(n=n, steps=steps or 10_000, batch_size=64, lr=3e-3, decay_rate=0.8)


def operator_for(problem, full: bool, n: int, steps: int | None):
    return trained_operator(problem, **recipe(full, n, steps))


def plans_of(problem, operator, tasks):
    from nomj.eval.bench.solve import operator_plans

    return operator_plans(problem, operator, tasks)


def draw_bumps(ax, bumps, t: float = 0.0, dims=(0, 1)):
    """Each bump as a disc of 1.5 σ at its centre at time ``t``, darker for a higher bump."""
    import matplotlib.patches as mp

    for b in bumps:
        c = b.center_at(t)
        ax.add_patch(
            mp.Circle(c[list(dims)], b.disc_radius, color=str(0.85 - 0.5 * min(b.height, 1.0)), alpha=0.8, lw=0)
        )


def _frame(ax, dims=(0, 1), labels="xyz"):
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(-0.05, 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel(labels[dims[0]], fontsize=7)
    ax.set_ylabel(labels[dims[1]], fontsize=7)
    ax.tick_params(labelsize=6)


def nearest_approach(states, center) -> tuple[float, int]:
    """Distance of a path's closest point to ``center`` and the side it passes on (±1: the
    sign of the cross product of the start→origin direction with centre→closest point)."""
    xy, c = np.asarray(states)[:, :2], np.asarray(center)[:2]
    d = np.linalg.norm(xy - c, axis=1)
    i = int(np.argmin(d))
    direction = -xy[0]
    r = xy[i] - c
    return float(d[i]), int(np.sign(direction[0] * r[1] - direction[1] * r[0]) or 1)


def rank_correlation(a, b) -> float:
    """Spearman's ρ (ties broken by order)."""
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1]) if len(a) > 1 and np.std(ra) > 0 and np.std(rb) > 0 else 0.0


def crosses_segment(states, p, q) -> bool:
    """Whether the planar polyline ``states[:, :2]`` crosses the segment ``p``–``q``."""
    xy = np.asarray(states)[:, :2]
    p, q = np.asarray(p, float)[:2], np.asarray(q, float)[:2]

    def orient(a, b, c):
        return np.sign(
            (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
        )

    a, b = xy[:-1], xy[1:]
    return bool(np.any((orient(a, b, p) != orient(a, b, q)) & (orient(p, q, a) != orient(p, q, b))))


def gap_summary(gaps) -> dict:
    g = np.asarray(gaps)
    return {
        "median": float(np.median(g)),
        "mean": float(np.mean(g)),
        "near_optimal": float(np.mean(g <= NEAR_OPTIMAL)),
        "tasks": int(len(g)),
    }


def gap_claim(name: str, summaries: dict) -> Claim:
    fig = "; ".join(
        f"{k}: median {100 * s['median']:.1f} %, {100 * s['near_optimal']:.0f} % within {100 * NEAR_OPTIMAL:.0f} %"
        for k, s in summaries.items()
    )
    return Claim(
        f"{name}: the operator's plans are near-optimal on unseen instances",
        fig,
        all(s["median"] <= NEAR_OPTIMAL for s in summaries.values()),
        f"relative cost gap to per-instance multi-start IPOPT; holds when the median is within "
        f"{100 * NEAR_OPTIMAL:.0f} % for every setting (the paper shows trajectories, not gaps)",
    )


# ---- N_b = 1 parameter studies ------------------------------------------------------------------
NB1_BUMP = dict(center=(0.5, 0.45), sigma=0.075)
NB1_X0 = (0.95, 0.95)
NB1_WT = (0.5, 1.0, 1.5, 2.0, 2.5)
NB1_STARTS = ((0.55, 0.95), (0.7, 0.95), (0.85, 0.95), (0.95, 0.95), (0.95, 0.85), (0.95, 0.7), (0.95, 0.55))


def nb1_claims(heights, clearance_no, clearance_nlp, side_match: float, wts, end_no, gaps: dict) -> list[Claim]:
    rho = rank_correlation(heights, clearance_no)
    dev = float(np.max(np.abs(np.asarray(clearance_no) - np.asarray(clearance_nlp))))
    end = np.asarray(end_no)
    return [
        Claim(
            "a higher bump pushes the trajectory further from it (Fig. 1b-decay, left)",
            f"Spearman ρ(h, closest approach) = {rho:+.2f}; NO vs IPOPT closest approach differ by at most {dev:.3f}",
            rho >= 0.8 and dev <= 0.05,
            "holds when ρ >= 0.8 and NO follows IPOPT within 0.05",
        ),
        Claim(
            "the trajectory adapts to the initial state (middle)",
            f"NO passes the bump on IPOPT's side from {100 * side_match:.0f} % of the starts",
            side_match >= 0.8,
            "holds at >= 80 % of the seven starts",
        ),
        Claim(
            "a larger terminal weight w_t brings x(T) closer to the target (right)",
            "|x(T)| = " + ", ".join(f"{e:.3f}" for e in end) + f" for w_t = {', '.join(f'{w:g}' for w in wts)}",
            bool(np.all(np.diff(end) < 0)),
            "holds when |x(T)| decreases strictly with w_t",
        ),
        gap_claim("N_b = 1", gaps),
    ]


def run_bumps_nb1(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.problems import make
    from nomj.problems.tasks import Bump, BumpsTask

    plt = pyplot()
    n_val = n_tasks or 64
    ops, probs, gaps = {}, {}, {}
    for w in NB1_WT:
        probs[w] = make("bumps2d-v1", n_bumps=1, w_t=w)
        ops[w] = operator_for(probs[w], full, N_PAPER_NB1, steps)
        held = probs[w].sample_tasks(n_val, seed=515151)
        gaps[f"w_t = {w:g}"] = gap_summary(
            relative_gaps(plans_of(probs[w], ops[w], held), nlp_references(probs[w], held))
        )
    p1, op1 = probs[1.0], ops[1.0]
    heights = np.round(np.arange(1, 11) / 10, 2)
    h_tasks = [BumpsTask(NB1_X0, (Bump(height=float(h), **NB1_BUMP),)) for h in heights]
    s_tasks = [BumpsTask(x0, (Bump(height=1.0, **NB1_BUMP),)) for x0 in NB1_STARTS]
    w_task = BumpsTask(NB1_X0, (Bump(height=0.5, **NB1_BUMP),))
    h_no, h_ref = plans_of(p1, op1, h_tasks), nlp_references(p1, h_tasks)
    s_no, s_ref = plans_of(p1, op1, s_tasks), nlp_references(p1, s_tasks)
    w_no = [plans_of(probs[w], ops[w], [w_task])[0] for w in NB1_WT]
    w_ref = [nlp_references(probs[w], [w_task])[0] for w in NB1_WT]
    c = NB1_BUMP["center"]
    clear_no = [nearest_approach(p.states, c)[0] for p in h_no]
    clear_ref = [nearest_approach(p.states, c)[0] for p in h_ref]
    sides = [nearest_approach(a.states, c)[1] == nearest_approach(b.states, c)[1] for a, b in zip(s_no, s_ref)]
    end_no = [float(np.linalg.norm(p.states[-1])) for p in w_no]
    end_ref = [float(np.linalg.norm(p.states[-1])) for p in w_ref]

    fig, axs = plt.subplots(1, 3, figsize=(14, 4.6))
    cmap = plt.get_cmap("viridis")
    draw_bumps(axs[0], h_tasks[-1].bumps)
    for i, (h, a, b) in enumerate(zip(heights, h_no, h_ref)):
        axs[0].plot(*a.states[:, :2].T, color=cmap(i / 9), lw=1.4, label=f"h = {h:g}" if i % 3 == 0 else None)
        axs[0].plot(*b.states[:, :2].T, ":", color=cmap(i / 9), lw=0.8)
    axs[0].set_title("varying bump height h (w_t = 1)", fontsize=9)
    draw_bumps(axs[1], s_tasks[0].bumps)
    for i, (a, b) in enumerate(zip(s_no, s_ref)):
        axs[1].plot(*a.states[:, :2].T, color=cmap(i / 6), lw=1.4)
        axs[1].plot(*b.states[:, :2].T, ":", color=cmap(i / 6), lw=0.8)
        axs[1].plot(*a.states[0, :2], "bx")
    axs[1].set_title("varying initial state (h = 1, w_t = 1)", fontsize=9)
    draw_bumps(axs[2], w_task.bumps)
    for i, (w, a, b) in enumerate(zip(NB1_WT, w_no, w_ref)):
        axs[2].plot(*a.states[:, :2].T, color=cmap(i / 4), lw=1.4, label=f"w_t = {w:g}")
        axs[2].plot(*b.states[:, :2].T, ":", color=cmap(i / 4), lw=0.8)
    axs[2].set_title("varying terminal weight (a model per w_t, h = 0.5)", fontsize=9)
    for ax in axs:
        _frame(ax)
        ax.plot(0, 0, "s", color="purple")
    for ax in axs[::2]:
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("bumps2d N_b = 1: NO (solid) and multi-start IPOPT (dotted); disc = 1.5 σ", fontsize=10)
    fig.tight_layout()
    f1 = save(fig, out / "bumps_nb1_studies.png")
    return {
        "figures": [f1],
        "claims": nb1_claims(heights, clear_no, clear_ref, float(np.mean(sides)), NB1_WT, end_no, gaps),
        "numbers": {
            "heights": heights.tolist(),
            "closest_approach_no": clear_no,
            "closest_approach_ipopt": clear_ref,
            "start_side_match": sides,
            "w_t": list(NB1_WT),
            "end_distance_no": end_no,
            "end_distance_ipopt": end_ref,
            "held_out_gaps": gaps,
            "training": recipe(full, N_PAPER_NB1, steps),
        },
    }


# ---- N_b = 2, 3 and the two-bump sweep ----------------------------------------------------------
SWEEP_X0 = (0.95, 0.9)
SWEEP_SIGMA = 0.05
#: up to 0.4 apart: every centre stays inside the training box U([0.3, 0.6]^2)
SWEEP_SEPARATIONS = tuple(np.round(np.linspace(0.0, 0.4, 11), 3))
SWEEP_MIDDLE = 0.45


def sweep_centers(s: float):
    """Two centres ``s`` apart about (0.45, 0.45), across the start→origin diagonal."""
    d = np.array([1.0, -1.0]) / np.sqrt(2.0) * s / 2
    return tuple(SWEEP_MIDDLE + d), tuple(SWEEP_MIDDLE - d)


def bumps2d_claims(between_no, between_ref, gaps: dict) -> list[Claim]:
    agree = float(np.mean(np.asarray(between_no) == np.asarray(between_ref)))
    return [
        Claim(
            "overlapping bumps are avoided together; once separated the path goes between them",
            f"NO passes between at separation 0: {between_no[0]}, at the widest: {between_no[-1]}; "
            f"first between at s = {SWEEP_SEPARATIONS[between_no.index(True)] if True in between_no else '-'}",
            (not between_no[0]) and between_no[-1],
            "two unit-height bumps, σ = 0.05, moved apart across the path (centres inside the training box)",
        ),
        Claim(
            "the model identifies the shortest, lowest-energy passage",
            f"NO makes IPOPT's choice (around / between) at {100 * agree:.0f} % of the {len(between_no)} separations",
            agree >= 0.8,
            "holds at >= 80 %",
        ),
        gap_claim("N_b = 2, 3", gaps),
    ]


def run_bumps_2d(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.problems import make
    from nomj.problems.tasks import Bump, BumpsTask

    plt = pyplot()
    n_val = n_tasks or 64
    figures, gaps, ops = [], {}, {}
    for k in (2, 3):
        problem = make("bumps2d-v1", n_bumps=k)
        ops[k] = operator_for(problem, full, N_PAPER, steps)
        held = problem.sample_tasks(n_val, seed=525252 + k)
        no, ref = plans_of(problem, ops[k], held), nlp_references(problem, held)
        gaps[f"N_b = {k}"] = gap_summary(relative_gaps(no, ref))
        fig, axs = plt.subplots(2, 5, figsize=(14, 6))
        for ax, t, a, b in zip(axs.flat, held, no, ref):
            draw_bumps(ax, t.bumps)
            ax.plot(*a.states[:, :2].T, "r", lw=1.4, label=f"NO {a.cost:.3g}")
            ax.plot(*b.states[:, :2].T, "g:", lw=1.0, label=f"IPOPT {b.cost:.3g}")
            ax.plot(*a.states[0, :2], "bx")
            ax.plot(*a.states[-1, :2], "s", color="purple", ms=4)
            _frame(ax)
            ax.legend(fontsize=6, loc="lower right")
        fig.suptitle(
            f"bumps2d N_b = {k}: ten held-out instances, NO (red) and multi-start IPOPT (green), T = 3", fontsize=10
        )
        fig.tight_layout()
        figures.append(save(fig, out / f"bumps2d_nb{k}_instances.png"))
    p2 = make("bumps2d-v1", n_bumps=2)
    tasks = [BumpsTask(SWEEP_X0, tuple(Bump(c, SWEEP_SIGMA, 1.0) for c in sweep_centers(s))) for s in SWEEP_SEPARATIONS]
    no, ref = plans_of(p2, ops[2], tasks), nlp_references(p2, tasks)
    between_no = [crosses_segment(p.states, *sweep_centers(s)) for p, s in zip(no, SWEEP_SEPARATIONS)]
    between_ref = [crosses_segment(p.states, *sweep_centers(s)) for p, s in zip(ref, SWEEP_SEPARATIONS)]
    fig, axs = plt.subplots(1, len(tasks), figsize=(2.0 * len(tasks), 2.6))
    for ax, t, a, b, s in zip(axs, tasks, no, ref, SWEEP_SEPARATIONS):
        draw_bumps(ax, t.bumps)
        ax.plot(*a.states[:, :2].T, "r", lw=1.4)
        ax.plot(*b.states[:, :2].T, "g:", lw=1.0)
        ax.plot(*a.states[0, :2], "bx")
        _frame(ax)
        ax.set_title(f"s = {s:g}", fontsize=8)
    fig.suptitle("two unit-height bumps moved apart across the path: NO (red), multi-start IPOPT (green)", fontsize=9)
    fig.tight_layout()
    figures.append(save(fig, out / "bumps2d_separation_sweep.png"))
    return {
        "figures": figures,
        "claims": bumps2d_claims(between_no, between_ref, gaps),
        "numbers": {
            "held_out_gaps": gaps,
            "separations": list(SWEEP_SEPARATIONS),
            "between_no": between_no,
            "between_ipopt": between_ref,
            "sweep_cost_no": [p.cost for p in no],
            "sweep_cost_ipopt": [p.cost for p in ref],
            "training": recipe(full, N_PAPER, steps),
        },
    }


# ---- bump scaling laws -----------------------------------------------------------------------
def bumps_claims(slopes: dict, gap_slopes: dict | None = None) -> list[Claim]:
    ks = sorted(slopes)
    fig = ", ".join(f"N_b = {k}: {slopes[k]:+.2f}" for k in ks)
    extra = []
    if gap_slopes:
        extra = [
            Claim(
                "(nomj) NO's cost approaches the NLP's as N grows",
                ", ".join(f"N_b = {k}: {gap_slopes[k]:+.2f}" for k in ks) + " (log-log slope of the cost gap)",
                all(gap_slopes[k] < 0 for k in ks),
                "the control MSE against one NLP optimum is a poor yardstick where several paths around the "
                "bumps are near-optimal; the cost gap is not",
                changed=True,
            )
        ]
    return extra + [
        Claim(
            "the relative MSE decreases with N (a negative log-log slope) for every number of bumps",
            fig,
            all(slopes[k] < 0 for k in ks),
            "against per-instance multi-start IPOPT references; CPU-sized runs",
        ),
        Claim(
            "the decay is less steep with more bumps", fig, all(slopes[a] < slopes[b] for a, b in zip(ks, ks[1:])), ""
        ),
    ]


def run_bumps_scaling(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.problems import make

    n_val = n_tasks or 128

    def multistart(problem, held):
        refs = nlp_references(problem, held)
        return np.stack([p.controls for p in refs]), np.array([p.cost for p in refs])

    problems = {k: make("bumps2d-v1", n_bumps=k) for k in (1, 2, 3)}
    results, steps, slopes = scaling_runs(problems, multistart, n_val, 434343, full, steps)
    plt = pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    for k, rs in results.items():
        axs[0].loglog(
            [r["N"] for r in rs], [r["relative_mse"] for r in rs], "o-", label=f"N_b = {k} (slope {slopes[k]:+.2f})"
        )
        axs[1].semilogx([r["N"] for r in rs], [r["relative_cost_gap"] for r in rs], "o-", label=f"N_b = {k}")
    axs[0].set_ylabel("relative MSE of u vs multi-start IPOPT")
    axs[1].set_ylabel("relative cost gap (J_NO - J_NLP)/J_NLP")
    for ax in axs:
        ax.set_xlabel("training-set size N")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"bumps2d scaling ({n_val} held-out tasks, {steps} steps per run)", fontsize=10)
    fig.tight_layout()
    f1 = out / "bumps_scaling.png"
    fig.savefig(f1, dpi=90)
    plt.close(fig)
    gap_slopes = {
        k: loglog_fit([r["N"] for r in rs], [max(r["relative_cost_gap"], 1e-9) for r in rs])[0]
        for k, rs in results.items()
    }
    return {
        "figures": [str(f1)],
        "claims": bumps_claims(slopes, gap_slopes),
        "numbers": {
            "slopes": {str(k): v for k, v in slopes.items()},
            "runs": {str(k): rs for k, rs in results.items()},
            "steps": steps,
        },
    }


# ---- 3-D drawing ---------------------------------------------------------------------------------
PROJECTIONS = (("XY", (0, 1)), ("YZ", (1, 2)), ("XZ", (0, 2)))


def draw_spheres(ax, bumps, t: float = 0.0):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
    for b in bumps:
        c = b.center_at(t)
        r = b.disc_radius
        ax.plot_surface(
            c[0] + r * np.cos(u) * np.sin(v),
            c[1] + r * np.sin(u) * np.sin(v),
            c[2] + r * np.cos(v),
            color=str(0.85 - 0.5 * min(b.height, 1.0)),
            alpha=0.35,
            linewidth=0,
        )


def frame3d(ax, elev=25, azim=45):
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_zlim(0, 1)
    ax.view_init(elev=elev, azim=azim)
    ax.tick_params(labelsize=5)


# ---- moving bumps against frozen-bump predictions ----------------------------------------------
SNAPSHOTS = (0.4, 0.9, 1.4, 1.9, 2.4)
MOVING = ((2, 2), (2, 3), (3, 2), (3, 3))


def frozen_predictions(problem, task, plan, times=SNAPSHOTS) -> list[dict]:
    """The paper's *instantaneous frozen-bump predictions* along an operator plan.

    At each ``t`` the bumps are frozen where they are at ``t`` and the stationary problem over
    ``[t, T]`` is solved (multi-start IPOPT) from the plan's state at ``t``. Each entry also
    carries the cost, in the true moving field, of following the plan to ``t`` and the frozen
    prediction after it.
    """
    import torch

    from nomj.problems import make
    from nomj.problems.tasks import Bump, BumpsTask

    c = problem.config
    dt = c.horizon / c.n_steps
    env = {k: v.double() for k, v in problem.tensors([task]).items()}
    out = []
    for t in times:
        k = int(round(t / dt))
        frozen = make(
            f"bumps{c.dim}d-v1",
            n_bumps=c.n_bumps,
            horizon=c.horizon - k * dt,
            n_steps=c.n_steps - k,
            start="box",
            w_t=c.w_t,
            bump_normalization=c.bump_normalization,
        )
        bumps = tuple(Bump(tuple(b.center_at(k * dt)), b.sigma, b.height) for b in task.bumps)
        ref = nlp_references(frozen, [BumpsTask(tuple(plan.states[k]), bumps)])[0]
        u = torch.as_tensor(np.concatenate([plan.controls[:k], ref.controls]))[None]
        out.append(
            {
                "t": k * dt,
                "k": k,
                "states": ref.states,
                "cost_composite": float(problem.cost(env, u)[0]),
                "end_distance": float(np.linalg.norm(ref.states[-1] - plan.states[-1])),
            }
        )
    return out


def moving_claims(excess: dict, end: dict, gaps: dict) -> list[Claim]:
    first = {k: v[0] for k, v in excess.items()}
    return [
        Claim(
            "early frozen-bump predictions (t = 0.4) are globally suboptimal; the operator, given the bumps' "
            "motion, anticipates",
            "; ".join(
                f"{k}: following the t = 0.4 frozen prediction costs {100 * v:+.1f} % (median) against NO"
                for k, v in first.items()
            ),
            all(v > 0 for v in first.values()),
            "composite cost (NO's plan to t, then the frozen prediction) in the true moving field",
        ),
        Claim(
            "later frozen predictions end where the operator's plan ends",
            "; ".join(
                f"{k}: median |x_frozen(T) - x_NO(T)| {v[0]:.3f} at t = 0.4 → {v[-1]:.3f} at t = 2.4"
                for k, v in end.items()
            ),
            all(v[-1] < v[0] for v in end.values()),
            "",
        ),
        gap_claim("moving bumps", gaps),
    ]


def run_bumps_moving(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.problems import make

    plt = pyplot()
    n_val = n_tasks or 32
    figures, gaps, excess, end, numbers = [], {}, {}, {}, {}
    for dim, k in MOVING:
        name = f"{dim}D N_b = {k}"
        problem = make(f"moving-bumps{dim}d-v1", n_bumps=k)
        op = operator_for(problem, full, N_PAPER, steps)
        held = problem.sample_tasks(n_val, seed=535353 + 10 * dim + k)
        no, ref = plans_of(problem, op, held), nlp_references(problem, held)
        gaps[name] = gap_summary(relative_gaps(no, ref))
        frozen = [frozen_predictions(problem, t, p) for t, p in zip(held, no)]
        rel = np.array([[(f["cost_composite"] - p.cost) / abs(p.cost) for f in fs] for fs, p in zip(frozen, no)])
        dist = np.array([[f["end_distance"] for f in fs] for fs in frozen])
        excess[name], end[name] = np.median(rel, 0).tolist(), np.median(dist, 0).tolist()
        numbers[name] = {
            "excess_median": excess[name],
            "end_distance_median": end[name],
            "excess_q25_q75": np.percentile(rel, [25, 75], 0).tolist(),
        }
        i = int(np.argmax(rel[:, 0]))
        figures.append(_snapshot_figure(plt, out, name, dim, held[i], no[i], frozen[i]))
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
    for name in excess:
        axs[0].plot(SNAPSHOTS, 100 * np.asarray(excess[name]), "o-", label=name)
        axs[1].plot(SNAPSHOTS, end[name], "o-", label=name)
    axs[0].axhline(0, color="k", lw=0.6)
    axs[0].set_ylabel("frozen composite vs NO cost, median %")
    axs[1].set_ylabel("median |x_frozen(T) - x_NO(T)|")
    for ax in axs:
        ax.set_xlabel("snapshot time t")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"moving bumps: frozen-bump predictions against the operator ({n_val} held-out tasks each)", fontsize=10
    )
    fig.tight_layout()
    figures.insert(0, save(fig, out / "moving_frozen_summary.png"))
    numbers.update({"snapshots": list(SNAPSHOTS), "held_out_gaps": gaps, "training": recipe(full, N_PAPER, steps)})
    return {"figures": figures, "claims": moving_claims(excess, end, gaps), "numbers": numbers}


def _snapshot_figure(plt, out, name, dim, task, plan, frozen) -> str:
    rows = 1 if dim == 2 else 4
    fig = plt.figure(figsize=(2.8 * len(frozen), 2.8 * rows))
    for j, f in enumerate(frozen):
        k, t = f["k"], f["t"]
        if dim == 2:
            panels = [("", (0, 1))]
        else:
            ax = fig.add_subplot(rows, len(frozen), j + 1, projection="3d")
            draw_spheres(ax, task.bumps, t)
            ax.plot(*plan.states[: k + 1].T, "r")
            ax.plot(*plan.states[k:].T, "r", alpha=0.25)
            ax.plot(*f["states"].T, "--", color="limegreen")
            frame3d(ax)
            ax.set_title(f"t = {t:.1f}", fontsize=8)
            panels = PROJECTIONS
        for r, (label, dims) in enumerate(panels):
            ax = fig.add_subplot(rows, len(frozen), (r + (dim == 3)) * len(frozen) + j + 1)
            draw_bumps(ax, task.bumps, t, dims)
            st, fs = plan.states[:, dims], f["states"][:, dims]
            ax.plot(*st[: k + 1].T, "r", lw=1.4)
            ax.plot(*st[k:].T, "r", lw=0.8, alpha=0.3)
            ax.plot(*fs.T, "--", color="limegreen", lw=1.2)
            ax.plot(*st[0], "bx")
            ax.plot(*st[-1], "s", color="purple", ms=4)
            ax.plot(*fs[-1], "s", color="green", ms=4)
            if k < len(plan.controls):
                ax.annotate(
                    "",
                    st[k] + 0.12 * plan.controls[k][list(dims)],
                    st[k],
                    arrowprops=dict(arrowstyle="->", color="orange"),
                )
            _frame(ax, dims)
            ax.set_title(f"t = {t:.1f} {label}", fontsize=8)
    fig.suptitle(
        f"moving bumps {name}: NO plan (red: up to t) and the frozen-bump prediction at t (green dashed); "
        f"the held-out instance where the t = 0.4 prediction costs most",
        fontsize=9,
    )
    fig.tight_layout()
    return save(fig, out / f"moving_{name.replace(' ', '').replace('=', '')}_snapshots.png", dpi=75)


# ---- stationary 3D bumps -------------------------------------------------------------------------
def bumps3d_claims(gaps: dict, ends: dict) -> list[Claim]:
    return [
        gap_claim("3D N_b = 2, 3", gaps),
        Claim(
            "the operator's trajectories reach the terminal state the NLP reaches",
            "; ".join(f"{k}: median |x_NO(T) - x_IPOPT(T)| = {v:.3f}" for k, v in ends.items()),
            all(v <= 0.02 for v in ends.values()),
            "holds at <= 0.02 (2 % of the cube)",
        ),
    ]


def run_bumps_3d(out: Path, full: bool = False, n_tasks: int | None = None, steps: int | None = None) -> dict:
    from nomj.problems import make

    plt = pyplot()
    n_val = n_tasks or 64
    figures, gaps, ends = [], {}, {}
    for k in (2, 3):
        name = f"N_b = {k}"
        problem = make("bumps3d-v1", n_bumps=k)
        op = operator_for(problem, full, N_PAPER, steps)
        held = problem.sample_tasks(n_val, seed=545454 + k)
        no, ref = plans_of(problem, op, held), nlp_references(problem, held)
        gaps[name] = gap_summary(relative_gaps(no, ref))
        ends[name] = float(np.median([np.linalg.norm(a.states[-1] - b.states[-1]) for a, b in zip(no, ref)]))
        task, a, b = held[0], no[0], ref[0]
        fig = plt.figure(figsize=(12, 7.5))
        for j, (elev, azim) in enumerate(((25, 45), (25, 135), (70, 60))):
            ax = fig.add_subplot(2, 3, j + 1, projection="3d")
            draw_spheres(ax, task.bumps)
            ax.plot(*a.states.T, "r", lw=1.5)
            ax.plot(*b.states.T, "g:", lw=1.0)
            ax.plot(*a.states[0], "bx")
            ax.plot(*a.states[-1], "s", color="purple")
            frame3d(ax, elev, azim)
        for j, (label, dims) in enumerate(PROJECTIONS):
            ax = fig.add_subplot(2, 3, 4 + j)
            draw_bumps(ax, task.bumps, 0.0, dims)
            ax.plot(*a.states[:, dims].T, "r", lw=1.5, label=f"NO {a.cost:.3g}")
            ax.plot(*b.states[:, dims].T, "g:", lw=1.0, label=f"IPOPT {b.cost:.3g}")
            ax.plot(*a.states[0, dims], "bx")
            _frame(ax, dims)
            ax.set_title(label, fontsize=9)
            ax.legend(fontsize=7)
        fig.suptitle(
            f"bumps3d {name}: a held-out instance from three angles and its projections "
            "(NO red, multi-start IPOPT green; spheres of 1.5 σ)",
            fontsize=10,
        )
        fig.tight_layout()
        figures.append(save(fig, out / f"bumps3d_nb{k}.png", dpi=80))
    return {
        "figures": figures,
        "claims": bumps3d_claims(gaps, ends),
        "numbers": {"held_out_gaps": gaps, "end_distance_median": ends, "training": recipe(full, N_PAPER, steps)},
    }
