"""`sgnav sim --bench gait`: velocity tracking, falls and stop-on-watchdog of the trot on the sim Go2.

The whole firmware runs: host frames (50 Hz commands, 10 Hz heartbeats) go
through the FirmwareNode (arming, rate limits, failsafe), FirmwareRuntime and
TrotGait to LowCmd bytes and the simulated motor drivers.

1. Random steps: every `step_s` a new (vx, yaw rate) drawn uniformly; the
   error of the base's forward speed (along its heading) and yaw rate against
   the step's command is sampled every control period after `settle_s`;
   RMS over all samples. A fall (base height or tilt out of limits) is
   counted, the robot put back in the home pose and that step left out.
2. Stop on watchdog: drive, then stop the host stream (commands and
   heartbeats) at once. stop_time_s = from the last command until the base's
   planar speed is below `stop_speed_mps` for good (the rest of the window);
   the robot must also stay standing (no fall, base above `stand_height_m`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from firmware_bridge.clock import s_to_ns
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.gait.trot import TrotConfig
from sim.robot.sim_robot import SimRobot
from sim.robot.world import Go2World


@dataclass(frozen=True)
class GaitBenchConfig(FrozenConfig):
    minutes: float = 10.0  # simulated minutes of random steps
    step_s: float = 3.0
    settle_s: float = 1.0
    vx_range_mps: tuple[float, float] = (0.0, 1.0)
    yaw_rate_range_rps: tuple[float, float] = (-1.0, 1.0)
    command_period_s: float = 0.02
    heartbeat_period_s: float = 0.1
    stop_trials: tuple[tuple[float, float], ...] = ((1.0, 0.0), (0.6, 0.8), (1.0, -1.0))
    stop_drive_s: float = 3.0
    stop_window_s: float = 4.0  # observed after the stream stops (covers STOP -> STAND)
    stop_speed_mps: float = 0.05
    stand_height_m: float = 0.2
    seed: int = 0
    estimator: str = "truth"  # the gait's base-velocity source: "truth" (sim odometry) or "legs"

    def __post_init__(self) -> None:
        require_positive(
            "GaitBenchConfig",
            minutes=self.minutes,
            step_s=self.step_s,
            command_period_s=self.command_period_s,
            heartbeat_period_s=self.heartbeat_period_s,
            stop_window_s=self.stop_window_s,
        )
        if not 0 <= self.settle_s < self.step_s:
            raise ConfigError("GaitBenchConfig: need 0 <= settle_s < step_s")
        if self.estimator not in ("truth", "legs"):
            raise ConfigError(f"GaitBenchConfig.estimator must be 'truth' or 'legs', got {self.estimator!r}")


@dataclass
class StopTrial:
    vx_mps: float
    yaw_rate_rps: float
    stop_time_s: float  # below the threshold for good; inf if it never settled
    first_below_s: float  # first time below the threshold
    standing: bool
    final_height_m: float


@dataclass
class GaitBenchResult:
    estimator: str
    falls: int
    rms_vx_mps: float
    rms_yaw_rate_rps: float
    stop_time_s: float
    realtime_factor: float
    sim_minutes: float
    steps: int
    samples: int
    rms_vx_stride_mps: float  # errors of stride-averaged (one trot period) velocities
    rms_yaw_rate_stride_rps: float
    worst_step_rms_vx_mps: float
    worst_step_rms_yaw_rate_rps: float
    stop_trials: list[StopTrial] = field(default_factory=list)

    def to_json(self) -> dict:
        """Plain JSON values; a non-finite number (never stopped, no samples) becomes null."""
        return _json_safe(asdict(self))


def _json_safe(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


class _Host:
    """The host's stream into the DirectLink, at its own periods."""

    def __init__(self, robot: SimRobot, cfg: GaitBenchConfig) -> None:
        self.robot = robot
        self.cmd_ns = s_to_ns(cfg.command_period_s)
        self.hb_ns = s_to_ns(cfg.heartbeat_period_s)
        self.next_cmd = 0
        self.next_hb = 0
        self.streaming = True
        self.vx = 0.0
        self.yaw = 0.0
        self.last_cmd_ns = 0

    def service(self) -> None:
        if not self.streaming:
            return
        t = self.robot.t_ns
        if t >= self.next_hb:
            self.robot.link.heartbeat(t)
            self.next_hb = t + self.hb_ns
        if t >= self.next_cmd:
            self.robot.link.command(self.vx, self.yaw, t)
            self.next_cmd = t + self.cmd_ns
            self.last_cmd_ns = t

    def resume(self) -> None:
        self.streaming = True
        self.next_cmd = self.next_hb = self.robot.t_ns


