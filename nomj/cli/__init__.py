"""The ``nomj`` command line: small subcommands, each a thin layer over the library.

One module a command (``nomj.cli.episode``, ``nomj.cli.bench``, ...), each with ``add_parser(subparsers)``
(its flags) beside its handler; :mod:`nomj.cli.common` holds what they share. Here: the parser that
assembles them, and :func:`main` with the error handling every command shares."""

from __future__ import annotations

import argparse
import sys

from nomj.cli import (
    bench,
    checkpoint,
    compute,
    dataset,
    episode,
    families,
    leaderboard,
    record_views,
    render,
    report,
    reproduce,
    stress,
    suite,
    train,
    train_rl,
)
from nomj.cli import eval as eval_
from nomj.cli.common import CONTROLLER_HELP, add_dataclass_args, split_controllers

__all__ = ["CONTROLLER_HELP", "add_dataclass_args", "build_parser", "main", "split_controllers"]

#: the commands, in the order ``nomj --help`` lists them
COMMANDS = (
    families,
    train,
    train_rl,
    dataset,
    record_views,
    bench,
    episode,
    eval_,
    stress,
    leaderboard,
    suite,
    compute,
    report,
    reproduce,
    checkpoint,
    render,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nomj", description="nomj: learned solution operators for optimal control, executed in MuJoCo."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors too")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv=None) -> int:
    from nomj.render import RenderBackendError, sanitize_mujoco_gl

    sanitize_mujoco_gl()  # before anything imports mujoco: a bad MUJOCO_GL must not break --no-video
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "family_config", None):
        args.config = True
    try:
        return args.func(args)
    except BrokenPipeError:  # `nomj families | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:  # a command without its own (the sweeps say where their rows are)
        if args.debug:
            raise
        print(f"nomj {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, RenderBackendError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        # bad input, a missing file or a missing system package: one clear message, exit 2; tracebacks
        # are for bugs (and with --debug)
        if args.debug:
            raise
        text = str(exc) if not isinstance(exc, OSError) else f"{exc.strerror or exc}: {exc.filename}"
        print(f"nomj {args.command}: error: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
