"""``nomj stress``: plans under physics mismatch, as a sweep, its rows and a report."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from nomj.cli.common import (
    CONTROLLER_HELP,
    add_dataclass_args,
    add_sweep_args,
    dataclass_from_args,
    inline_threads,
    int_in,
    interrupted,
    split_controllers,
    sweep_options,
    verdict,
)
from nomj.config import stamped_dir

_STRESS_SKIP = ("controller", "video", "fps", "speed", "width", "height", "camera")


def add_parser(subparsers) -> None:
    from nomj.eval.episode.spec import EpisodeSpec

    p = subparsers.add_parser("stress", help="stress-test plans under physics mismatch: a sweep, its rows and a report")
    p.add_argument("--list", action="store_true", help="print the axes, their levels and the presets, then exit")
    p.add_argument(
        "--preset",
        default=None,
        help="easy, medium or hard: each axis alone up to the preset's level, then the presets combined up to it",
    )
    p.add_argument("--axes", default="all", help="comma-separated axes (default: all; see --list)")
    p.add_argument("--grid", default=None, metavar="A,B", help="also every pair of levels of two axes (a heat map)")
    p.add_argument(
        "--controllers",
        default="no-mpc,open-loop",
        help="comma-separated controllers run on the same (task, physics, seed) (default: no-mpc,open-loop; "
        "nlp-mpc takes ~1 min an episode): " + CONTROLLER_HELP,
    )
    p.add_argument("--episodes", type=int_in(1), default=30, help="seeds per setting, from --seed (default 30)")
    p.add_argument("--out", default=None, help="sweep folder (default runs/stress/<name>-<time>)")
    p.add_argument(
        "--report",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write report.md/report.html when done (default)",
    )
    p.add_argument("--videos", type=int_in(0, 1000), default=0, help="render the K worst episodes into the report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_sweep_args(p)
    add_dataclass_args(p, EpisodeSpec, skip=_STRESS_SKIP)
    for action in p._actions:  # seeds apart from those anything was tuned on (0-15, 1000-1029, 4000-4049)
        if action.dest == "seed":
            action.default, action.help = 7000, "first task seed; seeds SEED..SEED+episodes-1 (default: 7000)"
    p.set_defaults(func=cmd_stress, video=False)


def cmd_stress(args) -> int:
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import run_sweep
    from nomj.eval.sweeps.stress import PRESETS, axes_table, parse_axes, stress_jobs

    if args.videos and args.report:
        from nomj.render import select_gl_backend

        select_gl_backend()
    if args.list:
        print(axes_table())
        print(f"\npresets: {', '.join(PRESETS)} = every axis at its easy / medium / hard level")
        return 0
    inline_threads(args, 1)
    # everything is validated before any work starts: names, values, the folder
    base = dataclasses.replace(dataclass_from_args(EpisodeSpec, args, skip=_STRESS_SKIP), video=False)
    controllers = split_controllers(args.controllers)
    if args.preset and args.preset not in PRESETS:
        raise ValueError(f"preset: must be one of {', '.join(PRESETS)}, got {args.preset!r}")
    axes = parse_axes(args.axes)
    grid = tuple(a.strip() for a in args.grid.split(",")) if args.grid else None
    if grid is not None and len(grid) != 2:
        raise ValueError(f"grid: two comma-separated axes, got {args.grid!r}")
    if args.episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {args.episodes}")
    if args.videos < 0:
        raise ValueError(f"videos: must be >= 0, got {args.videos}")
    seeds = [base.seed + i for i in range(args.episodes)]
    jobs = stress_jobs(base, controllers, seeds, axes=axes, preset=args.preset, grid=grid)
    name = args.preset or ("grid-" + "-".join(grid) if grid else "axes")
    out_dir = stamped_dir(args.out, "stress", name)
    meta = {
        "command": "stress",
        "argv": "nomj " + " ".join(sys.argv[1:]),
        "preset": args.preset,
        "axes": axes,
        "grid": grid,
        "controllers": controllers,
        "seeds": [seeds[0], seeds[-1]],
        "base": dataclasses.asdict(base),
    }
    print(
        f"nomj stress: {len(jobs)} episodes ({len(controllers)} controllers x {len(jobs) // max(len(controllers), 1) // len(seeds)} "
        f"settings x {len(seeds)} seeds) -> {out_dir}"
    )
    try:
        rows = run_sweep(jobs, out_dir, progress=not args.quiet, meta=meta, **sweep_options(args))
    except KeyboardInterrupt:
        return interrupted(out_dir)
    ok = sum(r["success"] for r in rows)
    print(f"{len(rows)} episodes, {ok} reached the goal; rows: {out_dir / 'rows.jsonl'}")
    if args.report:
        from nomj.eval.board.report import build

        info = build(out_dir, videos=args.videos, progress=not args.quiet)
        print(f"wrote {info['markdown']} and {info['html']} ({len(info['figures'])} figures)")
    return verdict(args, rows)