def run_gait_bench(cfg: GaitBenchConfig, trot: TrotConfig | None = None, log=print) -> GaitBenchResult:
    world = Go2World()
    robot = SimRobot(world, trot=trot, estimator=cfg.estimator)
    host = _Host(robot, cfg)
    rng = np.random.default_rng(cfg.seed)
    dt_s = robot.lowlevel.control_dt_s
    ticks_per_step = int(round(cfg.step_s / dt_s))
    settle_ticks = int(round(cfg.settle_s / dt_s))
    stride_ticks = int(round(robot.gait.config.period_s / dt_s))
    n_steps = int(round(cfg.minutes * 60.0 / cfg.step_s))
    falls = 0
    err_vx: list[np.ndarray] = []
    err_wz: list[np.ndarray] = []
    err_vx_stride: list[np.ndarray] = []
    err_wz_stride: list[np.ndarray] = []
    step_vx = np.empty(ticks_per_step)  # (ticks,) measured forward speed within one step
    step_wz = np.empty(ticks_per_step)
    wall0 = time.perf_counter()

    # stand up from the home pose (zero command), then the random steps
    for _ in range(int(round(2.0 / dt_s))):
        host.service()
        robot.tick()
    for k in range(n_steps):
        host.vx = float(rng.uniform(*cfg.vx_range_mps))
        host.yaw = float(rng.uniform(*cfg.yaw_rate_range_rps))
        fell = False
        for i in range(ticks_per_step):
            host.service()
            robot.tick()
            step_vx[i] = world.forward_speed_mps()
            step_wz[i] = world.base_omega_world_rps()[2]
            if world.fallen():
                falls += 1
                fell = True
                log(f"  fall in step {k} (vx {host.vx:.2f}, yaw rate {host.yaw:.2f}) at t={world.time_s:.1f} s")
                robot.recover()
                break
        if fell:
            continue
        ev = host.vx - step_vx[settle_ticks:]
        ew = host.yaw - step_wz[settle_ticks:]
        err_vx.append(ev)
        err_wz.append(ew)
        kernel = np.ones(stride_ticks) / stride_ticks
        err_vx_stride.append(host.vx - np.convolve(step_vx[settle_ticks:], kernel, mode="valid"))
        err_wz_stride.append(host.yaw - np.convolve(step_wz[settle_ticks:], kernel, mode="valid"))
        if (k + 1) % 20 == 0:
            log(
                f"  step {k + 1}/{n_steps}: rms vx {_rms(np.concatenate(err_vx)):.3f} m/s, "
                f"yaw rate {_rms(np.concatenate(err_wz)):.3f} rad/s, falls {falls}"
            )

    trials = [_stop_trial(robot, host, cfg, vx, yaw) for vx, yaw in cfg.stop_trials]
    wall_s = time.perf_counter() - wall0
    step_rms_vx = [_rms(e) for e in err_vx] or [math.nan]
    step_rms_wz = [_rms(e) for e in err_wz] or [math.nan]
    stop_times = [t.stop_time_s if t.standing else math.inf for t in trials]
    return GaitBenchResult(
        estimator=cfg.estimator,
        falls=falls,
        rms_vx_mps=_rms(np.concatenate(err_vx)) if err_vx else math.nan,
        rms_yaw_rate_rps=_rms(np.concatenate(err_wz)) if err_wz else math.nan,
        stop_time_s=max(stop_times),
        realtime_factor=world.time_s / wall_s,
        sim_minutes=world.time_s / 60.0,
        steps=n_steps,
        samples=int(sum(e.size for e in err_vx)),
        rms_vx_stride_mps=_rms(np.concatenate(err_vx_stride)) if err_vx_stride else math.nan,
        rms_yaw_rate_stride_rps=_rms(np.concatenate(err_wz_stride)) if err_wz_stride else math.nan,
        worst_step_rms_vx_mps=max(step_rms_vx),
        worst_step_rms_yaw_rate_rps=max(step_rms_wz),
        stop_trials=trials,
    )


