"""``nomj report RUN_DIR``: a sweep's rows as ``report.md`` and a self-contained ``report.html``.

Figures (matplotlib, Agg backend, PNGs under ``RUN_DIR/figures/``, embedded in the HTML):

* robustness curves — success, collision rate, score and plan-vs-physics gap against each axis's
  level, one panel per axis, one line per controller, with 95 % intervals (Wilson for rates, a
  seeded bootstrap of the mean for score and gap); a level's rows are those whose every other
  axis is nominal;
* presets — success and collisions of the combined presets;
* a success heat map over two axes (from a ``--grid A,B`` sweep), else an overview heat map of
  success over axis × level;
* gap distributions — the per-episode maximum gap of every setting.

``--videos K`` re-runs the K worst episodes (failures first, worst ending first, then lowest score, then largest gap)
with video on — episodes are deterministic in their spec — and links them.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

import numpy as np

from nomj.metrics import COLLISION, FAULT_ENDINGS, aggregate, ci_name, ending_counts, summary_name

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k/n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_mean(values, n_boot: int = 1000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and 95 % percentile-bootstrap interval (seeded: the report is reproducible)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if len(v) == 0:
        return (float("nan"),) * 3
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (n_boot, len(v)))].mean(1)
    return float(v.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


# FAULT_ENDINGS (nomj.metrics): the faults columns of the report and the board, and all_faults
#: the numbers of a row that the report and the board average, compare or take medians of
NUMBER_FIELDS = (
    "gap_max_m",
    "gap_final_m",
    "time_to_goal_s",
    "path_length_m",
    "closest_pedestrian_m",
    "personal_space_s",
    "min_ttc_s",
    "jerk_rms_mps3",
    "step_ms_p50",
    "step_ms_p99",
)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_board_row(row: dict, where: str, every_axis: bool = False) -> None:
    """The fields of a row that a report or a board reads, beyond what every reader checks
    (:func:`nomj.eval.sweeps.runner.check_row`): a row nomj did not write is refused naming the file, the
    line and the field, rather than failing deep inside a table or a figure. ``every_axis``: the
    row's ``axes`` must give every axis of today (the report compares them all; the board reads
    none, and a row written before an axis existed stays on it)."""
    from nomj.eval.sweeps.stress import AXES

    c = row.get("controller")
    if not isinstance(c, str) or not c:
        raise ValueError(f"{where}: controller must be a non-empty string, got {c!r}")
    if not isinstance(row.get("seed"), int) or isinstance(row.get("seed"), bool):
        raise ValueError(f"{where}: seed must be an integer, got {row.get('seed')!r}")
    for k in ("setting", "family", "sensing", "fault"):
        if k in row and row[k] is not None and not isinstance(row[k], str):
            raise ValueError(f"{where}: {k} must be a string, got {row[k]!r}")
    if "axes" in row:
        axes = row["axes"]
        if not isinstance(axes, dict):
            raise ValueError(f"{where}: axes must be an object of axis -> level, got {axes!r}")
        bad = [a for a, v in axes.items() if not _is_number(v)]
        if bad:
            raise ValueError(f"{where}: axes must give each axis a number; not a number: {', '.join(map(str, bad))}")
        missing = [a for a in AXES if a not in axes] if every_axis else []
        if missing:
            raise ValueError(
                f"{where}: axes must give every axis a level (a row of an older nomj?); missing: {', '.join(missing)}"
            )
    if row["termination"] == "collision" and not isinstance(row.get("collision_with"), str):
        raise ValueError(f"{where}: collision_with must name what a collision hit, got {row.get('collision_with')!r}")
    for k in NUMBER_FIELDS:
        v = row.get(k)
        if v is not None and not _is_number(v):
            raise ValueError(f"{where}: {k} must be a number or null, got {v!r}")
    if row["success"]:
        for k in ("time_to_goal_s", "path_length_m"):
            if not _is_number(row.get(k)):
                raise ValueError(f"{where}: {k} must be a number on a success, got {row.get(k)!r}")
    layout = row.get("layout")
    if layout is not None and not (isinstance(layout, dict) and all(_is_number(layout.get(m)) for m in DIFFICULTY)):
        raise ValueError(f"{where}: layout must be null or give every measure a number ({', '.join(DIFFICULTY)})")
    if "spec" in row and not isinstance(row["spec"], dict):
        raise ValueError(f"{where}: spec must be an episode spec (an object), got {type(row['spec']).__name__}")


def read_rows(path, every_axis: bool = False) -> list[dict]:
    """A sweep's ``rows.jsonl`` as a report and a board read it: every row checked (the readers'
    :func:`~nomj.eval.sweeps.runner.check_row`, then :func:`check_board_row`) naming the file and line, and
    one row per key, the last one written — a resumed sweep re-runs a lost episode and appends its
    new row after the old, so the last row is the episode's current one (as resume reads it)."""
    from nomj.eval.sweeps.runner import RowLog

    path = Path(path)
    rows = RowLog(path, repair=False).rows
    # RowLog's rows are the file's non-blank lines in order (a torn last line left out): their numbers
    text = path.read_bytes().decode(errors="replace") if rows else ""
    lines = [i for i, line in enumerate(text.splitlines(), 1) if line.strip()]
    by_key = {}
    for row, line in zip(rows, lines):
        check_board_row(row, f"{path}:{line}", every_axis)
        by_key[row["key"]] = row
    return list(by_key.values())


