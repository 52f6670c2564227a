"""One episode's faults: the spec plus independent seeded random streams, and what happened."""

from __future__ import annotations

import zlib

import numpy as np

from sim.faults.lidar import LidarFaults
from sim.faults.perception import PerceptionFaults
from sim.faults.spec import FaultSpec


class FaultPlan:
    """One episode's faults: the spec plus independent seeded random streams, and what happened."""

    def __init__(self, spec: FaultSpec, seed: int = 0) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.wire = spec.group("wire")
        self.serial = spec.group("serial")
        self.perception = PerceptionFaults(spec.group("perception"), self.rng("perception"))
        self.lidar = LidarFaults(spec.group("lidar"), self.rng("lidar"))
        self.host_restart = spec.get("host_restart")
        self.stall = spec.get("stall")
        self.clock_jump = spec.get("clock_jump")
        self.counters: dict[str, int] = {}
        self.report: dict = {}  # filled by sim.episodes.episode.run_episode

    def rng(self, stream: str) -> np.random.Generator:
        """An independent random stream per fault family, fixed by (seed, name)."""
        return np.random.default_rng([self.seed, zlib.crc32(stream.encode())])

    def count(self, what: str, n: int = 1) -> None:
        self.counters[what] = self.counters.get(what, 0) + n
