"""Headless rendering of episodes: GL backend selection, overlays, mp4/gif video.

Backend selection must happen before mujoco's GL layer is imported (mujoco reads ``MUJOCO_GL``
once, at ``import mujoco``). :func:`select_gl_backend` therefore

1. respects a user's ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) when set;
2. otherwise probes EGL, then OSMesa, each in a short subprocess that creates a real context, and
   exports the first that works (OSMesa also needs ``PYOPENGL_PLATFORM=osmesa``);
3. raises :class:`RenderBackendError` listing what was tried, why each failed, and what to
   install, when none works.

On a machine without a GPU, Mesa's EGL renders on the CPU (Debian packages ``libegl1`` and
``libgl1-mesa-dri``); OSMesa needs ``libosmesa6``.

Renderers are closed deterministically (:class:`EpisodeRenderer` is a context manager): an
OSMesa context left to the garbage collector prints tracebacks at interpreter exit.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CANDIDATES = ("egl", "osmesa")
INSTALL_HINTS = {
    "egl": "Mesa EGL: apt-get install libegl1 libgl1-mesa-dri (renders on the CPU without a GPU)",
    "osmesa": "OSMesa: apt-get install libosmesa6",
    "glfw": "GLFW needs a display (X11/Wayland); on a headless machine use egl or osmesa",
    "glx": "GLX needs an X display; on a headless machine use egl or osmesa",
}
_PROBE = "import mujoco\nctx = mujoco.GLContext(16, 16)\nctx.make_current()\nctx.free()\n"


class RenderBackendError(RuntimeError):
    """No OpenGL backend could create a context."""


#: values of MUJOCO_GL that mujoco accepts on Linux (anything else makes ``import mujoco`` raise)
VALID_MUJOCO_GL = (
    "",
    "egl",
    "osmesa",
    "glfw",
    "glx",
    "enable",
    "enabled",
    "on",
    "true",
    "1",
    "disable",
    "disabled",
    "off",
    "false",
    "0",
)
_REJECTED_GL: str | None = None
_REJECTED_REASON = ""


def sanitize_mujoco_gl() -> str | None:
    """Before anything imports mujoco: remove a ``MUJOCO_GL`` that would break ``import mujoco``
    (a value mujoco rejects, or a backend whose libraries are missing: mujoco loads the backend at
    import), so that work without video runs; :func:`select_gl_backend` then reports it with the
    install hints. A set backend is probed once in a subprocess. Returns the rejected value."""
    global _REJECTED_GL, _REJECTED_REASON
    value = os.environ.get("MUJOCO_GL")
    if value is None or "mujoco" in sys.modules:
        return _REJECTED_GL
    v = value.strip().lower()
    if v not in VALID_MUJOCO_GL:
        _REJECTED_GL, _REJECTED_REASON = value, "not a GL backend mujoco knows"
    elif v in ("egl", "osmesa", "glfw", "glx"):
        reason = probe_backend(v)
        if reason is not None:
            _REJECTED_GL, _REJECTED_REASON = value, f"it cannot create a context ({reason})"
    if _REJECTED_GL is not None:
        del os.environ["MUJOCO_GL"]
        if os.environ.get("PYOPENGL_PLATFORM", "").lower() == v:
            del os.environ["PYOPENGL_PLATFORM"]
    return _REJECTED_GL


def _hints(backends) -> list[str]:
    return [f"    install: {INSTALL_HINTS[b]}" for b in backends if b in INSTALL_HINTS]


def _env_for(backend: str) -> dict:
    env = {"MUJOCO_GL": backend}
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    return env


def probe_backend(backend: str, timeout: float = 60.0) -> str | None:
    """Try a backend in a subprocess; None if it works, else the reason it failed."""
    env = {**os.environ, **_env_for(backend)}
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f} s"
    if out.returncode == 0:
        return None
    lines = [ln for ln in (out.stderr or out.stdout).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {out.returncode}"


def select_gl_backend(candidates=None) -> str:
    """Choose and export the GL backend (see module docstring). Returns its name.

    Args:
        candidates: backends to try in order (default ``NOMJ_GL_CANDIDATES`` or egl, osmesa).

    Raises:
        RenderBackendError: none works; the message lists each attempt and what to install.
    """
    if _REJECTED_GL is not None:
        raise RenderBackendError(
            "\n".join(
                [
                    f"MUJOCO_GL={_REJECTED_GL!r} (set by you): {_REJECTED_REASON}; the headless backends are egl and "
                    "osmesa (unset MUJOCO_GL and nomj picks the first that works):",
                    *_hints(CANDIDATES),
                    "Or run without video (--no-video).",
                ]
            )
        )
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if "mujoco" in sys.modules:
        from mujoco.rendering.classic import gl_context

        imported_with = getattr(gl_context, "_MUJOCO_GL", "")
        if imported_with in CANDIDATES + ("glfw", "glx"):
            return imported_with
        if not chosen:  # mujoco bound GLFW (it needs a display): bind a headless backend instead
            return _rebind_headless(candidates)
    if chosen:
        if chosen in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
            if "mujoco" not in sys.modules:  # a user's choice that cannot work: say so, with the hint
                reason = probe_backend(chosen)
                if reason is not None:
                    raise RenderBackendError(
                        "\n".join(
                            [
                                f"MUJOCO_GL={chosen} (set by you) cannot create a context: {reason}",
                                *_hints([chosen]),
                                "Unset MUJOCO_GL to let nomj try egl then osmesa, or run without video (--no-video).",
                            ]
                        )
                    )
        return chosen
    if candidates is None:
        env_list = os.environ.get("NOMJ_GL_CANDIDATES", "")
        candidates = tuple(c.strip() for c in env_list.split(",") if c.strip()) or CANDIDATES
    tried = []
    for backend in candidates:
        reason = probe_backend(backend)
        if reason is None:
            os.environ.update(_env_for(backend))
            return backend
        tried.append((backend, reason))
    lines = ["no OpenGL backend could create a headless context; tried:"]
    for backend, reason in tried:
        lines.append(f"  MUJOCO_GL={backend}: {reason}")
        if backend in INSTALL_HINTS:
            lines.append(f"    install: {INSTALL_HINTS[backend]}")
    lines.append("Set MUJOCO_GL to force a backend, or run without video (--no-video).")
    raise RenderBackendError("\n".join(lines))


def _rebind_headless(candidates=None) -> str:
    """mujoco was imported with ``MUJOCO_GL`` unset, so its renderer would open a GLFW window: probe
    the headless backends as :func:`select_gl_backend` does and bind the first that works as the
    context class mujoco's ``Renderer`` creates (it looks ``gl_context.GLContext`` up per renderer).
    PyOpenGL reads ``PYOPENGL_PLATFORM`` at its first import, so this works while nothing has imported
    it yet; otherwise the message says to set ``MUJOCO_GL`` before importing mujoco."""
    import importlib

    from mujoco.rendering.classic import gl_context

    if candidates is None:
        env_list = os.environ.get("NOMJ_GL_CANDIDATES", "")
        candidates = tuple(c.strip() for c in env_list.split(",") if c.strip()) or CANDIDATES
    tried = []
    for backend in candidates:
        if "OpenGL" in sys.modules and os.environ.get("PYOPENGL_PLATFORM", "") != backend:
            tried.append((backend, "PyOpenGL was already imported for another platform"))
            continue
        reason = probe_backend(backend)
        if reason is None:
            os.environ.update(_env_for(backend))
            gl_context.GLContext = importlib.import_module(f"mujoco.{backend}").GLContext
            gl_context._MUJOCO_GL = backend
            return backend
        tried.append((backend, reason))
    lines = ["mujoco was imported before nomj chose a GL backend (MUJOCO_GL unset), and no headless backend binds:"]
    lines += [f"  MUJOCO_GL={b}: {r}" for b, r in tried]
    lines.append("Set MUJOCO_GL=egl (or osmesa) before importing mujoco, or run without video (--no-video).")
    raise RenderBackendError("\n".join(lines))


# --------------------------------------------------------------------------------------------
# Overlays and the renderer
# --------------------------------------------------------------------------------------------
COLORS = {
    "path": (0.05, 0.25, 0.95, 1.0),  # executed path: solid blue
    "plan": (0.0, 0.85, 0.95, 1.0),  # current MPC prediction: dashed cyan
    "sensing": (0.55, 0.75, 1.0, 0.35),  # sensing range: light blue
    "target": (0.1, 0.75, 0.2, 0.9),  # target: green
    "start": (1.0, 0.55, 0.0, 0.9),  # start: orange
    "active": (0.85, 0.15, 0.15, 1.0),  # influential pedestrians: red
    "inactive": (1.0, 0.7, 0.8, 1.0),  # no longer influential: pink
    "unseen": (0.45, 0.45, 0.5, 1.0),  # not yet detected: dark grey
}


class EpisodeRenderer:
    """Render frames of a scene with nomj's overlays. Use as a context manager.

    Args:
        scene: a :class:`~nomj.sim.scene.Scene`.
        width, height: frame size in pixels.
        camera: camera name (``"top"`` or ``"chase"``).
    """

    def __init__(self, scene, width: int = 640, height: int = 480, camera: str = "top"):
        select_gl_backend()
        import mujoco

        self.mujoco = mujoco
        self.scene = scene
        self.backend = os.environ.get("MUJOCO_GL", "")
        model = scene.model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.renderer = mujoco.Renderer(model, height, width, max_geom=20000)
        self.data = mujoco.MjData(model)
        self.camera = camera
        # the robot's geoms live in group 3 (scenes/robot.xml), which MuJoCo hides by default
        self.option = mujoco.MjvOption()
        self.option.geomgroup[3] = 1
        self._closed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if not self._closed:
            self.renderer.close()
            self._closed = True

    def __del__(self):  # last resort; close() is the contract
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # ---- overlay primitives ---------------------------------------------------------------
    def _add(self, kind, size, pos, rgba, mat=None):
        scn = self.renderer.scene
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        self.mujoco.mjv_initGeom(
            g,
            kind,
            np.asarray(size, float),
            np.asarray(pos, float),
            np.eye(3).ravel() if mat is None else mat,
            np.asarray(rgba, np.float32),
        )
        g.category = self.mujoco.mjtCatBit.mjCAT_DECOR
        scn.ngeom += 1
        return g

    def _segment(self, a, b, width, rgba):
        # GL lines (width in pixels) cost next to nothing to draw; capsules per segment made
        # frames 5x slower once the path had a few hundred segments
        g = self._add(self.mujoco.mjtGeom.mjGEOM_LINE, [width, 0, 0], a, rgba)
        if g is not None:
            self.mujoco.mjv_connector(
                g, self.mujoco.mjtGeom.mjGEOM_LINE, width, np.asarray(a, float), np.asarray(b, float)
            )

    def polyline(self, points_xy, rgba, width=3.0, z=0.02, dashed=False, max_segments=300):
        pts = np.asarray(points_xy, float)
        if len(pts) < 2:
            return
        stride = max(1, len(pts) // max_segments)
        pts = pts[::stride] if stride > 1 else pts
        for i in range(len(pts) - 1):
            if dashed and i % 2:
                continue
            a = np.array([pts[i, 0], pts[i, 1], z])
            b = np.array([pts[i + 1, 0], pts[i + 1, 1], z])
            if np.linalg.norm(b - a) > 1e-6:
                self._segment(a, b, width, rgba)

    def disc(self, center_xy, radius, rgba, z=0.005, height=0.005):
        self._add(self.mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, height, 0], [center_xy[0], center_xy[1], z], rgba)

    def ring(self, center_xy, radius, rgba, width=2.0, z=0.03, segments=48, square=False):
        if square:  # the ‖·‖∞ sensing region is a square of half-width R
            c = np.asarray(center_xy)
            corners = c + radius * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]])
            self.polyline(corners, rgba, width, z)
            return
        ang = np.linspace(0, 2 * np.pi, segments + 1)
        self.polyline(
            np.stack([center_xy[0] + radius * np.cos(ang), center_xy[1] + radius * np.sin(ang)], 1), rgba, width, z
        )

    def color_pedestrians(self, states: dict[int, str]):
        """Recolour pedestrian geoms in the scene by state ('active', 'inactive', 'unseen')."""
        ids = {g: j for j, g in enumerate(self.scene.pedestrian_geoms)}
        scn = self.renderer.scene
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == self.mujoco.mjtObj.mjOBJ_GEOM and g.objid in ids:
                state = states.get(ids[g.objid])
                if state:
                    g.rgba[:] = COLORS[state]

    # ---- frames -----------------------------------------------------------------------------
    def frame(
        self,
        qpos,
        path_xy=(),
        plan_xy=(),
        target_xy=None,
        start_xy=None,
        sensing_radius=None,
        pedestrians=None,
        pedestrian_states=None,
        sensing_square=True,
    ) -> np.ndarray:
        """One RGB frame for robot configuration ``qpos`` with overlays (positions in meters)."""
        m, d = self.scene.model, self.data
        d.qpos[:] = qpos
        if pedestrians is not None:
            for j, mocap in enumerate(self.scene.pedestrian_mocap):
                d.mocap_pos[mocap, :2] = pedestrians[j]
        self.mujoco.mj_forward(m, d)
        self.renderer.update_scene(d, camera=self.camera, scene_option=self.option)
        if pedestrian_states:
            self.color_pedestrians(pedestrian_states)
            for j, state in pedestrian_states.items():  # a red ring marks a pedestrian the robot sees now
                if state == "active" and pedestrians is not None and j < len(pedestrians):
                    self.ring(pedestrians[j], self.scene.pedestrian_radii[j] + 0.25, COLORS["active"], width=4.0)
        if start_xy is not None:
            self.disc(start_xy, 0.2, COLORS["start"])
        if target_xy is not None:
            self.disc(target_xy, 0.25, COLORS["target"])
        if sensing_radius:
            self.ring(qpos[:2], sensing_radius, COLORS["sensing"], square=sensing_square)
        yaw = _yaw(qpos[3:7])
        self.polyline([qpos[:2], qpos[:2] + 0.6 * np.array([np.cos(yaw), np.sin(yaw)])], COLORS["start"], 6.0, z=0.3)
        self.polyline(path_xy, COLORS["path"], 4.0)
        self.polyline(plan_xy, COLORS["plan"], 3.0, z=0.03, dashed=True)
        return self.renderer.render()


def write_video(frames, path, fps: int) -> Path:
    """mp4 (imageio-ffmpeg, H.264) or gif, by the file suffix."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        import imageio.v3 as iio

        iio.imwrite(path, np.stack(frames), duration=1000.0 / fps, loop=0)
    elif path.suffix == ".mp4":
        with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=16) as w:
            for f in frames:
                w.append_data(f)
    else:
        raise ValueError(f"video: unsupported format {path.suffix!r}; use .mp4 or .gif")
    return path


