"""``nomj checkpoint``: verify operator checkpoints (content hashes), or stamp old ones."""

from __future__ import annotations

import json
from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("checkpoint", help="verify operator checkpoints (content hashes), or stamp old ones")
    p.add_argument("paths", nargs="+", help="checkpoint files (.pt)")
    p.add_argument(
        "--stamp", action="store_true", help="add the content hashes to checkpoints of an older nomj (weights kept)"
    )
    p.add_argument(
        "--lineage",
        default=None,
        help="a JSON file ({summary, stages: [...]}) written as the checkpoint's lineage in its .json sidecar",
    )
    p.set_defaults(func=cmd_checkpoint)


def cmd_checkpoint(args) -> int:
    from nomj.training import load_checkpoint, stamp_checkpoint

    lineage = None
    if args.lineage:
        lineage = json.loads(Path(args.lineage).read_text())
        if (
            not isinstance(lineage, dict)
            or not isinstance(lineage.get("summary"), str)
            or not isinstance(lineage.get("stages"), list)
        ):
            raise ValueError(f"lineage: {args.lineage} must hold an object with a 'summary' string and a 'stages' list")
    for path in args.paths:
        if args.stamp:
            stamp_checkpoint(path)
        if lineage is not None:
            from nomj.jsonio import write_json

            side = Path(path).with_suffix(Path(path).suffix + ".json")
            write_json(side, {**json.loads(side.read_text()), "lineage": lineage})
        _, _, meta, _ = load_checkpoint(path)
        print(f"{path}: {meta['family']}, weights sha256 {meta['weights_sha256'][:16]}…, verified")
    return 0
