"""``nomj report``: report.md + report.html with figures of a sweep folder."""

from __future__ import annotations

from nomj.cli.common import int_in


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="report.md + report.html with figures of a sweep folder (nomj stress / eval)"
    )
    p.add_argument("run_dir")
    p.add_argument("--videos", type=int_in(0, 1000), default=0, help="render the K worst episodes and link them")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    if args.videos:  # before anything imports mujoco
        from nomj.render import select_gl_backend

        select_gl_backend()
    from nomj.eval.board.report import build

    if args.videos < 0:
        raise ValueError(f"videos: must be >= 0, got {args.videos}")
    info = build(args.run_dir, videos=args.videos, progress=not args.quiet)
    print(
        f"wrote {info['markdown']} and {info['html']} ({len(info['figures'])} figures"
        + (f", {len(info['videos'])} videos" if info["videos"] else "")
        + ")"
    )
    return 0
