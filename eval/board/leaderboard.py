"""``nomj leaderboard``: every controller on the same seeded episodes of frozen suites.

The board runs suites (:mod:`nomj.eval.board.suites`: ``static-v1``, ``walking-v1``, ``crowd-v1``,
``stress-medium-v1``, ``maze-v1`` by default) on their ``test`` seeds. Every (controller, suite) pair
a controller runs is a job per seed of one sweep (:mod:`nomj.eval.sweeps.runner`: resumable, rows keyed by
the controller's identity and the suite's digest). The table ranks controllers by their mean
bounded score over every episode they ran (95 % bootstrap interval), beside success (Wilson
interval), collisions, timeouts, time to goal, path, the safety metrics and the compute per control
step; per-suite success follows; a Pareto figure plots success against time to goal and against the
closest approach to a pedestrian.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from nomj.eval.board.report import NUMBER_FIELDS
from nomj.eval.board.suites import SUITES
from nomj.eval.board.suites import get as get_suite

#: the board's version: v1 ran six ad-hoc scenarios from seed 6000; v2 runs the frozen suites
SUITE_VERSION = "v2"


def leaderboard_jobs(
    controllers, suites, episodes: int, seed: int | None, base, split: str = "test", compute: str | None = None
):
    """One job per (controller, suite it runs, seed of the split); the pairs a controller does not
    run are skipped. ``compute``: the compute mode of every job, set with the controller (a modelled
    base spec would be priced for its placeholder controller, which a user's calibration may lack).
    Every controller reference is resolved first: one that names no controller is an error, never
    a pair skipped."""
    from nomj.eval.episode.spec import resolve_controller
    from nomj.eval.sweeps.runner import Job

    for c in controllers:
        resolve_controller(c)
    jobs, skipped = [], []
    for name in suites:
        suite = get_suite(name)
        seeds = suite.seed_list(split, episodes, seed)
        labels = {"setting": name, "suite_digest": suite.digest(), "split": split}
        for c in controllers:
            try:
                spec = suite.spec(base, controller=c, compute=compute)
            except ValueError as exc:  # resolved above: the controller does not run this suite's tasks
                if "controller:" not in str(exc):
                    raise
                skipped.append((c, name))
                continue
            jobs += [Job(dataclasses.replace(spec, seed=s), labels) for s in seeds]
    return jobs, skipped


def board_rows(out_dir, controllers, scenarios, split: str = "test") -> list[dict]:
    """Every row of the board's folder that belongs on it (:func:`nomj.eval.board.report.read_rows`: the
    last row of each key): a listed controller whose identity (parameters, version or source) is the
    current one, in a listed scenario, on the board's split; a controller run with other episode
    counts keeps its own (the table shows each one's count). A row whose worker died stays, a fault,
    until a resumed run replaces it.

    A row is on the board only while its key is the key its spec has now
    (:func:`nomj.eval.sweeps.runner.spec_key`: the world's code, the controller's identity, its
    operators' weights, a modelled row's calibration): the rows a resumed run would not re-run. Until
    2026-12-24 the board kept any row of a controller whose identity was current, and after a change
    of the world's code (the route search's, that day) it pooled each such controller's rows of both
    worlds — route pursuit's 540 test episodes counted twice."""
    from nomj.eval.board.report import read_rows
    from nomj.eval.episode.spec import EpisodeSpec, resolve_controller
    from nomj.eval.sweeps.runner import spec_key

    current = {c: resolve_controller(c).identity() for c in controllers}
    digests = {s: get_suite(s).digest() for s in scenarios}

    def live(r) -> bool:
        try:
            return spec_key(EpisodeSpec.from_dict(r["spec"]), r.get("suite_digest")) == r.get("key")
        except (KeyError, TypeError, ValueError):  # a row of an older format: its spec no longer reads
            return False

    return [
        r
        for r in read_rows(Path(out_dir) / "rows.jsonl")
        if r["controller"] in current
        and r.get("controller_identity") == current[r["controller"]]
        and r.get("setting") in digests
        and r.get("suite_digest") == digests[r.get("setting")]
        and r.get("split", "test") == split
        and live(r)
    ]


#: the row fields of the board's summary, each by its declared aggregate (nomj.metrics): the
#: report's numbers but the plan-following gaps
BOARD_FIELDS = tuple(f for f in NUMBER_FIELDS if not f.startswith("gap_"))


def summarize(rows) -> dict:
    """A controller's rows on the board, in the summaries' one vocabulary (:mod:`nomj.metrics`:
    :func:`~nomj.metrics.summary_name`). The score's mean is over the rows that have one (a row
    with ``score: null`` has no route to score against), as the report takes it; None without any."""
    from nomj.eval.board.report import bootstrap_mean, wilson
    from nomj.metrics import ci_name, ending_counts, summary

    n = len(rows)
    k = sum(r["success"] for r in rows)
    lo, hi = wilson(k, n)
    score, s_lo, s_hi = bootstrap_mean([r.get("score") for r in rows])
    if np.isnan(score):
        score = s_lo = s_hi = None
    ends = ending_counts(rows)
    return {
        "episodes": n,
        "score": score,
        ci_name("score"): (s_lo, s_hi),
        "success": k / n if n else 0.0,
        ci_name("success"): (lo, hi),
        **{
            e: ends[e]
            for e in ("collisions_wall", "collisions_pedestrian", "collisions_walker_fault", "timeouts", "faults")
        },
        # by each field's declared aggregate (nomj.metrics)
        **summary(rows, BOARD_FIELDS),
    }


