"""``nomj render``: re-render a recorded episode."""

from __future__ import annotations

from nomj.cli.common import spec_range, writable_file


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("render", help="re-render a recorded episode (RUN_DIR from `nomj episode`)")
    p.add_argument("run_dir")
    p.add_argument("--out", default=None, help="video path, .mp4 or .gif (default RUN_DIR/video.mp4)")
    p.add_argument("--fps", type=spec_range("fps"), default=20)
    p.add_argument("--speed", type=spec_range("speed"), default=4.0, help="simulated seconds per video second")
    p.add_argument("--width", type=spec_range("width"), default=640)
    p.add_argument("--height", type=spec_range("height"), default=480)
    p.add_argument("--camera", default="top", choices=["top", "chase"])
    p.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    if args.out:  # before any frame is rendered
        writable_file(args.out, "out", suffixes=(".mp4", ".gif"))
    from nomj.render import select_gl_backend

    select_gl_backend()
    from nomj.eval.episode.runner import rerender

    info = rerender(
        args.run_dir,
        out=args.out,
        fps=args.fps,
        speed=args.speed,
        width=args.width,
        height=args.height,
        camera=args.camera,
    )
    print(
        f"wrote {info['path']}: {info['frames']} frames, rendered at {info['render_fps']:.1f} fps "
        f"via MUJOCO_GL={info['backend']}"
    )
    return 0
