"""``nomj suite``: the frozen suites: list them, show one, run controllers on one."""

from __future__ import annotations

import json

from nomj.cli.leaderboard import board_args, cmd_leaderboard


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("suite", help="the frozen suites: list, show one, run controllers on one")
    suite_sub = p.add_subparsers(dest="suite_command", required=True, metavar="list|show|run")
    q = suite_sub.add_parser("list", help="the suites and what each one is")
    q.set_defaults(func=cmd_suite_list)
    q = suite_sub.add_parser("show", help="a suite's definition: digest, seed splits, the spec it runs")
    q.add_argument("name")
    q.add_argument("--json", action="store_true", help="the definition as JSON")
    q.set_defaults(func=cmd_suite_show)
    q = suite_sub.add_parser("run", help="controllers on a suite's seeds (a one-suite leaderboard)")
    q.add_argument("suite")
    board_args(q)
    q.set_defaults(func=cmd_leaderboard)


def cmd_suite_list(args) -> int:
    from nomj.eval.board.suites import SUITES

    for name, suite in SUITES.items():
        print(f"{name:18s} {suite.digest()[:12]}  {suite.summary}")
    return 0


def cmd_suite_show(args) -> int:
    from nomj.eval.board.suites import describe, get

    suite = get(args.name)
    if args.json:
        print(json.dumps({**suite.definition(), "digest": suite.digest()}, indent=2))
    else:
        print(describe(suite))
    return 0