def rank(rows, controllers, scenarios) -> dict:
    """Per controller: the summary over all its rows and per suite; the ranking by mean score."""
    out = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        if not mine:
            continue
        out[c] = {
            "all": summarize(mine),
            "scenarios": {
                s: summarize([r for r in mine if r["setting"] == s])
                for s in scenarios
                if any(r["setting"] == s for r in mine)
            },
        }
    score = {c: out[c]["all"]["score"] for c in out}  # a controller without any score ranks last
    order = sorted(out, key=lambda c: (score[c] is None, -(score[c] or 0.0), -out[c]["all"]["success"]))
    return {"ranking": order, "controllers": out}


def tables(result: dict, scenarios) -> list[tuple]:
    from nomj.eval.board.report import _shown as _fmt

    head = [
        "rank", "controller", "score [95 % CI]", "success [95 % CI]", "collisions wall / ped", "walked into at rest", "timeouts",
        "faults", "time to goal s", "path m", "closest ped m (median)", "personal space s (median)", "min TTC s (median)",
        "jerk m/s³ (median)", "compute ms/step p50", "p99", "episodes",
    ]  # fmt: skip
    body = []
    for i, c in enumerate(result["ranking"], 1):
        m = result["controllers"][c]["all"]
        body.append(
            [
                str(i), c,
                "-" if m["score"] is None else f"{m['score']:.3f} [{m['score_ci'][0]:.3f}, {m['score_ci'][1]:.3f}]",
                f"{100 * m['success']:.0f} % [{100 * m['success_ci'][0]:.0f}, {100 * m['success_ci'][1]:.0f}]",
                f"{m['collisions_wall']} / {m['collisions_pedestrian']}", str(m["collisions_walker_fault"]),
                str(m["timeouts"]), str(m["faults"]),
                _fmt(m["time_to_goal_s"], ".1f"), _fmt(m["path_length_m"], ".2f"),
                _fmt(m["median_closest_pedestrian_m"], ".3f"), _fmt(m["median_personal_space_s"], ".1f"),
                _fmt(m["median_min_ttc_s"], ".2f"),
                _fmt(m["median_jerk_rms_mps3"], ".2f"), _fmt(m["step_ms_p50"], ".3f"), _fmt(m["step_ms_p99"], ".2f"),
                str(m["episodes"]),
            ]
        )  # fmt: skip
    per = [["controller", *scenarios]]
    for c in result["ranking"]:
        cells = [c]
        for s in scenarios:
            m = result["controllers"][c]["scenarios"].get(s)
            cells.append("-" if m is None else f"{100 * m['success']:.0f} % ({_fmt(m['score'], '.2f')})")
        per.append(cells)
    return [("table", head, body), ("h2", "Success (mean score) per suite"), ("table", per[0], per[1:])]


def pareto_figure(result: dict, out: Path) -> Path:
    from nomj.eval.board.report import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for c in result["ranking"]:
        m = result["controllers"][c]["all"]
        lo, hi = m["success_ci"]
        for ax, x in zip(axes, (m["time_to_goal_s"], m["median_closest_pedestrian_m"])):
            if x is None:
                continue
            ax.errorbar(
                x,
                100 * m["success"],
                yerr=[[100 * max(m["success"] - lo, 0.0)], [100 * max(hi - m["success"], 0.0)]],
                fmt="o",
                capsize=3,
            )
            ax.annotate(
                c.rsplit("/", 1)[-1][:28],
                (x, 100 * m["success"]),
                fontsize=7,
                xytext=(4, 3),
                textcoords="offset points",
            )
    axes[0].set_xlabel("mean time to goal, s (successes)")
    axes[1].set_xlabel("median closest approach to a pedestrian, m (disc to disc)")
    for ax in axes:
        ax.set_ylabel("success, % (95 % interval)")
        ax.grid(alpha=0.3)
    fig.suptitle("nomj leaderboard: success against time and against closest approach")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def build(out_dir, rows, controllers, scenarios, meta: dict) -> dict:
    """``leaderboard.md``, ``leaderboard.html``, ``results.json`` and ``pareto.png`` in ``out_dir``."""
    from nomj.eval.board.report import _html, _markdown, all_faults

    out = Path(out_dir)
    result = rank(rows, controllers, scenarios)
    faulted = all_faults(rows)
    fig = pareto_figure(result, out / "pareto.png")
    blocks = [
        ("h1", f"nomj leaderboard ({SUITE_VERSION})"),
        (
            "p",
            f"`{meta.get('argv', 'nomj leaderboard')}` (the last run on this board): the {meta.get('split', 'test')} "
            f"seeds of each suite from seed {meta['seed']} per (controller, suite) (the episodes column counts "
            "each controller's), ranked by the mean bounded score (docs/metrics.md). "
            "Suites (nomj suite show NAME): " + "; ".join(f"{s} = {SUITES[s].summary} (digest {SUITES[s].digest()[:12]})" for s in scenarios) + ". "
            + (f"Not run (the controller does not run the scenario's family): {', '.join(f'{c} on {s}' for c, s in meta['skipped'])}." if meta.get("skipped") else ""),
        ),
        *(("p", line) for line in faulted),
        *tables(result, scenarios),
        ("img", fig, "Pareto: success against time to goal and closest approach"),
    ]  # fmt: skip
    (out / "leaderboard.md").write_text(_markdown(blocks, out))
    (out / "leaderboard.html").write_text(_html(blocks))
    from nomj.jsonio import write_json

    write_json(out / "results.json", {"meta": meta, **result})
    return {"markdown": out / "leaderboard.md", "html": out / "leaderboard.html", "result": result, "faults": faulted}


