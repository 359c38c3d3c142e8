"""Off-screen rendering of runs with MuJoCo's OpenGL renderer, and mp4 videos through imageio.

The OpenGL backend is off-screen, egl or osmesa: MUJOCO_GL when it names one of them and a test context of it
opens in a subprocess; when MUJOCO_GL is unset or empty, EGL if it works, else OSMesa, else `RenderError`
saying what to install. Any other MUJOCO_GL (glx, glfw, a typing error), or one naming a backend that does not
work here, is a `GlSettingError` naming the variable and the values that work. `check_gl_setting` makes that
check before a run's long work; it imports mujoco only then, because `import mujoco` reads MUJOCO_GL and fails
on a value it does not know (this module imports mujoco where it draws, for the same reason). The context is
created from the chosen backend's own module (`mujoco.egl` / `mujoco.osmesa`), so it does not matter which
backend `import mujoco` picked up earlier in the process.

Frames come from the orthographic top-down camera `top` of the MJCF, refitted to the image's aspect ratio.
Speed: without a GPU both backends rasterise on the CPU (Mesa's llvmpipe), where shadows and multisampling
cost most (640 x 480: about 60 frames/s without either, 30 with 4x multisampling, 7 with shadows as well), so
both are off by default; `eval/bench_render.py` measures it.
Optional overlays: each vehicle's reference path (a thin line in its colour) and the latest broadcast
prediction at the frame's time (dots in its colour).
"""

from __future__ import annotations

import functools
import importlib
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Self

import imageio.v2 as imageio
import numpy as np

from rlcr.core.config import ConfigError
from rlcr.core.errors import RlcrFailure
from rlcr.core.trajectory import interpolate_states
from rlcr.scenario import Scenario
from rlcr.sim.mjcf import vehicle_color

if TYPE_CHECKING:
    import mujoco

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = ("no working off-screen OpenGL: install EGL (Debian: apt-get install libegl1 libegl-mesa0 "
                "libgl1-mesa-dri) or OSMesa (Debian: apt-get install libosmesa6), or set "
                "MUJOCO_GL=egl|osmesa")
_PROBE = ("import sys; from mujoco.{backend} import GLContext; c = GLContext(16, 16); c.make_current(); "
          "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); mujoco.MjrContext(m, 100); "
          "c.free()")


PROBE_TIMEOUT = 60
"""Seconds a test context may take to open in its subprocess (a hung driver must not hang a run)."""


class RenderError(RlcrFailure):
    """Rendering is not possible here; the message says why and what to install."""


class GlSettingError(RenderError):
    """MUJOCO_GL is set to a value rlcr cannot render with here: a setting of the user's, so exit code 2."""

    exit_code = 2


