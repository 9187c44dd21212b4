"""``nomj leaderboard``: every controller on the same seeded episodes of the frozen suites, ranked
(and the board flags ``nomj suite run`` shares)."""

from __future__ import annotations

import sys

from nomj.cli.common import (
    CONTROLLER_HELP,
    add_sweep_args,
    inline_threads,
    int_in,
    interrupted,
    spec_range,
    split_controllers,
    sweep_options,
    verdict,
)
from nomj.compute import COMPUTE_MODES
from nomj.config import stamped_dir


def board_args(p) -> None:
    """The flags of a board (``nomj leaderboard``, ``nomj suite run``); the spec's fields (--max-time,
    --compute-scale) take the spec's bounds, ``EpisodeSpec.RANGES``."""
    p.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers (default: every one nomj registers): " + CONTROLLER_HELP,
    )
    p.add_argument("--episodes", type=int_in(1), default=30, help="seeds per (controller, suite) (default 30)")
    p.add_argument(
        "--split",
        choices=("test", "selection", "train"),
        default="test",
        help="which of the suite's seeds (default test: report there; choose settings on selection)",
    )
    p.add_argument("--seed", type=int_in(0), default=None, help="first seed, inside the split (default: its first)")
    p.add_argument(
        "--max-time", type=spec_range("max_time"), default=0.0, help="fixed time limit, s (default: nomj eval's)"
    )
    p.add_argument(
        "--compute",
        choices=COMPUTE_MODES,
        default="free",
        help="what thinking costs the robot (default free: the world waits; modelled: the calibrated, "
        "deterministic cost of each call; measured: its wall time)",
    )
    p.add_argument(
        "--compute-scale", type=spec_range("compute_scale"), default=1.0, help="the cost x this (10: an embedded board)"
    )
    p.add_argument(
        "--compute-calibration",
        default="",
        help="modelled: the calibration file (default: the one nomj ships; a user's controller needs its own, "
        "`nomj compute calibrate --controllers REF --out FILE`)",
    )
    p.add_argument("--out", default=None, help="sweep folder (default runs/leaderboard/<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_sweep_args(p)


def add_parser(subparsers) -> None:
    from nomj.eval.board.suites import DEFAULT_SUITES

    p = subparsers.add_parser(
        "leaderboard", help="every controller on the same seeded episodes of the frozen suites, ranked"
    )
    board_args(p)
    p.add_argument(
        "--suites",
        "--scenarios",
        dest="suites",
        default=None,
        help="comma-separated suites (default: " + ", ".join(DEFAULT_SUITES) + "; every suite: nomj suite list)",
    )
    p.add_argument("--list", action="store_true", help="print the suites, then exit")
    p.set_defaults(func=cmd_leaderboard)


def cmd_leaderboard(args) -> int:
    """``nomj leaderboard``, and ``nomj suite run`` (a one-suite board: ``args.suite``)."""
    from nomj.controllers.registry import names
    from nomj.eval.board.leaderboard import markdown_table, run_board
    from nomj.eval.board.suites import DEFAULT_SUITES, SUITES

    if getattr(args, "list", False):
        for name, suite in SUITES.items():
            print(f"{name:18s} {suite.summary}")
        return 0
    inline_threads(args, 1)
    controllers = split_controllers(args.controllers) if args.controllers is not None else names()
    if getattr(args, "suite", None):
        scenarios = [args.suite]
    else:  # given empty (--suites ""), the list is empty: run_board refuses it
        text = args.suites if args.suites is not None else ",".join(DEFAULT_SUITES)
        scenarios = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in scenarios if s not in SUITES]
    if unknown:
        raise ValueError(f"suites: unknown {', '.join(unknown)}; valid: {', '.join(SUITES)} (nomj suite list)")
    board = "suite" if getattr(args, "suite", None) else "leaderboard"
    out_dir = stamped_dir(args.out, board)
    try:
        info = run_board(
            controllers,
            scenarios,
            args.episodes,
            args.seed,
            out_dir,
            max_time=args.max_time,
            argv="nomj " + " ".join(sys.argv[1:]),
            progress=not args.quiet,
            split=args.split,
            compute=args.compute,
            compute_scale=args.compute_scale,
            compute_calibration=args.compute_calibration,
            **sweep_options(args),
        )
    except KeyboardInterrupt:
        return interrupted(out_dir)
    print(markdown_table(info["result"], scenarios))
    print(f"wrote {info['markdown']}, {info['html']}, results.json, pareto.png")
    return verdict(args, faults=info["faults"])
