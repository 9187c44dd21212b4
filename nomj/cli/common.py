"""What the ``nomj`` commands share: argument types and helpers, the dataclass flags, the sweep
flags, the timestamped output folder, the exit status of a board."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from nomj.fields import ranged

#: the controllers a --controller flag takes
CONTROLLER_HELP = (
    "open-loop, no-mpc, no-mpc+nlp, nlp-mpc, nav-nlp-mpc, nav-no-mpc, route-pursuit, dwa, mppi, orca, social-force, "
    "a name registered by an installed package (entry-point group "
    "nomj.controllers), or module:attr / path/file.py:attr with parameters as 'module:attr(key=value, ...)' "
    "(docs/controllers.md)"
)


def int_in(lo: int, hi: int | None = None):
    """An argparse type: an integer in [lo, hi] (:func:`nomj.fields.ranged`; argparse names the flag; exit 2)."""
    return ranged("", lo, hi, integer=True)


def float_in(lo: float, hi: float):
    """An argparse type: a finite number in [lo, hi] (:func:`nomj.fields.ranged`)."""
    return ranged("", lo, hi, integer=False)


def spec_range(field: str):
    """An argparse type for a flag that sets the :class:`~nomj.eval.episode.spec.EpisodeSpec` field
    ``field``: its declared range (``EpisodeSpec.RANGES``), checked by the one validator
    (:func:`nomj.fields.ranged`), an integer or a number as the bounds are."""
    from nomj.eval.episode.spec import EpisodeSpec

    r = EpisodeSpec.RANGES[field]
    return ranged(field, r[0], r[1], lo_open=getattr(r, "lo_open", False), hi_open=getattr(r, "hi_open", False))


def parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def key_values(pairs, what: str) -> dict:
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"{what}: expected KEY=VALUE, got {pair!r}")
        k, v = pair.split("=", 1)
        v = parse_value(v)
        out[k] = tuple(v) if isinstance(v, list) else v
    return out


def _nested(f) -> type | None:
    """The dataclass type of a field whose default is a dataclass instance (e.g. ``physics``)."""
    factory = f.default_factory
    return factory if factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory) else None


def add_dataclass_args(parser, cls, prefix: str = "", skip=(), dest_prefix: str = ""):
    """One ``--field`` option per dataclass field, help text from the field's metadata; a field
    holding a dataclass (``EpisodeSpec.physics``) becomes an argument group of its own fields."""
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        sub = _nested(f)
        if sub is not None:
            group = parser.add_argument_group(f"{f.name} ({f.metadata.get('help', '')})")
            add_dataclass_args(group, sub, prefix, dest_prefix=f"{dest_prefix}{f.name}.")
            continue
        default = f.default
        flag = "--" + prefix + f.name.replace("_", "-")
        dest = dest_prefix + f.name
        if isinstance(default, bool):
            parser.add_argument(
                flag, dest=dest, action=argparse.BooleanOptionalAction, default=default, help=f.metadata.get("help", "")
            )
        else:
            kind = type(default) if default is not None else str
            parser.add_argument(
                flag,
                dest=dest,
                type=kind,
                default=default,
                metavar=f.name.upper(),
                help=f"{f.metadata.get('help', '')} (default: {default})".strip(),
            )


def writable_dir(path, field: str) -> Path:
    """Check, before any work, that ``path`` is (or can be made) a folder this process can write."""
    path = Path(path)
    probe = path
    while not probe.exists():  # the nearest existing ancestor decides
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{field}: {str(probe)!r} is a file, not a folder (in {str(path)!r})")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{field}: cannot write to {str(probe)!r} (permission denied)")
    return path


def writable_file(path, field: str, suffixes=None) -> Path:
    """Check, before any work, that the file ``path`` can be written (its folder: :func:`writable_dir`)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{field}: {str(path)!r} is a folder; give a file name")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{field}: {str(path)!r} must end in {' or '.join(suffixes)}")
    writable_dir(path.parent, field)
    return path


def dataclass_from_args(cls, args, skip=(), dest_prefix: str = ""):
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        sub = _nested(f)
        values[f.name] = (
            dataclass_from_args(sub, args, dest_prefix=f"{dest_prefix}{f.name}.")
            if sub
            else getattr(args, dest_prefix + f.name)
        )
    return cls(**values)


def inline_threads(args, n: int) -> None:
    """torch's threads for episodes run in this process (``--workers 0``); a pool's workers set their
    own, and a main process that only dispatches never imports torch (~2 s sooner to its first row)."""
    if getattr(args, "workers", 1) == 0:
        import torch

        torch.set_num_threads(n)


def interrupted(out_dir) -> int:
    rows = out_dir / "rows.jsonl"
    n = sum(1 for _ in open(rows)) if rows.exists() else 0
    print(f"\ninterrupted: {n} finished episodes are in {rows}; run the same command again to resume", file=sys.stderr)
    return 130


def add_sweep_args(p) -> None:
    p.add_argument(
        "--workers",
        type=int_in(0, 512),
        default=os.cpu_count() or 1,
        help="episode processes (default: the number of cores; 0 = in this process)",
    )
    p.add_argument(
        "--backend",
        default="pool",
        choices=["pool", "ray"],
        help="pool: processes of this machine; ray: Ray tasks (pip install 'nomj[ray]')",
    )
    p.add_argument("--address", default=None, help="ray: address of a running cluster (default: start a local one)")
    p.add_argument(
        "--resume",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="skip episodes already in the folder's rows.jsonl (default; --no-resume refuses a "
        "folder that holds a sweep)",
    )


def sweep_options(args) -> dict:
    """The sweep flags of ``add_sweep_args`` as :func:`nomj.eval.sweeps.runner.run_sweep`'s options."""
    return dict(workers=args.workers, backend=args.backend, address=args.address, resume=args.resume)


def split_controllers(refs: str, field: str = "controllers") -> list[str]:
    """A comma-separated controller list of a flag (``field``); an empty one (``""``, ``","``) is an error."""
    from nomj.controllers.registry import split

    out = split(refs)
    if not out:
        raise ValueError(f"{field}: empty list; name at least one controller, got {refs!r}")
    return out


def verdict(args, rows=None, faults=None) -> int:
    """A board's exit status, its rows written: 1 where a controller's every episode ended as a
    fault (a board that measured nothing of it, said on stderr: :func:`nomj.eval.board.report.all_faults`),
    else 0."""
    if faults is None:
        from nomj.eval.board.report import all_faults

        faults = all_faults(rows)
    for line in faults:
        print(f"nomj {args.command}: {line}", file=sys.stderr)
    return 1 if faults else 0


def print_and_write(text: str, report: dict, out) -> int:
    """A benchmark's table to the terminal, its report to ``out`` (strict JSON)."""
    from nomj.jsonio import write_json

    print(text)
    write_json(Path(out), report)
    print(f"\nwrote {out}")
    return 0
