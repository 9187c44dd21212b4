"""Headless rendering: real GL context, overlays, video files, backend errors."""

import os
import subprocess
import sys

import numpy as np
import pytest

from nomj.controllers.open_loop import OpenLoop
from nomj.plan import Plan
from nomj.problems import UNICYCLE, DeliveryTask, Wall
from nomj.sim.driver import run_episode
from nomj.sim.runfolder import write_run
from nomj.sim.scene import build_scene
from nomj.sim.simulation import EpisodeConfig


def _episode():
    x0 = (0.2, 0.3, 0.3, 0.0)
    u = np.zeros((40, 2))
    u[:10, 1] = 2.0
    u[10:25, 0] = 0.8
    plan = Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, 1 / 40), horizon=1.0)
    task = DeliveryTask(x0, (0.9, 0.9, 0.0, 0.0), (Wall(0.6, 0.63, 0.05, 0.2),))
    scene = build_scene(task)
    res = run_episode(scene, OpenLoop(plan=plan), config=EpisodeConfig(max_time=15.0))
    return scene, res, task


def _blue_pixels(img):
    r, g, b = img[..., 0].astype(int), img[..., 1].astype(int), img[..., 2].astype(int)
    return int(((b > 150) & (r < 90) & (b - g > 60)).sum())


def test_frames_differ_and_show_the_path_overlay(gl_backend):
    from nomj.render import EpisodeRenderer

    scene, res, _ = _episode()
    xy = np.array([r["qpos"][:2] for r in res.records])
    with EpisodeRenderer(scene, 320, 240) as er:
        first = er.frame(res.records[0]["qpos"])
        last_plain = er.frame(res.records[-1]["qpos"])
        last = er.frame(res.records[-1]["qpos"], path_xy=xy)
    assert first.shape == (240, 320, 3) and first.std() > 5  # not a blank image
    assert np.abs(first.astype(int) - last_plain.astype(int)).sum() > 1000  # the robot moved
    assert _blue_pixels(last) > 50 + _blue_pixels(last_plain)  # the executed path is drawn in blue


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_render_episode_writes_a_real_video(gl_backend, tmp_path, suffix):
    import imageio.v3 as iio

    from nomj.render import render_episode

    scene, res, _ = _episode()
    info = render_episode(
        scene,
        res.records,
        res.plans,
        tmp_path / f"v{suffix}",
        fps=10,
        speed=10.0,
        width=320,
        height=240,
        progress=False,
    )
    frames = iio.imread(tmp_path / f"v{suffix}", index=None)
    assert len(frames) == info["frames"] >= 10
    assert frames.shape[1:3] == (240, 320) and info["backend"] == gl_backend


def test_nomj_render_rerenders_a_recorded_run(gl_backend, tmp_path):
    scene, res, task = _episode()
    run_dir = write_run(tmp_path / "run", res, task, {"units": {"length": 10.0, "time": 20.0}})
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "nomj",
            "render",
            str(run_dir),
            "--fps",
            "5",
            "--speed",
            "20",
            "--width",
            "160",
            "--height",
            "120",
            "--out",
            str(tmp_path / "again.gif"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "again.gif").stat().st_size > 1000 and "MUJOCO_GL=" in out.stdout


def test_unavailable_backend_is_a_clear_error():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env["NOMJ_GL_CANDIDATES"] = "egl"
    env["MUJOCO_EGL_DEVICE_ID"] = "99"  # a device this machine does not have: EGL really fails
    code = "from nomj.render import select_gl_backend; select_gl_backend()"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "RenderBackendError" in out.stderr and "MUJOCO_GL=egl: RuntimeError" in out.stderr
    assert "install: Mesa EGL" in out.stderr and "--no-video" in out.stderr


def test_rendering_works_when_mujoco_was_imported_first(gl_backend, tmp_path):
    """Importing nomj.sim (and so mujoco) before nomj chooses a GL backend binds GLFW, which needs a
    display: nomj then binds a headless backend itself instead of failing."""
    import os
    import subprocess
    import sys

    code = (
        "import nomj.sim.simulation, mujoco\n"
        "from nomj.eval.episode.spec import EpisodeSpec\n"
        "from nomj.eval.episode.runner import run\n"
        f"r = run(EpisodeSpec(seed=3, max_time=1.0, fps=5), out_root={str(tmp_path)!r}, progress=False)\n"
        "print(r.metrics['video']['frames'], r.metrics['video']['backend'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    frames, backend = out.stdout.split()[-2:]
    assert int(frames) >= 1 and backend in ("egl", "osmesa")
