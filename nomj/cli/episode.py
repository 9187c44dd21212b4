"""``nomj episode``: one episode in MuJoCo, its metrics, records and video."""

from __future__ import annotations

from nomj.cli.common import add_dataclass_args, dataclass_from_args, int_in, writable_dir


def add_parser(subparsers) -> None:
    from nomj.eval.episode.spec import EpisodeSpec

    p = subparsers.add_parser("episode", help="simulate one episode in MuJoCo, write metrics, records and a video")
    add_dataclass_args(p, EpisodeSpec)
    p.add_argument("--runs", default="runs", help="parent folder of the run directory (default: runs)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_episode)

    p.add_argument(
        "--threads",
        type=int_in(1, 512),
        default=1,
        help="torch threads (default 1: batch-1 operator inference is fastest single-threaded)",
    )


def cmd_episode(args) -> int:
    import torch

    from nomj.eval.episode.runner import run, summary
    from nomj.eval.episode.spec import EpisodeSpec

    torch.set_num_threads(args.threads)
    spec = dataclass_from_args(EpisodeSpec, args)
    spec.validate()
    writable_dir(args.runs, "runs")
    if spec.video:  # choose the GL backend before anything imports mujoco's GL layer
        from nomj.render import select_gl_backend

        select_gl_backend()
    print(summary(run(spec, out_root=args.runs, progress=not args.quiet)))
    return 0