def all_faults(rows) -> list[str]:
    """One line for each controller whose every row ended as a fault: such a board measured
    nothing of that controller, and the command says so (and exits 1) rather than rank it."""
    out = []
    for c in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == c]
        if all(r["termination"] in FAULT_ENDINGS for r in mine):
            out.append(f"every episode of {c} ended as a fault: {mine[0].get('fault') or mine[0]['termination']}")
    return out


def _shown(v, fmt: str) -> str:
    """A number of a table, or ``-`` where there is none (no row had it: never ``nan``)."""
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def read_sweep(run_dir) -> tuple[dict, list[dict]]:
    run_dir = Path(run_dir)
    rows_path = run_dir / "rows.jsonl"
    if not rows_path.is_file():
        raise ValueError(f"run_dir: {str(run_dir)!r} has no rows.jsonl (not a nomj sweep folder)")
    meta_path = run_dir / "sweep.json"
    if not meta_path.is_file():  # written before any work: a sweep folder without it is not whole
        raise ValueError(
            f"run_dir: {str(run_dir)!r} has rows.jsonl but no sweep.json (not a complete nomj sweep folder)"
        )
    from nomj.jsonio import read_json

    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path}: not a sweep description")
    return meta, read_rows(rows_path, every_axis=True)


def _nominal_values():
    from nomj.eval.sweeps.stress import AXES

    return {name: a.nominal for name, a in AXES.items()}


def axis_levels(rows) -> dict[str, list]:
    """For each axis varied alone in the rows, its levels (nominal first, then in grid order)."""
    from nomj.eval.sweeps.stress import AXES

    nom = _nominal_values()
    out = {}
    for name, axis in AXES.items():
        vals = {
            r["axes"][name]
            for r in rows
            if "axes" in r and r["axes"][name] != nom[name] and all(r["axes"][o] == nom[o] for o in nom if o != name)
        }
        if vals:
            order = {v: i for i, v in enumerate(axis.levels)}
            out[name] = [axis.nominal] + sorted(vals, key=lambda v: (order.get(v, 99), v))
    return out


def _alone(rows, name, value):
    nom = _nominal_values()
    return [
        r
        for r in rows
        if "axes" in r and r["axes"][name] == value and all(r["axes"][o] == nom[o] for o in nom if o != name)
    ]


