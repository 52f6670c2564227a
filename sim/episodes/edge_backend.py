"""What `edge-run --sim` asks of the simulator, registered under the entry point group `sgnav.sim`.

edge never imports sim: `edge-run` looks this backend up by name (`edge.runtime.sim_backend.load_backend`),
as python-can finds its bus backends, so a bare install without the sim extra still runs
`--replay` and `--camera` and says what is missing when asked for `--sim`.

    backend = MujocoBackend()
    scenario = backend.load_scenario("students03_00")        # ConfigError naming the problem
    result = backend.run(scenario, make_pipeline, SimRun(...))  # one lockstep episode (sim.episodes.episode)
    backend.draw_topdown(path, result, scenario, title)
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

from edge.runtime.sim_backend import SimRun
from sim.crowd.scenario import Scenario, load_scenario
from sim.episodes.episode import EpisodeConfig, EpisodeResult, run_episode
from sim.episodes.topdown import draw_topdown


class MujocoBackend:
    """The MuJoCo Go2, its firmware and the replayed crowd (`sim.episodes.episode.run_episode`)."""

    name = "mujoco"

    def load_scenario(self, name: str) -> Scenario:
        return load_scenario(name)

    def run(
        self,
        scenario: Scenario,
        make_pipeline: Callable,
        run: SimRun,
        stop: threading.Event,
        on_frame: Callable | None = None,
    ) -> EpisodeResult:
        cfg = EpisodeConfig(
            fps=run.fps,
            duration_s=run.duration_s,
            render=run.render,
            lidar=run.lidar,
            bus_channel=run.bus_channel,
            require_feedback=run.require_feedback,
        )
        return run_episode(scenario, make_pipeline, cfg, run.can_log_path, stop, on_frame)

    def draw_topdown(self, path: Path, result: EpisodeResult, scenario: Scenario, title: str) -> None:
        draw_topdown(path, result.trace, scenario.start_m, scenario.goal_m, result.person_rgb, title)