def probe_backend(backend: str) -> str | None:
    """None when an off-screen context of `backend` opens (tested in a fresh subprocess), else the error."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE.format(backend=backend)], env=env,
                              capture_output=True, text=True, timeout=PROBE_TIMEOUT, check=False)
    except subprocess.TimeoutExpired:
        return "timed out"
    if proc.returncode == 0:
        return None
    lines = proc.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit code {proc.returncode}"


def _requested_backend() -> str:
    return os.environ.get("MUJOCO_GL", "").strip().lower()


def _working_values(exclude: str = "") -> str:
    """'set MUJOCO_GL=egl' for the backends that work here (probed), or what to install when none does."""
    working = [b for b in BACKENDS if b != exclude and probe_backend(b) is None]
    if not working:
        return f"no other value works here: {INSTALL_HINT}"
    return f"values that work here: {', '.join(working)} (or unset MUJOCO_GL to choose automatically)"


@functools.lru_cache(maxsize=1)
def gl_backend() -> str:
    """The off-screen backend to use: MUJOCO_GL if it is egl or osmesa and works, else (MUJOCO_GL unset) the
    first that works; GlSettingError for a MUJOCO_GL that does not work, RenderError when none does."""
    requested = _requested_backend()
    if requested and requested not in BACKENDS:
        raise GlSettingError(f"MUJOCO_GL={requested}: rlcr renders videos off-screen, with MUJOCO_GL "
                             f"{' or '.join(BACKENDS)} only; {_working_values()}; or pass --no-video")
    if requested:
        error = probe_backend(requested)
        if error is None:
            return requested
        raise GlSettingError(f"MUJOCO_GL={requested} does not work here ({error}); "
                             f"{_working_values(requested)}")
    errors = {}
    for backend in BACKENDS:
        error = probe_backend(backend)
        if error is None:
            return backend
        errors[backend] = error
    details = "; ".join(f"{b}: {e}" for b, e in errors.items())
    raise RenderError(f"{INSTALL_HINT} ({details})")


def check_gl_setting(video: bool) -> str | None:
    """Check MUJOCO_GL before a run's long work: that `import mujoco` accepts it (the audit and the MuJoCo
    plant need mujoco) and, with `video`, that it names a backend that renders here (returned)."""
    try:
        importlib.import_module("mujoco")
    except RuntimeError as exc:
        if "MUJOCO_GL" not in str(exc):
            raise
        raise GlSettingError(f"MUJOCO_GL={_requested_backend()} is not a value MuJoCo knows; "
                             f"{_working_values()}") from None
    if not video:
        return None
    backend = gl_backend()
    _check_platform(backend)
    return backend


def _check_platform(backend: str) -> None:
    """PyOpenGL must load the chosen backend's library: PYOPENGL_PLATFORM, when set, must name it."""
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if platform and platform.lower() != backend:
        raise GlSettingError(f"PYOPENGL_PLATFORM is {platform!r} in this process but the {backend} backend "
                             f"was chosen; unset PYOPENGL_PLATFORM or set MUJOCO_GL={platform}")


def _gl_context_class(backend: str) -> type:
    _check_platform(backend)
    if backend == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    return GLContext


MAX_PIXELS_A_SIDE = 8192
"""Largest video width or height: 8K, far beyond what an off-screen llvmpipe renders in reasonable time."""


