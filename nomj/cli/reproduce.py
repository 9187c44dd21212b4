"""``nomj reproduce``: regenerate an experiment of the paper."""

from __future__ import annotations

from nomj.cli.common import int_in, writable_dir


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="regenerate an experiment of the paper: figures, claims and verdicts")
    p.add_argument("experiment", nargs="?", default=None, help="experiment name (see --list)")
    p.add_argument("--list", action="store_true", help="name the experiments, with their default wall time")
    p.add_argument("--full", action="store_true", help="the paper's sizes (where an experiment has them)")
    p.add_argument("--out", default=None, help="output folder (default runs/reproduce/EXPERIMENT)")
    p.add_argument(
        "--tasks",
        type=int_in(1, 100_000),
        default=None,
        help="held-out instances per setting (default: the experiment's size)",
    )
    p.add_argument(
        "--steps",
        type=int_in(1, 10_000_000),
        default=None,
        help="optimizer steps per training (default: the experiment's CPU size; --full: the paper's)",
    )
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args) -> int:
    import torch

    from nomj.eval.reproduce.experiments import listing, reproduce

    if args.list or not args.experiment:
        print(listing())
        return 0
    torch.set_num_threads(1)
    if args.out:
        writable_dir(args.out, "out")
    res = reproduce(args.experiment, out_dir=args.out, full=args.full, n_tasks=args.tasks, steps=args.steps)
    print((res["out"] / "results.md").read_text())
    print(f"wrote {res['out']}/results.md, results.json and {len(res['figures'])} figures")
    return 0
