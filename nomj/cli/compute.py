"""``nomj compute``: the calibrated compute models of ``compute = modelled``: fit one, show one."""

from __future__ import annotations

import sys

from nomj.cli.common import CONTROLLER_HELP, float_in, int_in, split_controllers, writable_file


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("compute", help="the calibrated compute models of compute = modelled: fit one, show one")
    csub = p.add_subparsers(dest="compute_command", required=True, metavar="calibrate|show")
    q = csub.add_parser("calibrate", help="time every act call of a few suite episodes and fit each controller's model")
    q.add_argument("--controllers", default=None, help="comma-separated (default: nomj's own): " + CONTROLLER_HELP)
    q.add_argument(
        "--suites", default="walking-v1,crowd-v1", help="comma-separated suites (default walking-v1,crowd-v1)"
    )
    q.add_argument("--episodes", type=int_in(1), default=2, help="seeds per (controller, suite) (default 2)")
    q.add_argument("--split", choices=("selection", "train", "test"), default="selection", help="(default selection)")
    q.add_argument("--max-time", type=float_in(1.0, 3600.0), default=30.0, help="simulated s per episode (default 30)")
    q.add_argument(
        "--out", default=None, help="the file (default: the one nomj ships, nomj/data/compute_calibration.json)"
    )
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_compute_calibrate)
    q = csub.add_parser("show", help="a calibration: its machine, and each controller's model and fit error")
    q.add_argument("path", nargs="?", default=None, help="(default: the shipped calibration)")
    q.set_defaults(func=cmd_compute_show)


def cmd_compute_calibrate(args) -> int:
    import torch

    from nomj.compute import SHIPPED_CALIBRATION
    from nomj.eval.board.calibrate import DEFAULT_CONTROLLERS, calibrate, show

    torch.set_num_threads(1)
    controllers = split_controllers(args.controllers) if args.controllers is not None else list(DEFAULT_CONTROLLERS)
    suites = [s.strip() for s in args.suites.split(",") if s.strip()]
    writable_file(args.out or SHIPPED_CALIBRATION, "out")  # before any episode: their work is not lost
    data = calibrate(
        controllers,
        suites,
        args.episodes,
        args.split,
        args.max_time,
        args.out,
        argv="nomj " + " ".join(sys.argv[1:]),
        progress=not args.quiet,
    )
    print(show(data["path"]))
    return 0


def cmd_compute_show(args) -> int:
    from nomj.eval.board.calibrate import show

    print(show(args.path))
    return 0
