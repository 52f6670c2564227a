"""`sgnav sim --soak MINUTES`: crowd crossings back to back, each with a random fault class, until
MINUTES of simulated time have passed, through the one closed loop (sim.episodes.episode: edge-run's
pipeline, SG-LSTM by default), in this process (its memory is what the soak watches).

Per episode: a crossing of the suite's draw (scenes in turn), a fault class drawn from
`sim.faults.spec.FAULT_CLASSES` (seeded), its run folder (can.log read back: frames_logged must equal
frames_sent), and the process's resident memory after it (`/proc/self/statm`, after a GC).
Checks: no crash (an exception in an episode is recorded and the soak goes on), no fall, every log
readable and complete, and resident memory at most `max_rss_growth` above its value at the end of
the first simulated minute.
"""

from __future__ import annotations

import gc
import json
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.plan.config import GVOConfig
from edge.provenance import provenance
from edge.replay.crowd import SCENES
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from sim.crowd.scenario import suite_scenarios
from sim.episodes.tasks import run_task, suite_task
from sim.faults.spec import FAULT_CLASSES
from sim.suites.suite import LOOP, SuiteConfig


@dataclass(frozen=True)
class SoakConfig(FrozenConfig):
    minutes: float = 60.0  # simulated
    seed: int = 0
    crossings_per_scene: int = 10  # the pool of crossings drawn per scene (used in turn)
    max_rss_growth: float = 0.10  # after the first simulated minute
    first_minute_s: float = 60.0

    def __post_init__(self) -> None:
        require_positive("SoakConfig", minutes=self.minutes, crossings_per_scene=self.crossings_per_scene)
        if not 0 < self.max_rss_growth < 10:
            raise ConfigError(f"SoakConfig.max_rss_growth must be in (0, 10), got {self.max_rss_growth}")


def rss_mb() -> float:
    """Resident set size of this process now, in MiB."""
    with open("/proc/self/statm") as f:
        resident_pages = int(f.read().split()[1])
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def rss_growth(samples: list[tuple[float, float]], after_s: float) -> float | None:
    """samples: (cumulative sim s, RSS MiB) per episode. Growth of the peak after the first sample at or
    past `after_s` over that sample; None while the soak has not got that far."""
    base = next((i for i, (t, _) in enumerate(samples) if t >= after_s), None)
    if base is None or base == len(samples) - 1:
        return None
    ref = samples[base][1]
    return max(r for _, r in samples[base + 1 :]) / ref - 1.0


def _add_episode(out: dict, outcome) -> None:
    """One finished episode into the soak's totals."""
    m, r = outcome.metrics, outcome.fault_report
    out["episodes"] += 1
    out["sim_s"] += m.sim_s
    out["falls"] += int(m.fell)
    out["at_fault_collisions"] += m.at_fault_collisions
    out["failsafe_stops"] += r["failsafe_stops"]
    if r["frames_sent"] is not None:  # MAVLink episodes have no CAN log
        out["frames_sent"] += r["frames_sent"]
        out["frames_logged"] += r["frames_logged"] or 0
        out["logs_incomplete"] += int(r["frames_logged"] != r["frames_sent"])


def _broken(out: dict, growth: float | None, soak: SoakConfig) -> list[str]:
    """The soak's checks that failed (empty: it held)."""
    broken = []
    if out["crashes"]:
        broken.append(f"{out['crashes']} crash(es)")
    if out["falls"]:
        broken.append(f"{out['falls']} fall(s)")
    if out["logs_incomplete"]:
        broken.append(f"{out['logs_incomplete']} incomplete log(s)")
    if growth is not None and growth > soak.max_rss_growth:
        broken.append(
            f"memory grew {100 * growth:.1f} % after the first minute (limit {100 * soak.max_rss_growth:g} %)"
        )
    return broken


