"""``nomj dataset``: a family's sampled tasks solved by multi-start IPOPT."""

from __future__ import annotations

import argparse

from nomj.cli.common import int_in, key_values


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "dataset", help="solve a family's sampled tasks with multi-start IPOPT (a teacher for train)"
    )
    p.add_argument("family", help="family id (see `nomj families`)")
    p.add_argument("--n", type=int_in(1), default=2000, help="number of tasks (default 2000)")
    p.add_argument("--seed", type=int_in(0), default=12345, help="task seed (default 12345, apart from training seeds)")
    p.add_argument("--multistart", type=int_in(1, 64), default=4, help="IPOPT starts per task, best kept (default 4)")
    p.add_argument("--workers", type=int_in(1, 512), default=1, help="solver processes (default 1)")
    p.add_argument(
        "--set", nargs="*", action="extend", metavar="KEY=VALUE", help="override problem config fields (repeatable)"
    )
    p.add_argument("--out", default=None, help="output .npz (default runs/data/FAMILY.npz)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")
    p.set_defaults(func=cmd_dataset)


def cmd_dataset(args) -> int:
    from nomj.dataset import solve_dataset
    from nomj.problems import make

    problem = make(args.family, **key_values(args.set, "--set"))
    out = args.out or f"runs/data/{problem.family_id}.npz"
    path = solve_dataset(
        problem, args.n, out, seed=args.seed, multistart=args.multistart, workers=args.workers, progress=args.progress
    )
    print(f"wrote {path}")
    return 0