@dataclass(frozen=True)
class RenderConfig:
    """How `render_video` draws a run: picture size, frame rate, speed, quality and the overlays' sizes."""

    width: int = 640
    """Picture width (pixels); 640 x 480 keeps a video of a run to seconds of software rendering."""
    height: int = 480
    """Picture height (pixels)."""
    fps: float = 20.0
    """Video frames per second: two frames per 0.1-s control period at playback_speed 1."""
    playback_speed: float = 1.0
    """Simulated seconds per video second (1: real time)."""
    shadows: bool = False
    """Draw shadows; off because they cost about twice the time on llvmpipe."""
    multisamples: int = 0
    """Anti-aliasing samples (0: none); 4 costs about twice the time."""
    time_label: bool = True
    """Print "t = 12.3 s" in the top left corner."""
    line_width: float = 0.06
    """Width of the reference lines (m): visible at the default size without hiding the cars."""
    path_spacing: float = 0.3
    """Reference lines are drawn as straight pieces about this long (m), few enough geoms for long runs."""
    prediction_dot: float = 0.09
    """Radius of the dots of the broadcast predictions (m)."""
    max_overlay_geoms: int = 20000
    """Scene capacity for the overlays (geoms beyond the model's): reference pieces and prediction dots."""

    def __post_init__(self) -> None:
        problems = [f"{name} must be 1..{MAX_PIXELS_A_SIDE} pixels, got {getattr(self, name)}"
                    for name in ("width", "height") if not 1 <= getattr(self, name) <= MAX_PIXELS_A_SIDE]
        problems += [f"{name} must be a positive finite number, got {getattr(self, name)}"
                     for name in ("fps", "playback_speed", "line_width", "path_spacing", "prediction_dot")
                     if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name)))]
        if not 0 <= self.multisamples <= 16:
            problems.append(f"multisamples must be 0..16, got {self.multisamples}")
        if not 0 <= self.max_overlay_geoms <= 1_000_000:
            problems.append(f"max_overlay_geoms must be 0..1000000, got {self.max_overlay_geoms}")
        if problems:
            raise ConfigError("RenderConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class Overlays:
    """What to draw on top of the world. `references[v]` is a path (N, 2) of vehicle v's rear axle;
    `prediction_times` (K,) and `predictions` (V, K, N, 2) are the broadcast predicted paths."""

    references: tuple[np.ndarray, ...] = ()
    prediction_times: np.ndarray | None = None
    predictions: np.ndarray | None = None


def _thinned(path: np.ndarray, spacing: float) -> np.ndarray:
    """The points of a path at least `spacing` apart along it, keeping both ends."""
    keep, last = [0], path[0]
    for k in range(1, len(path)):
        if np.hypot(*(path[k] - last)) >= spacing:
            keep.append(k)
            last = path[k]
    if keep[-1] != len(path) - 1 and np.hypot(*(path[-1] - path[keep[-1]])) > 1e-9:
        keep.append(len(path) - 1)
    return path[keep]


class OffscreenRenderer:
    """Renders states of a scenario's vehicles to RGB images (H, W, 3) uint8."""

    def __init__(self, scenario: Scenario, config: RenderConfig = RenderConfig()):
        import mujoco

        from rlcr.sim.mujoco_plant import MujocoWorld

        backend = gl_backend()
        self.config = config
        self.world = MujocoWorld(scenario)
        self.colors = [vehicle_color(k) for k in range(len(scenario.vehicles))]
        m = self.world.model
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, config.width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, config.height)
        m.vis.quality.offsamples = config.multisamples
        cam = m.camera("top").id
        fence = scenario.lot.geofence.vertices
        extent = fence.max(axis=0) - fence.min(axis=0)
        m.cam_fovy[cam] = 1.08 * max(extent[1], extent[0] * config.height / config.width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = cam
        self.option = mujoco.MjvOption()
        self.scene = mujoco.MjvScene(m, maxgeom=m.ngeom + config.max_overlay_geoms)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = config.shadows
        self.viewport = mujoco.MjrRect(0, 0, config.width, config.height)
        self._gl = _gl_context_class(backend)(config.width, config.height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._pixels = np.empty((config.height, config.width, 3), dtype=np.uint8)

    def close(self) -> None:
        if self._gl is not None:
            self._gl.make_current()
            self._context.free()
            self._gl.free()
            self._gl = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, states: np.ndarray, time: float | None = None, references: tuple[np.ndarray, ...] = (),
               predictions: np.ndarray | None = None) -> np.ndarray:
        """One frame of vehicles at states (V, 5); `predictions` (V, N, 2) are paths drawn as dots."""
        import mujoco

        if self._gl is None:
            raise RenderError("renderer is closed")
        self.world.set_poses(states, detect_contacts=False)
        m, scene = self.world.model, self.scene
        mujoco.mj_camlight(m, self.world.data)  # camera and light poses (mj_kinematics does not set them)
        mujoco.mjv_updateScene(m, self.world.data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL,
                               scene)
        for v, path in enumerate(references):
            self._add_path(np.asarray(path, dtype=float), self.colors[v % len(self.colors)], 0.03)
        if predictions is not None:
            for v, path in enumerate(predictions):
                for point in np.asarray(path, dtype=float):
                    self._add_sphere(point, self.colors[v % len(self.colors)], 1.6)
        self._gl.make_current()
        mujoco.mjr_render(self.viewport, scene, self._context)
        if time is not None and self.config.time_label:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, self.viewport,
                               f"t = {time:5.1f} s", "", self._context)
        mujoco.mjr_readPixels(self._pixels, None, self.viewport, self._context)
        return np.flipud(self._pixels).copy()

    def _new_geom(self) -> mujoco.MjvGeom | None:
        if self.scene.ngeom >= self.scene.maxgeom:
            raise RenderError(f"too many overlay geoms for the scene ({self.scene.maxgeom}); "
                              "raise RenderConfig.max_overlay_geoms")
        geom = self.scene.geoms[self.scene.ngeom]
        self.scene.ngeom += 1
        return geom

    def _add_path(self, path: np.ndarray, color: tuple, z: float) -> None:
        # Opaque flat boxes on a path thinned to `path_spacing`: transparent capsules per sample cost ~30x the
        # whole frame on a software rasteriser.
        import mujoco

        rgba = np.array([*color[:3], 1.0], dtype=np.float32)
        for a, b in pairwise(_thinned(path, self.config.path_spacing)):
            (dx, dy), (mx, my) = b - a, (a + b) / 2
            length = float(np.hypot(dx, dy))
            c, s = dx / length, dy / length
            rotation = np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
            size = np.array([length / 2 + self.config.line_width / 4, self.config.line_width / 2, 0.005])
            geom = self._new_geom()
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_BOX, size, np.array([mx, my, z]), rotation, rgba)
            geom.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _add_sphere(self, point: np.ndarray, color: tuple, z: float) -> None:
        import mujoco

        rgba = np.array([*color[:3], 1.0], dtype=np.float32)
        r = self.config.prediction_dot
        geom = self._new_geom()  # a flat square: seen from above like a dot, at a fraction of a sphere's cost
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_BOX, np.array([r, r, 0.005]),
                            np.array([point[0], point[1], z]), np.eye(3).ravel(), rgba)
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR


def frame_times(t_start: float, t_end: float, config: RenderConfig) -> np.ndarray:
    """Simulated times of the video frames: frame k shows t_start + k * playback_speed / fps."""
    if not (config.fps > 0 and config.playback_speed > 0):
        raise ValueError(f"fps and playback_speed must be > 0, got {config.fps} and {config.playback_speed}")
    step = config.playback_speed / config.fps
    return t_start + step * np.arange(int(np.floor((t_end - t_start) / step + 1e-9)) + 1)


def _latest_prediction(overlays: Overlays, time: float) -> np.ndarray | None:
    if overlays.predictions is None or overlays.prediction_times is None:
        return None
    k = int(np.searchsorted(overlays.prediction_times, time, side="right")) - 1
    return None if k < 0 else overlays.predictions[:, k]


def render_video(scenario: Scenario, t: np.ndarray, states: np.ndarray, path: str | Path,
                 config: RenderConfig = RenderConfig(), overlays: Overlays = Overlays(),
                 vehicle_ids: tuple[str, ...] | None = None) -> int:
    """Write an mp4 of trajectories (t (T,), states (V, T, 5)) and return the number of frames."""
    scenario = scenario.subset(vehicle_ids) if vehicle_ids is not None else scenario
    t, states = np.asarray(t, dtype=float), np.asarray(states, dtype=float)
    if states.shape[:2] != (len(scenario.vehicles), t.shape[0]):
        raise ValueError(f"states must have shape ({len(scenario.vehicles)}, {t.shape[0]}, 5), got "
                         f"{states.shape}")
    times = frame_times(float(t[0]), float(t[-1]), config)
    frames = interpolate_states(t, states, times)  # (V, F, 5)
    path = Path(path)
    with OffscreenRenderer(scenario, config) as renderer, imageio.get_writer(
        path, format="FFMPEG", fps=config.fps, codec="libx264", pixelformat="yuv420p", macro_block_size=8,
        output_params=["-preset", "veryfast"],
    ) as writer:
        for k, time in enumerate(times):
            writer.append_data(renderer.render(frames[:, k], float(time), overlays.references,
                                               _latest_prediction(overlays, float(time))))
    return len(times)