def _stop_trial(robot: SimRobot, host: _Host, cfg: GaitBenchConfig, vx: float, yaw: float) -> StopTrial:
    world = robot.world
    dt_s = robot.lowlevel.control_dt_s
    # wait out the node's hold time after any earlier trip, then drive
    host.resume()
    host.vx, host.yaw = vx, yaw
    for _ in range(int(round((cfg.stop_drive_s + 1.5) / dt_s))):
        host.service()
        robot.tick()
    host.streaming = False
    t_stop_ns = host.last_cmd_ns
    n = int(round(cfg.stop_window_s / dt_s))
    speed = np.empty(n)  # (n,) planar base speed after the stream stopped
    t_rel = np.empty(n)
    standing = True
    for i in range(n):
        robot.tick()
        v = world.base_vel_world_mps()
        speed[i] = math.hypot(v[0], v[1])
        t_rel[i] = (robot.t_ns - t_stop_ns) * 1e-9
        if world.fallen():
            standing = False
            robot.recover()
            break
    height = float(world.base_pos_m()[2])
    standing = standing and height > cfg.stand_height_m
    below = np.flatnonzero(speed[: i + 1] < cfg.stop_speed_mps)
    first_s = float(t_rel[below[0]]) if below.size else math.inf
    above = np.flatnonzero(speed >= cfg.stop_speed_mps)
    if not standing:
        stop_s = math.inf
    elif above.size == 0:
        stop_s = float(t_rel[0])
    elif above[-1] == n - 1:
        stop_s = math.inf
    else:
        stop_s = float(t_rel[above[-1] + 1])
    return StopTrial(vx, yaw, stop_s, first_s, standing, height)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def print_result(r: GaitBenchResult) -> None:
    source = "sim ground-truth odometry" if r.estimator == "truth" else "leg kinematics + IMU (LowState only)"
    print(f"gait bench (sim Go2, trot; base velocity from {source})")
    print(f"  simulated            {r.sim_minutes:8.2f} min   ({r.steps} steps, {r.samples} samples)")
    print(f"  falls                {r.falls:8d}        (target 0)")
    print(
        f"  rms vx error         {r.rms_vx_mps:8.3f} m/s   (target <= 0.1; stride-averaged {r.rms_vx_stride_mps:.3f})"
    )
    print(
        f"  rms yaw-rate error   {r.rms_yaw_rate_rps:8.3f} rad/s (target <= 0.15; "
        f"stride-averaged {r.rms_yaw_rate_stride_rps:.3f})"
    )
    print(f"  worst step rms       {r.worst_step_rms_vx_mps:8.3f} m/s, {r.worst_step_rms_yaw_rate_rps:.3f} rad/s")
    for t in r.stop_trials:
        print(
            f"  stop from vx {t.vx_mps:.1f}, yaw {t.yaw_rate_rps:+.1f}: {t.stop_time_s:.3f} s "
            f"(first below {t.first_below_s:.3f} s), "
            f"standing {t.standing} (height {t.final_height_m:.3f} m)"
        )
    print(f"  stop time (worst)    {r.stop_time_s:8.3f} s     (target <= 1)")
    print(f"  realtime factor      {r.realtime_factor:8.2f} x")


def write_json(r: GaitBenchResult, path: str) -> None:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r.to_json(), indent=2) + "\n")
