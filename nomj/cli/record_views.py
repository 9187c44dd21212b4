"""``nomj record-views``: the local problems a navigation MPC poses in episodes, as a file (``nomj train --views-file``)."""

from __future__ import annotations

import argparse

from nomj.cli.common import int_in, writable_file


def add_parser(subparsers) -> None:
    from nomj.eval.bench.nav import VIEW_SUITES

    p = subparsers.add_parser(
        "record-views",
        help="record the local problems a navigation MPC poses in episodes (training instances: nomj train --views-file)",
    )
    p.add_argument(
        "--controller",
        choices=("nav-no-mpc", "nav-nlp-mpc"),
        default="nav-no-mpc",
        help="whose episodes (default nav-no-mpc: the operator's own views)",
    )
    p.add_argument(
        "--checkpoint",
        default="",
        help="nav-no-mpc's operator: this checkpoint's (default the shipped nav-v1; a fine-tune's parent, to record "
        "the views it was trained on again)",
    )
    p.add_argument(
        "--split",
        choices=("train", "selection"),
        default="train",
        help="the suites' seeds to run (default train; the test split is never recorded)",
    )
    p.add_argument(
        "--first-seed",
        type=int_in(0),
        default=None,
        help="the first seed to run (default the split's first; a later one records other episodes, e.g. a second round)",
    )
    p.add_argument("--views", type=int_in(1), default=20000, help="views to record (default 20000)")
    p.add_argument("--every", type=int_in(1), default=3, help="keep every k-th replan of an episode (default 3)")
    p.add_argument(
        "--suites", default=",".join(VIEW_SUITES), help=f"comma-separated suites (default {','.join(VIEW_SUITES)})"
    )
    p.add_argument("--out", default=None, help="output .jsonl.gz (default runs/views/CONTROLLER-SPLIT.jsonl.gz)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")
    p.set_defaults(func=cmd_record_views)


def cmd_record_views(args) -> int:
    import time

    from nomj.eval.bench.nav import record_views
    from nomj.eval.board.suites import SEEDS, get
    from nomj.views import write_views

    suites = [s.strip() for s in args.suites.split(",") if s.strip()]
    if not suites:
        raise ValueError("suites: name at least one suite")
    for name in suites:
        if not get(name).changes.get("family", "").startswith("delivery"):
            raise ValueError(f"suites: {name} is not a navigation suite (a navigation MPC drives the delivery suites)")
    out = args.out or f"runs/views/{args.controller}-{args.split}.jsonl.gz"
    writable_file(out, "out")
    first, end = SEEDS[args.split]  # every delivery suite splits its seeds alike
    if args.first_seed is not None:
        if not first <= args.first_seed < end:
            raise ValueError(
                f"first_seed: {args.first_seed} is not a {args.split} seed (the {args.split} split is {first}-{end - 1})"
            )
        first = args.first_seed
    meta = {  # before the episodes: nothing recorded is lost to a failure after them
        "controller": args.controller,
        "split": args.split,
        "first_seed": first,
        "suites": suites,
        "every": args.every,
        "checkpoint": _checkpoint(args.controller, args.checkpoint),
    }
    t0 = time.perf_counter()
    views = record_views(
        args.views,
        suites,
        every=args.every,
        first_seed=first,
        progress=args.progress,
        controller=args.controller,
        seed_end=end,
        checkpoint=args.checkpoint,
    )
    write_views(out, views, meta)
    print(f"wrote {len(views)} views to {out} ({time.perf_counter() - t0:.0f} s)")
    return 0


def _checkpoint(controller: str, path: str = "") -> dict | None:
    """The operator whose episodes are recorded (nav-no-mpc's: the file's name and hash), checked before any episode."""
    if controller != "nav-no-mpc":
        if path:
            raise ValueError(f"checkpoint: only nav-no-mpc plans with an operator, not {controller}")
        return None
    from pathlib import Path

    from nomj.checkpoint_arrays import file_hash, shipped_checkpoint

    if path:
        from nomj.training import load_checkpoint

        load_checkpoint(path, family="nav-v1")  # a clear error now, not after the first episode
    chosen = Path(path) if path else shipped_checkpoint("nav-v1")
    return {"path": str(chosen), "sha256": file_hash(chosen)}