def level_stats(rs) -> dict:
    """The report's summary of rows ``rs`` in the summaries' one vocabulary (:mod:`nomj.metrics`):
    the rates with Wilson intervals, the score's and the gap's means with bootstrap intervals (the
    gap's mean: ``gap_max_m``; the other summaries' median is ``median_gap_max_m``)."""
    n = len(rs)
    k = sum(bool(r["success"]) for r in rs)
    c = sum(r["termination"] == "collision" for r in rs)
    score = bootstrap_mean([r.get("score") for r in rs])
    gap = bootstrap_mean([r.get("gap_max_m") for r in rs])
    ends = ending_counts(rs)
    return {
        "episodes": n,
        "success": k / n if n else float("nan"),
        ci_name("success"): wilson(k, n),
        COLLISION: c / n if n else float("nan"),
        ci_name(COLLISION): wilson(c, n),
        "score": score[0],
        ci_name("score"): score[1:],
        GAP: gap[0],
        ci_name(GAP): gap[1:],
        "timeouts": ends["timeouts"],
        "faults": ends["faults"],
    }


def _grid_axes(rows):
    """The two axes varied jointly (a ``--grid`` sweep), or None."""
    nom = _nominal_values()
    pairs = {}
    for r in rows:
        if "axes" not in r:
            continue
        off = tuple(sorted(n for n in nom if r["axes"][n] != nom[n]))
        if len(off) == 2 and not str(r.get("setting", "")).startswith("preset"):
            pairs[off] = pairs.get(off, 0) + 1
    return max(pairs, key=pairs.get) if pairs else None


# ---- figures --------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: the mean of the rows' gap_max_m (a statistic other than its declared median)
GAP = summary_name("gap_max_m", "mean")
#: the robustness figures: the figure's name (``robustness_<name>.png``), its label, and the
#: :func:`level_stats` keys of the value and its interval
METRICS = (
    ("success", "success rate", "success"),
    ("collision", "collision rate", COLLISION),
    ("score", "score (bounded, 0 on failure)", "score"),
    ("gap", "plan-vs-physics gap, max (m)", GAP),
)


