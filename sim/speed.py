"""Measure environment steps per second (rendering included): `python -m sim.speed`.

Prints a JSON list, one object per map: steps/s (wall clock; on a shared machine also see
steps_per_cpu_s, steps per second of this process's CPU time, i.e. per core), ms per step and where the time goes (scene
render, the one-body render for the unoccluded target count, and the rest: people, drone, segmenter).
"""

from __future__ import annotations

import argparse
import json
import time

from sim.config import WorldConfig
from sim.policies import OraclePolicy
from sim.render import PyBulletRenderer
from sim.world import TrackingWorld


class _TimedRenderer(PyBulletRenderer):
    """PyBulletRenderer that sums the seconds spent in render()."""

    seconds = 0.0
    calls = 0

    def render(self, *a, **k):  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        try:
            return super().render(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1


def measure(map_name: str, steps: int, width: int, height: int, seed: int = 0) -> dict:
    """Run `steps` oracle steps (resetting when an episode ends) and time them."""
    made: list[_TimedRenderer] = []

    def factory() -> _TimedRenderer:
        made.append(_TimedRenderer())
        return made[-1]

    world = TrackingWorld(WorldConfig(map_name=map_name, image_width=width, image_height=height, seed=seed),
                          renderer_factory=factory)
    pol = OraclePolicy()
    obs, info = world.reset(seed)
    for r in made:
        r.seconds, r.calls = 0.0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs, _, term, trunc, info = world.step(pol.act(obs, info))
        if term or trunc:
            obs, info = world.reset()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    world.close()
    return {"map": map_name, "width": width, "height": height, "steps": steps,
            "steps_per_s": round(steps / wall, 1), "ms_per_step": round(1000 * wall / steps, 3),
            "steps_per_cpu_s": round(steps / cpu, 1),
            "scene_render_ms_per_step": round(1000 * made[0].seconds / steps, 3),
            "solo_render_ms_per_step": round(1000 * made[1].seconds / steps, 3),
            "solo_renders_per_step": round(made[1].calls / steps, 3),
            "render_share": round((made[0].seconds + made[1].seconds) / wall, 3)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--map", default="all", help="map name or 'all'")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    args = ap.parse_args(argv)
    from sim.maps import MAP_NAMES

    names = MAP_NAMES if args.map == "all" else (args.map,)
    print(json.dumps([measure(n, args.steps, args.width, args.height) for n in names], indent=1))


if __name__ == "__main__":
    main()