def render_episode(
    scene,
    records,
    plans,
    path,
    fps: int = 20,
    speed: float = 4.0,
    width: int = 640,
    height: int = 480,
    camera: str = "top",
    sensing_radius=None,
    progress: bool = True,
) -> dict:
    """Render a recorded episode to a video with the overlays of the paper's MPC figure.

    Args:
        scene: the episode's scene (rebuilt from its task).
        records: per-control-step records (``episode.jsonl`` steps).
        plans: plans with the time they were made (``episode.jsonl`` plans).
        path: ``.mp4`` or ``.gif``.
        fps: video frame rate.
        speed: simulated seconds per video second.
        sensing_radius: radius (m) of the sensing overlay, or None.
        progress: show a progress bar.

    Returns:
        ``{"frames", "render_fps", "backend", "path"}``.
    """
    from tqdm import tqdm

    if not records:
        raise ValueError("records: the episode has no recorded steps to render")
    units = scene.units
    L = units.length
    times = np.array([r["t"] for r in records])
    frame_times = np.arange(0.0, times[-1] + 1e-9, speed / fps)
    idx = np.minimum(np.searchsorted(times, frame_times), len(records) - 1)
    plan_times = np.array([p["t"] for p in plans]) if plans else np.array([])
    from nomj.sim.scene import task_geometry

    walls, bumps, x0, target = task_geometry(scene.task)
    xy = np.array([r["qpos"][scene.root_qpos : scene.root_qpos + 2] for r in records])
    frames = []
    t0 = time.perf_counter()
    with EpisodeRenderer(scene, width, height, camera) as er:
        for i in tqdm(idx, desc="render", unit="frame", disable=not progress, leave=False):
            r = records[i]
            plan_xy = ()
            if len(plan_times):
                k = int(np.searchsorted(plan_times, r["t"], side="right") - 1)
                if k >= 0:
                    plan_xy = np.asarray(plans[k]["states"])[:, :2] * L
            ped_states = None
            if scene.pedestrian_geoms and "detections" in r and r["detections"]:
                ped_states = {int(j): s for j, s in r["detections"].get("states", {}).items()}
            frames.append(
                er.frame(
                    r["qpos"],
                    path_xy=xy[: i + 1],
                    plan_xy=plan_xy,
                    target_xy=target[:2] * L,
                    start_xy=x0[:2] * L,
                    sensing_radius=sensing_radius,
                    pedestrians=r.get("pedestrians"),
                    pedestrian_states=ped_states,
                )
            )
        backend = er.backend
    render_s = time.perf_counter() - t0
    write_video(frames, path, fps)
    return {
        "frames": len(frames),
        "render_fps": len(frames) / render_s if render_s > 0 else None,
        "backend": backend,
        "path": str(path),
    }


def _yaw(quat) -> float:
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