def figure_curves(rows, controllers, levels, metric, out: Path) -> Path:
    plt = _plt()
    _, label, key = next(m for m in METRICS if m[0] == metric)
    ci = ci_name(key)
    names = list(levels)
    ncol = min(5, len(names))
    nrow = math.ceil(len(names) / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False, sharey=metric != "gap")
    from nomj.eval.sweeps.stress import AXES

    for i, name in enumerate(names):
        ax = axs[i // ncol][i % ncol]
        xs = np.arange(len(levels[name]))
        for c in controllers:
            st = [level_stats(_alone([r for r in rows if r["controller"] == c], name, v)) for v in levels[name]]
            y = np.array([s[key] for s in st], dtype=float)
            lo = np.array([s[ci][0] for s in st], dtype=float)
            hi = np.array([s[ci][1] for s in st], dtype=float)
            (line,) = ax.plot(xs, y, marker="o", label=c)
            ax.fill_between(xs, lo, hi, alpha=0.2, color=line.get_color())
        ax.set_xticks(xs, [f"{v:g}" for v in levels[name]])
        ax.set_title(f"{name} ({AXES[name].unit})", fontsize=9)
        ax.tick_params(labelsize=8)
        if metric in ("success", "collision"):
            ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for j in range(len(names), nrow * ncol):
        axs[j // ncol][j % ncol].axis("off")
    axs[0][0].legend(fontsize=8)
    fig.suptitle(f"{label} vs mismatch level (nominal first; bands: 95 % intervals)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def figure_presets(rows, controllers, presets, out: Path) -> Path:
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(8, 3))
    settings = ["nominal"] + [f"preset:{p}" for p in presets]
    w = 0.8 / max(len(controllers), 1)
    for k, c in enumerate(controllers):
        st = [level_stats([r for r in rows if r["controller"] == c and r.get("setting") == s]) for s in settings]
        for ax, key, ci in ((axs[0], "success", ci_name("success")), (axs[1], COLLISION, ci_name(COLLISION))):
            y = np.array([s[key] for s in st])
            err = np.clip(
                np.nan_to_num(np.array([[y[i] - s[ci][0], s[ci][1] - y[i]] for i, s in enumerate(st)]).T), 0.0, None
            )
            ax.bar(np.arange(len(settings)) + k * w, y, w, yerr=err, capsize=3, label=c)
    for ax, title in zip(axs, ("success rate", "collision rate")):
        ax.set_xticks(
            np.arange(len(settings)) + w * (len(controllers) - 1) / 2, [s.replace("preset:", "") for s in settings]
        )
        ax.set_ylim(0, 1.05)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axs[0].legend(fontsize=8)
    fig.suptitle("combined presets (every axis at the preset's level; 95 % Wilson intervals)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def figure_heatmap(rows, controllers, levels, grid, out: Path) -> Path:
    plt = _plt()
    fig, axs = plt.subplots(
        1, len(controllers), figsize=(4.6 * len(controllers), 3.8 if grid else 0.32 * len(levels) + 1.6), squeeze=False
    )
    from nomj.eval.sweeps.stress import AXES

    nom = _nominal_values()
    for ax, c in zip(axs[0], controllers):
        rc = [r for r in rows if r["controller"] == c and "axes" in r]
        if grid:
            a, b = grid
            la, lb = AXES[a].levels, AXES[b].levels
            M = np.full((len(la), len(lb)), np.nan)
            for i, va in enumerate(la):
                for j, vb in enumerate(lb):
                    rs = [
                        r
                        for r in rc
                        if r["axes"][a] == va
                        and r["axes"][b] == vb
                        and all(r["axes"][o] == nom[o] for o in nom if o not in grid)
                    ]
                    if rs:
                        M[i, j] = np.mean([r["success"] for r in rs])
            ax.set_xticks(range(len(lb)), [f"{v:g}" for v in lb])
            ax.set_yticks(range(len(la)), [f"{v:g}" for v in la])
            ax.set_xlabel(f"{b} ({AXES[b].unit})")
            ax.set_ylabel(f"{a} ({AXES[a].unit})")
        else:
            names = list(levels)
            width = max(len(v) for v in levels.values())
            M = np.full((len(names), width), np.nan)
            for i, name in enumerate(names):
                for j, v in enumerate(levels[name]):
                    rs = _alone(rc, name, v)
                    if rs:
                        M[i, j] = np.mean([r["success"] for r in rs])
            ax.set_yticks(range(len(names)), names, fontsize=8)
            ax.set_xticks(range(width), ["nominal"] + [f"level {k}" for k in range(1, width)], fontsize=8)
        im = ax.imshow(M, vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
        for (i, j), v in np.ndenumerate(M):
            if not np.isnan(v):
                ax.text(j, i, f"{100 * v:.0f}", ha="center", va="center", fontsize=7)
        ax.set_title(f"{c}: success %", fontsize=10)
    fig.colorbar(im, ax=list(axs[0]), shrink=0.8)
    fig.savefig(out, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return out


def figure_gaps(rows, controllers, out: Path) -> Path:
    plt = _plt()
    settings = list(dict.fromkeys(r.get("setting", "?") for r in rows))
    fig, ax = plt.subplots(figsize=(8, 0.22 * len(settings) * len(controllers) + 1.5))
    pos, data, labels, colors = [], [], [], []
    cmap = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    y = 0
    for s in settings:
        for k, c in enumerate(controllers):
            g = [
                r["gap_max_m"]
                for r in rows
                if r.get("setting") == s and r["controller"] == c and r.get("gap_max_m") is not None
            ]
            if g:
                data.append(g)
                pos.append(y)
                colors.append(cmap[k % len(cmap)])
                labels.append(f"{s} · {c}")
                y += 1
        y += 0.5
    if data:
        bp = ax.boxplot(data, positions=pos, orientation="horizontal", widths=0.7, patch_artist=True, showfliers=True)
        for patch, col in zip(bp["boxes"], colors):
            patch.set_facecolor(col)
            patch.set_alpha(0.5)
        ax.set_yticks(pos, labels, fontsize=7)
        ax.set_xscale("log")
    ax.set_xlabel("max distance between a plan's predicted and the executed positions over its followed part (m)")
    ax.set_title("plan-vs-physics gap per episode", fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


#: the difficulty measures of a generated layout (a row's ``layout``), as plotted
DIFFICULTY = ("closest_obstacle", "dispersion", "characteristic_dimension", "route_length", "route_turns")


def spearman(x, y) -> float | None:
    """Spearman's rank correlation (average ranks for ties); None with fewer than 3 points or no spread."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3:
        return None

    def ranks(v):
        order = np.argsort(v, kind="mergesort")
        r = np.empty(len(v))
        r[order] = np.arange(len(v))
        for u in np.unique(v):  # ties: their mean rank
            m = v == u
            r[m] = r[m].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def difficulty_table(rows, controllers) -> list[list[str]]:
    """Per controller: its rows on generated layouts and Spearman's ρ of success with each measure."""
    table = []
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c and r.get("layout")]
        if not rs:
            continue
        ok = [float(r["success"]) for r in rs]
        rhos = [spearman([r["layout"][m] for r in rs], ok) for m in DIFFICULTY]
        table.append([c, str(len(rs)), *("-" if v is None else f"{v:+.2f}" for v in rhos)])
    return table


def figure_difficulty(rows, controllers, out: Path, bins: int = 4) -> Path:
    """Success against each difficulty measure of generated layouts: per controller, the success of
    the rows in each quartile of the measure (with Spearman's rank correlation in the legend)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(DIFFICULTY), figsize=(3.2 * len(DIFFICULTY), 3.2), sharey=True)
    for ax, m in zip(axes, DIFFICULTY):
        for c in controllers:
            rs = [r for r in rows if r["controller"] == c and r.get("layout")]
            if len(rs) < bins:
                continue
            x = np.array([r["layout"][m] for r in rs])
            ok = np.array([float(r["success"]) for r in rs])
            edges = np.unique(np.quantile(x, np.linspace(0, 1, bins + 1)))
            idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
            centers = [x[idx == k].mean() for k in range(len(edges) - 1) if np.any(idx == k)]
            rates = [100 * ok[idx == k].mean() for k in range(len(edges) - 1) if np.any(idx == k)]
            rho = spearman(x, ok)
            ax.plot(centers, rates, "o-", label=f"{c} (ρ {rho:+.2f})" if rho is not None else c)
        ax.set_xlabel(m.replace("_", " ") + (" (rad)" if m == "route_turns" else " (paper units)"), fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    axes[0].set_ylabel("success, % (quartiles of the measure)")
    fig.suptitle("success against the layouts' difficulty measures", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


# ---- the report -----------------------------------------------------------------------------
#: how bad an ending is, worst first (the order of the report's worst episodes)
SEVERITY = ("fault", "collision", "left_arena", "nan", "timeout")


def worst_rows(rows, k: int) -> list[dict]:
    """The ``k`` worst rows: failures first (faults, collisions, leaving the room, timeouts), then the
    lowest score, then the largest plan gap; a row without a plan gap (a controller that reports no
    plans) ranks by the rest."""

    def badness(r):
        end = r.get("termination")
        severity = SEVERITY.index(end) if end in SEVERITY else len(SEVERITY)
        return (r.get("success") is True, severity, r.get("score") or 0.0, -(r.get("gap_max_m") or 0.0))

    return sorted(rows, key=badness)[:k]


def render_videos(run_dir: Path, rows, k: int, progress: bool = True) -> dict[str, str]:
    """Re-run the K worst episodes with video; ``key -> video path`` (relative to run_dir)."""
    import dataclasses

    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.render import select_gl_backend

    select_gl_backend()
    out = {}
    for r in worst_rows([r for r in rows if "spec" in r], k):
        spec = dataclasses.replace(EpisodeSpec.from_dict(r["spec"]), video=True)
        if spec.fault_injection == "kill-worker":
            continue
        ep = run(spec, out_root=run_dir / "videos", progress=progress, t_ref=r.get("reference_time_s"))
        out[r["key"]] = str((ep.run_dir / "video.mp4").relative_to(run_dir))
    return out


def build(run_dir, videos: int = 0, progress: bool = True) -> dict:
    """Write ``report.md``, ``report.html`` and ``figures/*.png``; returns their paths."""
    run_dir = Path(run_dir)
    meta, rows = read_sweep(run_dir)
    if not rows:
        raise ValueError(f"run_dir: {str(run_dir)!r} has no finished episodes yet")
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    if videos:  # every controller to re-run must resolve before any figure is written
        from nomj.eval.episode.spec import EpisodeSpec

        for r in worst_rows([r for r in rows if "spec" in r], videos):
            EpisodeSpec.from_dict(r["spec"])
    levels = axis_levels(rows)
    presets = [p for p in ("easy", "medium", "hard") if any(r.get("setting") == f"preset:{p}" for r in rows)]
    grid = _grid_axes(rows)
    figdir = run_dir / "figures"
    figdir.mkdir(exist_ok=True)
    figures = []
    if levels:
        for metric, label, _ in METRICS:
            figures.append(
                (
                    figure_curves(rows, controllers, levels, metric, figdir / f"robustness_{metric}.png"),
                    f"Robustness: {label} per axis",
                )
            )
    if presets:
        figures.append((figure_presets(rows, controllers, presets, figdir / "presets.png"), "Combined presets"))
    if grid or levels:
        figures.append(
            (
                figure_heatmap(rows, controllers, levels, grid, figdir / "heatmap.png"),
                f"Success over {grid[0]} x {grid[1]}" if grid else "Success over axis x level",
            )
        )
    figures.append((figure_gaps(rows, controllers, figdir / "gaps.png"), "Plan-vs-physics gap distributions"))
    if any(r.get("layout") for r in rows):
        figures.append(
            (figure_difficulty(rows, controllers, figdir / "difficulty.png"), "Success against layout difficulty")
        )
    video_links = render_videos(run_dir, rows, videos, progress) if videos else {}

    # what the rows ran, not the sweep's base spec: a board's jobs take their family from their suite
    suites = list(dict.fromkeys(r["setting"] for r in rows if r.get("suite_digest") and r.get("setting")))
    families = ", ".join(dict.fromkeys(str(r.get("family", "?")) for r in rows))
    sensing = ", ".join(dict.fromkeys(str(r.get("sensing", "?")) for r in rows))
    what = f"suite{'s' if len(suites) > 1 else ''} {', '.join(suites)}" if suites else run_dir.name
    blocks: list[tuple] = [("h1", f"nomj {meta.get('command') or 'sweep'} report: {what}")]
    blocks.append(
        (
            "p",
            f"{len(rows)} episodes; controllers {', '.join(controllers)}; "
            f"famil{'ies' if ',' in families else 'y'} {families}, sensing {sensing}; seeds "
            f"{min(r['seed'] for r in rows)}..{max(r['seed'] for r in rows)}; command: "
            f"`{meta.get('argv', meta.get('command', '?'))}`",
        )
    )
    for line in all_faults(rows):
        blocks.append(("p", line))
    blocks.append(
        (
            "p",
            "Each setting runs the same (task, seed) for every controller. Intervals are 95 %: "
            "Wilson for rates, bootstrap of the mean for score and gap. The gap is the largest "
            "distance between a plan's predicted positions and the executed ones over the part of "
            "the plan that was followed; open loop also reports the final deviation.",
        )
    )
    header = [
        "setting",
        "controller",
        "n",
        "success [95 % CI]",
        "collisions",
        "timeouts",
        "faults",
        "score",
        "gap max m (median)",
        "final dev. m (median)",
    ]
    table = []
    for s in dict.fromkeys(r.get("setting", "?") for r in rows):
        for c in controllers:
            rs = [r for r in rows if r.get("setting", "?") == s and r["controller"] == c]
            if not rs:
                continue
            st = level_stats(rs)
            table.append(
                [
                    s,
                    c,
                    str(st["episodes"]),
                    f"{100 * st['success']:.0f} % [{100 * st['success_ci'][0]:.0f}, {100 * st['success_ci'][1]:.0f}]",
                    f"{100 * st[COLLISION]:.0f} %",
                    str(st["timeouts"]),
                    str(st["faults"]),
                    _shown(st["score"], ".3f"),
                    _shown(aggregate("gap_max_m", rs), ".3f"),  # medians (nomj.metrics)
                    _shown(aggregate("gap_final_m", rs), ".3f"),
                ]
            )
    blocks.append(("h2", "Settings"))
    blocks.append(("table", header, table))
    if any(r.get("layout") for r in rows):
        blocks.append(("h2", "Success against layout difficulty"))
        blocks.append(
            (
                "p",
                "Spearman's rank correlation of success (0/1) with each measure of the generated layouts, per controller.",
            )
        )
        blocks.append(("table", ["controller", "n", *DIFFICULTY], difficulty_table(rows, controllers)))
    blocks.append(("h2", "Figures"))
    for path, caption in figures:
        blocks.append(("img", path, caption))
    faults = [r for r in rows if r["termination"] in FAULT_ENDINGS]
    if faults:
        blocks.append(("h2", "Faults"))
        blocks.append(
            (
                "table",
                ["setting", "controller", "seed", "reason"],
                [
                    [r.get("setting", "?"), r["controller"], str(r["seed"]), r.get("fault") or r["termination"]]
                    for r in faults
                ],
            )
        )
    worst = worst_rows(rows, max(videos, 10))
    blocks.append(("h2", "Worst episodes"))
    blocks.append(
        (
            "table",
            ["setting", "controller", "seed", "termination", "score", "gap max m", "video"],
            [
                [
                    r.get("setting", "?"),
                    r["controller"],
                    str(r["seed"]),
                    r["termination"],
                    f"{r['score']:.3f}" if r.get("score") is not None else "-",
                    f"{r['gap_max_m']:.3f}" if r.get("gap_max_m") is not None else "-",
                    ("link", video_links[r["key"]]) if r["key"] in video_links else "-",
                ]
                for r in worst
            ],
        )
    )
    if not videos:
        blocks.append(("p", f"Render them with `nomj report {run_dir} --videos K`."))
    md_path, html_path = run_dir / "report.md", run_dir / "report.html"
    md_path.write_text(_markdown(blocks, run_dir))
    html_path.write_text(_html(blocks))
    return {"markdown": md_path, "html": html_path, "figures": [p for p, _ in figures], "videos": video_links}


def _cell_md(v):
    return f"[video]({v[1]})" if isinstance(v, tuple) else str(v).replace("|", "\\|")


def _markdown(blocks, run_dir: Path) -> str:
    out = []
    for b in blocks:
        if b[0] == "h1":
            out.append(f"# {b[1]}\n")
        elif b[0] == "h2":
            out.append(f"## {b[1]}\n")
        elif b[0] == "p":
            out.append(b[1] + "\n")
        elif b[0] == "table":
            out.append("| " + " | ".join(b[1]) + " |")
            out.append("|" + "---|" * len(b[1]))
            out += ["| " + " | ".join(_cell_md(c) for c in row) + " |" for row in b[2]]
            out.append("")
        elif b[0] == "img":
            out.append(f"![{b[2]}]({Path(b[1]).relative_to(run_dir)})\n")
    return "\n".join(out) + "\n"


def _html(blocks) -> str:
    esc = html.escape
    body = []
    for b in blocks:
        if b[0] in ("h1", "h2"):
            body.append(f"<{b[0]}>{esc(b[1])}</{b[0]}>")
        elif b[0] == "p":
            body.append(f"<p>{esc(b[1])}</p>")
        elif b[0] == "table":
            head = "".join(f"<th>{esc(h)}</th>" for h in b[1])
            rows = "".join(
                "<tr>"
                + "".join(
                    f'<td><a href="{esc(c[1])}">video</a></td>' if isinstance(c, tuple) else f"<td>{esc(str(c))}</td>"
                    for c in row
                )
                + "</tr>"
                for row in b[2]
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif b[0] == "img":
            data = base64.b64encode(Path(b[1]).read_bytes()).decode()
            body.append(
                f'<figure><img src="data:image/png;base64,{data}" alt="{esc(b[2])}">'
                f"<figcaption>{esc(b[2])}</figcaption></figure>"
            )
    style = (
        "body{font-family:sans-serif;max-width:1500px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:2px 6px}"
        "img{max-width:100%}figure{margin:1em 0}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>nomj report</title><style>{style}</style>"
        f"</head><body>{''.join(body)}</body></html>\n"
    )
