"""The simulator `edge-run --sim` drives, found by name: edge never imports sim.

Backends register under the entry point group `sgnav.sim` (pyproject.toml: `mujoco =
"sim.episodes.edge_backend:MujocoBackend"`), the way python-can finds its bus backends. A backend has
`load_scenario(name)`, `run(scenario, make_pipeline, SimRun, stop, on_frame)` (one lockstep episode
whose result carries `metrics`, `host`, `trace`, `error`, ...) and `draw_topdown(path, result,
scenario, title)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

ENTRY_POINT_GROUP = "sgnav.sim"
DEFAULT_BACKEND = "mujoco"


class BackendError(RuntimeError):
    """No simulator backend of that name is installed (or it failed to import); the message says what to do."""


@dataclass(frozen=True)
class SimRun:
    """What one `edge-run --sim` episode is asked to do."""

    fps: float
    duration_s: float  # simulated seconds; 0: the scenario's time limit
    render: bool  # the head camera's RGB-D in every frame (the detector needs it)
    bus_channel: str  # python-can virtual channel; "": a private one
    require_feedback: bool
    can_log_path: Path | None
    lidar: bool = False  # the head LiDAR's sweeps in the frames (the lidar and sensors perceptions)


def load_backend(name: str = DEFAULT_BACKEND):
    """An instance of the registered backend `name`; BackendError when it is not there."""
    found = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
    if name not in found:
        known = ", ".join(sorted(found)) or "none"
        raise BackendError(
            f"no simulator backend {name!r} is installed (installed: {known}); "
            "install the sim extra: pip install 'sgnav[sim]'"
        )
    try:
        return found[name].load()()
    except ImportError as exc:
        raise BackendError(f"simulator backend {name!r} cannot be imported ({exc}): pip install 'sgnav[sim]'") from exc