def _totals(config: SuiteConfig, soak: SoakConfig) -> dict:
    return {
        "loop": LOOP, "predictor": config.predictor, "perception": config.perceptions[0], **provenance(),
        "minutes": soak.minutes,
        "episodes": 0, "sim_s": 0.0, "crashes": 0, "crash_examples": [], "falls": 0, "at_fault_collisions": 0,
        "failsafe_stops": 0, "logs_incomplete": 0, "frames_sent": 0, "frames_logged": 0, "faults": {}, "rss_mb": [],
    }


def run_soak(soak: SoakConfig, config: SuiteConfig, out_root: Path, log=print) -> dict:
    rng = np.random.default_rng(soak.seed)
    speed = GVOConfig().car.speed_max_mps
    pool = suite_scenarios(  # without clutter, as the fault suite
        SCENES, soak.crossings_per_scene, soak.seed, speed, config.time_limit_factor, clutter=False
    )
    order = rng.permutation(len(pool))
    classes = list(FAULT_CLASSES.items())
    out = _totals(config, soak)
    samples: list[tuple[float, float]] = []
    wall0 = time.perf_counter()
    log(f"soak: {soak.minutes:g} simulated minutes of crossings with random faults, seed {soak.seed}")
    k = 0
    while out["sim_s"] < soak.minutes * 60.0:
        sc = pool[int(order[k % len(order)])]
        name, spec = classes[int(rng.integers(len(classes)))]
        run_dir = out_root / f"{k:04d}_{sc.name}_{name}"
        task = suite_task(
            sc, config.predictor, config.perceptions[0], config.fps, config.group_source, str(run_dir), spec,
            soak.seed * 1_000_003 + k, estimator=config.estimator, time_limit_factor=config.time_limit_factor,
        )
        out["faults"][name] = out["faults"].get(name, 0) + 1
        k += 1
        try:
            outcome = run_task(task)
            if outcome.error:  # a stage raised: the robot was stopped in order; the soak counts it as a crash
                raise RuntimeError(outcome.error)
        except Exception as exc:  # the soak's point is to find these: record, go on
            out["crashes"] += 1
            if len(out["crash_examples"]) < 5:
                out["crash_examples"].append(f"{run_dir.name}: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            log(f"  {run_dir.name}: CRASH {type(exc).__name__}: {exc}")
            continue
        _add_episode(out, outcome)
        gc.collect()
        rss = rss_mb()
        samples.append((out["sim_s"], rss))
        out["rss_mb"].append(round(rss, 1))
        m, r = outcome.metrics, outcome.fault_report
        log(
            f"  {run_dir.name:<40} sim {m.sim_s:5.1f} s (total {out['sim_s'] / 60:5.1f} min) "
            f"{'FALL' if m.fell else ('ok' if m.success else 'FAIL')} at_fault={m.at_fault_collisions} "
            f"stops={r['failsafe_stops']} logged={r['frames_logged']}/{r['frames_sent']} rss={rss:.0f} MiB "
            f"wall={m.wall_s:.1f} s"
        )
    growth = rss_growth(samples, soak.first_minute_s)
    out["sim_s"] = round(out["sim_s"], 1)
    out["wall_s"] = round(time.perf_counter() - wall0, 1)
    out["rss_growth_after_first_minute"] = None if growth is None else round(growth, 4)
    out["broken"] = broken = _broken(out, growth, soak)
    log(
        f"soak: {out['episodes']} episodes, {out['sim_s'] / 60:.1f} simulated min in {out['wall_s']:.0f} s wall; "
        f"crashes {out['crashes']}, falls {out['falls']}, at-fault {out['at_fault_collisions']}, "
        f"failsafe stops {out['failsafe_stops']}, frames logged {out['frames_logged']}/{out['frames_sent']}, "
        f"RSS {out['rss_mb'][0] if out['rss_mb'] else '-'} -> {out['rss_mb'][-1] if out['rss_mb'] else '-'} MiB "
        f"(growth after the first minute: {'-' if growth is None else f'{100 * growth:.1f} %'}): "
        f"{'; '.join(broken) or 'ok'}"
    )
    out_root.mkdir(parents=True, exist_ok=True)
    (out_root / "soak.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