def run_board(
    controllers,
    scenarios,
    episodes: int,
    seed: int | None,
    out_dir,
    max_time: float = 0.0,
    argv: str = "",
    progress=True,
    split: str = "test",
    compute: str = "free",
    compute_scale: float = 1.0,
    compute_calibration: str = "",
    **sweep,
) -> dict:
    """Run the (controller, scenario, seed) jobs not yet in ``out_dir`` and write the board: every
    current row of the folder, the controllers an earlier run put on it included (:func:`board_rows`).

    Everything is checked before any episode: the suites, every controller (those of the earlier
    runs too), and the split — a folder holds the board of one split, whose score is never pooled
    with another's."""
    from nomj.eval.episode.spec import EpisodeSpec, resolve_controller
    from nomj.eval.sweeps.runner import run_sweep

    out = Path(out_dir)
    if not scenarios:
        raise ValueError("suites: empty list; name at least one (nomj suite list)")
    previous = _earlier_board(out, split)
    previous = [c for c in previous if c not in controllers]
    for c in previous:  # the board shows them too: each must resolve now, not after the episodes
        try:
            resolve_controller(c)
        except ValueError as exc:
            raise ValueError(
                f"controller: {c!r}, on the board in {str(out)!r} from an earlier run, does not resolve here ({exc})"
            ) from None
    base = EpisodeSpec(
        video=False, max_time=max_time, compute_scale=compute_scale, compute_calibration=compute_calibration
    )
    jobs, skipped = leaderboard_jobs(controllers, scenarios, episodes, seed, base, split, compute=compute)
    seed = seed if seed is not None else get_suite(scenarios[0]).seeds[split][0]
    if not jobs:
        raise ValueError("controllers/scenarios: no controller runs any of the scenarios")
    meta = {
        "command": "leaderboard",
        "suite": SUITE_VERSION,
        "argv": argv or "nomj leaderboard",
        "controllers": [*previous, *controllers],
        "scenarios": list(scenarios),
        "suites": {s: get_suite(s).definition() | {"digest": get_suite(s).digest()} for s in scenarios},
        "split": split,
        "episodes": episodes,
        "seed": seed,
        "skipped": skipped,
        "base": {**dataclasses.asdict(base), "compute": compute},  # the jobs' mode (set per job)
    }
    if progress:
        print(
            f"nomj leaderboard: {len(jobs)} episodes ({len(controllers)} controllers x {len(scenarios)} suites x "
            f"{episodes} seeds) -> {out}"
        )
    run_sweep(jobs, out, progress=progress, meta=meta, **sweep)
    return build(out, board_rows(out, meta["controllers"], scenarios, split), meta["controllers"], scenarios, meta)


def _earlier_board(out: Path, split: str) -> list[str]:
    """The controllers an earlier run put on the board in ``out`` (they stay on it); a folder that
    holds the board of another split is refused."""
    from nomj.jsonio import read_json

    path = out / "sweep.json"
    if not path.is_file():
        return []
    old = read_json(path)
    if not isinstance(old, dict) or old.get("command") != "leaderboard":
        return []  # another sweep's folder: run_sweep refuses it, naming the difference
    held = old.get("split", "test")
    if held != split and (out / "rows.jsonl").is_file():
        raise ValueError(
            f"split: {str(out)!r} holds the board of the {held} split; the {split} split goes in another "
            "folder (--out): a board never pools two splits"
        )
    earlier = old.get("controllers", [])
    if not isinstance(earlier, list) or not all(isinstance(c, str) for c in earlier):
        raise ValueError(f"{path}: controllers must be a list of controller references, got {earlier!r}")
    return earlier


def markdown_table(result: dict, scenarios) -> str:
    from nomj.eval.board.report import _markdown

    return _markdown(tables(result, scenarios), Path("."))


def load(path) -> dict:
    return json.loads(Path(path).read_text())
