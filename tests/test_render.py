"""Off-screen rendering: a readable mp4 with the expected frames, vehicles in their colours, clear errors."""

import imageio.v2 as imageio
import numpy as np
import pytest

from rlcr.scenario import load_scenario
from rlcr.sim import render
from rlcr.sim.mjcf import VEHICLE_COLORS
from rlcr.sim.render import OffscreenRenderer, Overlays, RenderConfig, RenderError, frame_times, render_video

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-2v")


def straight_run(scenario, duration: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, duration, round(duration / 0.01) + 1)
    states = np.repeat(np.stack([v.start.as_state() for v in scenario.vehicles])[:, None, :], len(t), axis=1)
    states[1, :, 0] -= 1.0 * t  # the second vehicle (facing west) drives west at 1 m/s
    states[1, :, 3] = 1.0
    return t, states


def test_video_has_the_expected_frames_and_is_readable(scenario, tmp_path):
    t, states = straight_run(scenario, 2.0)
    config = RenderConfig(fps=10)
    refs = tuple(states[v, ::20, :2] for v in range(2))
    predictions = np.repeat(states[:, None, :30:3, :2], 3, axis=1)  # (V, K=3, N=10, 2)
    overlays = Overlays(references=refs, prediction_times=np.array([0.0, 0.5, 1.0]), predictions=predictions)
    n = render_video(scenario, t, states, tmp_path / "run.mp4", config, overlays)
    assert n == 21  # 2 s at 10 frames per simulated second, both ends included
    with imageio.get_reader(tmp_path / "run.mp4", format="FFMPEG") as reader:
        frames = [frame for frame in reader]  # list(reader) trips over its unknown length
    assert len(frames) == n
    assert frames[0].shape == (480, 640, 3)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.1  # something moved


def test_playback_speed_maps_simulated_time_to_video_time():
    np.testing.assert_allclose(frame_times(0.0, 3.0, RenderConfig(fps=10, playback_speed=2.0)),
                               np.arange(16) * 0.2)
    with pytest.raises(ValueError, match="fps"):
        frame_times(0.0, 1.0, RenderConfig(fps=0))


def test_vehicles_are_drawn_in_their_colours_where_they_are(scenario):
    states = np.stack([v.start.as_state() for v in scenario.vehicles])
    with OffscreenRenderer(scenario, RenderConfig()) as renderer:
        image = renderer.render(states, time=0.0).astype(int)
        # Pixel of each vehicle's body centre, from the camera's fit (see OffscreenRenderer).
        fence = scenario.lot.geofence.vertices
        lo, hi = fence.min(axis=0), fence.max(axis=0)
        centre = (lo + hi) / 2
        extent = 1.08 * max(hi[1] - lo[1], (hi[0] - lo[0]) * 480 / 640)
        scale = 480 / extent
    spec = scenario.vehicle
    for k, state in enumerate(states):
        heading = np.array([np.cos(state[2]), np.sin(state[2])])
        middle = state[:2] + (spec.front_length - spec.rear_overhang) / 2 * heading
        col = round(320 + (middle[0] - centre[0]) * scale)
        row = round(240 - (middle[1] - centre[1]) * scale)
        patch = image[row - 3: row + 4, col - 3: col + 4].reshape(-1, 3)
        target = np.array(VEHICLE_COLORS[k][:3]) * 255
        hue = patch / np.maximum(patch.max(axis=1, keepdims=True), 1) - target / target.max()
        assert np.abs(hue).max(axis=1).min() < 0.35, f"vehicle {k} not drawn in its colour at ({row}, {col})"


def test_no_backend_gives_an_install_message(monkeypatch):
    monkeypatch.setattr(render, "probe_backend", lambda backend: "cannot open display")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    render.gl_backend.cache_clear()
    try:
        with pytest.raises(RenderError, match="libegl1 libegl-mesa0 libgl1-mesa-dri.*libosmesa6"):
            render.gl_backend()
    finally:
        render.gl_backend.cache_clear()


def test_a_pyopengl_platform_other_than_the_backend_is_a_setting_error(monkeypatch):
    monkeypatch.setattr(render, "probe_backend", lambda backend: None)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    render.gl_backend.cache_clear()
    try:
        with pytest.raises(render.GlSettingError,
                           match="PYOPENGL_PLATFORM is 'osmesa'.*MUJOCO_GL=osmesa") as caught:
            render.check_gl_setting(video=True)
        assert caught.value.exit_code == 2
        monkeypatch.setenv("PYOPENGL_PLATFORM", "egl")
        assert render.check_gl_setting(video=True) == "egl"
    finally:
        render.gl_backend.cache_clear()
