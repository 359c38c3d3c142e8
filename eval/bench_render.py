"""Rendering speed: frames per second at 640 x 480 of the paper's 4-vehicle lot (target >= 25).

Each repeat renders a stretch of moving vehicles with reference overlays and encodes it to mp4; the figure is
frames over wall time, median of the repeats, for the default settings (no shadows, no multisampling) and
for the prettier ones. Prints readable lines, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from rlcr.scenario import load_scenario
from rlcr.sim.render import OffscreenRenderer, Overlays, RenderConfig, gl_backend, render_video


def moving_states(scenario, duration: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, duration, int(duration / 0.01) + 1)
    states = np.repeat(np.stack([v.start.as_state() for v in scenario.vehicles])[:, None, :], len(t), axis=1)
    states[:, :, 2] += 0.2 * np.sin(t)  # slow turning, steering wheels moving
    states[:, :, 4] = 0.5 * np.sin(2 * t)
    return t, states


def frames_per_second(scenario, config: RenderConfig, frames: int, encode: bool) -> float:
    t, states = moving_states(scenario, frames / config.fps)
    refs = tuple(states[v, ::10, :2] for v in range(states.shape[0]))
    start = time.perf_counter()
    if encode:
        with tempfile.TemporaryDirectory() as tmp:
            n = render_video(scenario, t, states, Path(tmp) / "bench.mp4", config, Overlays(references=refs))
    else:
        with OffscreenRenderer(scenario, config) as renderer:
            for k in range(frames):
                s = k * (len(t) - 1) // frames
                renderer.render(states[:, s], float(t[s]), refs)
        n = frames
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args()
    scenario = load_scenario("paper-4v")
    print(f"backend {gl_backend()}, 640 x 480, {args.frames} frames, median of {args.repeats}")
    settings = {
        "default": RenderConfig(),
        "antialias4": RenderConfig(multisamples=4),
        "shadows_antialias4": RenderConfig(shadows=True, multisamples=4),
    }
    results = {}
    for name, config in settings.items():
        for encode in (False, True):
            fps = [frames_per_second(scenario, config, args.frames, encode) for _ in range(args.repeats)]
            key = f"{name}{'_mp4' if encode else '_render'}_fps"
            results[key] = round(statistics.median(fps), 1)
            print(f"{name:20s} {'render + mp4 encode' if encode else 'render only':20s} "
                  f"{results[key]:6.1f} frames/s (min {min(fps):.1f}, max {max(fps):.1f})")
    results["target_fps"] = 25
    results["meets_target"] = results["default_mp4_fps"] >= 25
    print(json.dumps(results))


if __name__ == "__main__":
    main()
