"""`sgnav bench bridge`: latency, stream jitter, logging throughput and fuzz of the bridge.

    sgnav bench bridge [--seconds 60] [--fuzz 100000] [--json PATH]

- latency_us: host send_now() -> firmware node has applied the command, median and
  p99, over python-can's virtual bus and over MAVLink 2 on a pty pair.
- stream_period_ms: arrival period of the 50 Hz command stream (CanHost's own
  thread) seen by a receiver on the virtual bus, over --seconds.
- logging: a CanHost logging every frame it sends and receives while another node
  sends 2000 frames/s for --seconds; the log files are read back with
  can.LogReader and compared with what was sent (lost must be 0).
- fuzz: random frames and bit-flipped valid frames (data and id bits) on the ids the
  firmware acts on, through the decoder; accepted_invalid must be 0.
- flood: the firmware (FirmwareCanLink + FirmwareNode, serviced every 20 ms) on a
  virtual bus that one host thread floods as fast as it can send, valid commands
  (CanHost.send_now, heartbeats included) interleaved with foreign frames, for
  --flood-seconds: rate_hz (flood frames per second sent), the age of every command
  the firmware applied (applied_age_ms p99 / max, from its arrival on the bus to the
  node applying it; the failsafe's limit is 3 periods = 60 ms, so max must stay below
  it) and stale_dropped (commands never applied: past the timeout, or drained past
  to a newer one).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

from firmware_bridge.errors import FrameError
from firmware_bridge.firmware.link import FirmwareCanLink, FirmwareMavlinkLink
from firmware_bridge.firmware.node import FirmwareNode
from firmware_bridge.host.byte_port import open_pty_pair
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.can_log import SUFFIXES
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.host.streaming import StreamingHost
from firmware_bridge.protocol.can_codec import decode, encode
from firmware_bridge.protocol.messages import (
    Command,
    EStop,
    EStopReason,
    Fault,
    HostHeartbeat,
    Mode,
    Odometry,
    StatePose,
    StateTwist,
)
from firmware_bridge.protocol.spec import (
    BY_TYPE,
    FINGERPRINT,
    FIRMWARE_BOUND_IDS,
    PROTOCOL_VERSION,
    SPEED_RANGE_MPS,
    STEER_RANGE_RAD,
)

COMMAND_ID = BY_TYPE[Command].can_id
WARMUP = 50
FLOOD_FOREIGN_ID = 0x7F0  # no frame of ours


def _pct(values_us: np.ndarray) -> dict[str, float]:
    return {
        "p50": round(float(np.percentile(values_us, 50)), 1),
        "p99": round(float(np.percentile(values_us, 99)), 1),
    }


def _measure_latency(
    host: StreamingHost, node: FirmwareNode, receive_once: Callable[[], None], n: int
) -> np.ndarray:
    """Host sends one command at a time; a firmware thread handles it; (n,) latencies in us."""
    done = threading.Event()
    stop = threading.Event()
    t_done = [0]

    def firmware() -> None:
        seen = 0
        while not stop.is_set():
            receive_once()
            cmd = node.last_command
            if cmd is not None and cmd.count != seen:
                seen = cmd.count
                t_done[0] = time.perf_counter_ns()
                done.set()

    thread = threading.Thread(target=firmware, name="bench-firmware", daemon=True)
    thread.start()
    lat_ns = np.zeros(n + WARMUP, dtype=np.int64)  # (n + WARMUP,)
    try:
        for i in range(n + WARMUP):
            host.set_setpoint(0.001 * (i % 1000), 0.0)
            done.clear()
            t0 = time.perf_counter_ns()
            host.send_now()
            if not done.wait(1.0):
                raise RuntimeError(f"command {i} never reached the firmware")
            lat_ns[i] = t_done[0] - t0
            time.sleep(0.001)
    finally:
        stop.set()
        thread.join()
    return lat_ns[WARMUP:] / 1e3


def latency_virtual(n: int) -> np.ndarray:
    channel = f"bench-latency-{os.getpid()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(f"virtual:{channel}", CanHostConfig(stream=False, require_feedback=False))  # no telemetry here
    node = FirmwareNode()
    link = FirmwareCanLink(fw_bus, node)

    def receive_once() -> None:
        msg = fw_bus.recv(0.05)
        if msg is not None:
            link.handle_message(msg)

    try:
        return _measure_latency(host, node, receive_once, n)
    finally:
        host.close()
        fw_bus.shutdown()


def latency_mavlink_pty(n: int) -> np.ndarray:
    with open_pty_pair() as pty:
        host = MavlinkHost(pty.slave_path, MavlinkHostConfig(stream=False, require_feedback=False))
        node = FirmwareNode()
        link = FirmwareMavlinkLink(pty.master, node)

        def receive_once() -> None:
            data = pty.master.read(0.05)
            if data:
                link.handle_bytes(data)

        try:
            return _measure_latency(host, node, receive_once, n)
        finally:
            host.close()


def stream_periods_ms(seconds: float) -> np.ndarray:
    channel = f"bench-stream-{os.getpid()}"
    rx_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(f"virtual:{channel}")  # default: 50 Hz stream thread
    arrivals: list[int] = []
    try:
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            msg = rx_bus.recv(0.1)
            if msg is not None and msg.arbitration_id == COMMAND_ID:
                arrivals.append(time.perf_counter_ns())
    finally:
        host.close()
        rx_bus.shutdown()
    return np.diff(np.asarray(arrivals, dtype=np.int64)) / 1e6


def flood_run(seconds: float) -> dict[str, object]:
    """The firmware's 20 ms loop under a full-rate flood; ages of the commands it applied."""
    channel = f"bench-flood-{os.getpid()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(host_bus, CanHostConfig(stream=False))
    node = FirmwareNode()
    link = FirmwareCanLink(fw_bus, node)
    period_s = node.config.command_period_s
    foreign = can.Message(arbitration_id=FLOOD_FOREIGN_ID, data=bytes(8), is_extended_id=False)
    stop = threading.Event()
    foreign_sent = [0]

    def flood() -> None:
        while not stop.is_set():
            host.set_setpoint(0.5, 0.0)
            host.send_now()
            host_bus.send(foreign)
            foreign_sent[0] += 1

    ages_ns: list[int] = []
    seen = 0
    thread = threading.Thread(target=flood, name="bench-flood", daemon=True)
    t0 = time.perf_counter()
    thread.start()
    try:
        next_s = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            link.service(Odometry())
            cmd = node.last_command
            if cmd is not None and cmd.count != seen:  # at most one command applied per period
                seen = cmd.count
                ages_ns.append(cmd.age_ns)
            next_s += period_s
            time.sleep(max(next_s - time.perf_counter(), 0.0))
    finally:
        stop.set()
        thread.join()
        elapsed = time.perf_counter() - t0
        host.close()
        host_bus.shutdown()
        fw_bus.shutdown()
    stats = host.stats()
    flood_frames = foreign_sent[0] + stats.commands_sent + stats.heartbeats_sent
    ages_ms = np.asarray(ages_ns, dtype=np.float64) / 1e6  # (applied commands,)
    c = node.counters
    return {
        "rate_hz": round(flood_frames / elapsed, 1),
        "applied_age_ms": {
            "p99": round(float(np.percentile(ages_ms, 99)), 3) if ages_ms.size else None,
            "max": round(float(ages_ms.max()), 3) if ages_ms.size else None,
        },
        "stale_dropped": c.stale_commands + c.superseded_commands,
        "applied": int(ages_ms.size),
        "limit_ms": round(node.config.command_timeout_s * 1e3, 3),
        "seconds": round(elapsed, 2),
    }


def logging_run(seconds: float, rate_hz: float, suffix: str) -> dict[str, float | int]:
    channel = f"bench-log-{os.getpid()}"
    tmp = Path(tempfile.mkdtemp(prefix="sgnav-bridge-log-"))
    gen_bus = can.Bus(interface="virtual", channel=channel)
    host = CanHost(
        f"virtual:{channel}", CanHostConfig(log_path=str(tmp / f"can{suffix}"), log_max_bytes=512 << 10)
    )
    frames = []
    for k in range(16):  # what a firmware would send, at 2000 frames/s instead of 100
        for message in (
            StatePose(0.01 * k, -0.01 * k, 0.001 * k),
            StateTwist(0.01 * k, 0.0, Mode.DRIVE, k, Fault.NONE),
        ):
            can_id, data = encode(message)
            frames.append(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
    sent = 0
    try:
        t0 = time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds:
            target = int(elapsed * rate_hz)
            while sent < target:
                gen_bus.send(frames[sent % len(frames)])
                sent += 1
            time.sleep(0.001)
        elapsed = time.perf_counter() - t0
        log = host.log
        assert log is not None
        stats = host.stats()
        expected = sent + stats.commands_sent + stats.heartbeats_sent + stats.estops_sent
        deadline = time.perf_counter() + 5.0
        while log.queued < expected and time.perf_counter() < deadline:  # let the receiver drain
            time.sleep(0.01)
    finally:
        host.close()
        gen_bus.shutdown()
    stats = host.stats()
    sent_total = sent + stats.commands_sent + stats.heartbeats_sent + stats.estops_sent
    logged = sum(1 for path in log.paths for _ in can.LogReader(str(path)))
    files = len(log.paths)
    shutil.rmtree(tmp)
    return {
        "rate_hz": round(logged / elapsed, 1),
        "sent": sent_total,
        "logged": logged,
        "lost": sent_total - logged,
        "files": files,
        "seconds": round(elapsed, 2),
    }


def _accepted(can_id: int, data: bytes) -> bool:
    """True when the decoder accepts the frame; any other exception than FrameError propagates."""
    try:
        decode(can_id, data)
    except FrameError:
        return False
    return True


def fuzz(n: int, seed: int) -> dict[str, int]:
    """n/2 random frames + n/2 valid frames with 1-8 flipped bits (of 64 data + 11 id bits)."""
    rng = np.random.default_rng(seed)
    ids = np.array(FIRMWARE_BOUND_IDS)  # (3,) Command, EStop, HostHeartbeat
    accepted = 0
    n_random = n // 2
    data = rng.integers(0, 256, size=(n_random, 8), dtype=np.uint8)  # (n_random, 8)
    lengths = np.where(rng.random(n_random) < 0.1, rng.integers(0, 9, n_random), 8)
    id_pick = ids[rng.integers(0, len(ids), n_random)]
    for i in range(n_random):
        accepted += _accepted(int(id_pick[i]), data[i, : lengths[i]].tobytes())
    n_flip = n - n_random
    for i in range(n_flip):
        kind = i % 3
        if kind == 0:
            message = Command(
                float(rng.uniform(*SPEED_RANGE_MPS)),
                float(rng.uniform(*STEER_RANGE_RAD)),
                int(rng.integers(16)),
                bool(rng.integers(2)),
            )
        elif kind == 1:
            message = EStop(EStopReason(int(rng.integers(4))), int(rng.integers(16)))
        else:
            message = HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, int(rng.integers(16)))
        can_id, frame = encode(message)
        word = int.from_bytes(frame, "little") | (can_id << 64)  # 75 bits: data then id
        for bit in rng.choice(75, size=int(rng.integers(1, 9)), replace=False):
            word ^= 1 << int(bit)
        accepted += _accepted(word >> 64, (word & ((1 << 64) - 1)).to_bytes(8, "little"))
    return {"tried": n, "accepted_invalid": accepted}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sgnav bench bridge", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="length of the stream and logging runs (60)"
    )
    parser.add_argument("--fuzz", type=int, default=100_000, help="frames fed to the decoder (100000)")
    parser.add_argument("--latency-n", type=int, default=2000, help="commands per latency measurement (2000)")
    parser.add_argument(
        "--log-rate", type=float, default=2000.0, help="frames/s offered to the logger (2000)"
    )
    parser.add_argument("--log-format", choices=[s.lstrip(".") for s in SUFFIXES], default="blf")
    parser.add_argument(
        "--flood-seconds", type=float, default=None, help="length of the flood run (default: --seconds, at most 10)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    return parser


def _summary(lat_virtual, lat_pty, periods: np.ndarray, log: dict, fz: dict, fl: dict) -> dict:
    """The figures `--json` writes, from the raw measurements."""
    return {
        "latency_us": {"virtual": _pct(lat_virtual), "mavlink_pty": _pct(lat_pty)},
        "stream_period_ms": {
            "p50": round(float(np.percentile(periods, 50)), 3),
            "p99": round(float(np.percentile(periods, 99)), 3),
            "max": round(float(periods.max()), 3),
        },
        "logging": {k: log[k] for k in ("rate_hz", "sent", "logged", "lost")},
        "fuzz": fz,
        "flood": {k: fl[k] for k in ("rate_hz", "applied_age_ms", "stale_dropped")},
    }


def _table_rows(result: dict, args, periods: np.ndarray, log: dict, fz: dict, fl: dict) -> list[tuple[str, str, str]]:
    """(figure, value, note) per printed row."""
    return [
        (
            "latency virtual bus, p50 / p99",
            f"{result['latency_us']['virtual']['p50']} / {result['latency_us']['virtual']['p99']} us",
            f"{args.latency_n} commands",
        ),
        (
            "latency MAVLink 2 over pty, p50 / p99",
            f"{result['latency_us']['mavlink_pty']['p50']} / {result['latency_us']['mavlink_pty']['p99']} us",
            f"{args.latency_n} commands",
        ),
        (
            "50 Hz stream period, p50 / p99 / max",
            f"{result['stream_period_ms']['p50']} / "
            f"{result['stream_period_ms']['p99']} / {result['stream_period_ms']['max']} ms",
            f"{len(periods)} periods in {args.seconds:g} s",
        ),
        (
            "logging rate",
            f"{log['rate_hz']} frames/s",
            f".{args.log_format}, offered {args.log_rate:g}/s for {log['seconds']} s, {log['files']} file(s)",
        ),
        (
            "logging sent / logged / lost",
            f"{log['sent']} / {log['logged']} / {log['lost']}",
            "read back with can.LogReader",
        ),
        (
            "fuzz tried / accepted invalid",
            f"{fz['tried']} / {fz['accepted_invalid']}",
            "random + bit-flipped frames, firmware-bound ids",
        ),
        (
            "flood: applied command age, p99 / max",
            f"{fl['applied_age_ms']['p99']} / {fl['applied_age_ms']['max']} ms",
            f"{fl['rate_hz']:g} frames/s for {fl['seconds']} s; {fl['applied']} applied, "
            f"{fl['stale_dropped']} stale dropped; limit < {fl['limit_ms']:g} ms",
        ),
    ]


def _print_table(rows: list[tuple[str, str, str]]) -> None:
    width = max(len(r[0]) for r in rows)
    vwidth = max(len(r[1]) for r in rows)
    print(f"{'sgnav bench bridge':<{width}}  {'value':<{vwidth}}  note")
    for name, value, note in rows:
        print(f"{name:<{width}}  {value:<{vwidth}}  {note}")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.fuzz < 1 or args.latency_n < 1:
        parser.error("--seconds, --fuzz and --latency-n must be positive")
    flood_s = min(args.seconds, 10.0) if args.flood_seconds is None else args.flood_seconds
    if flood_s <= 0:
        parser.error("--flood-seconds must be positive")

    lat_virtual = latency_virtual(args.latency_n)
    lat_pty = latency_mavlink_pty(args.latency_n)
    periods = stream_periods_ms(args.seconds)
    log = logging_run(args.seconds, args.log_rate, "." + args.log_format)
    fz = fuzz(args.fuzz, args.seed)
    fl = flood_run(flood_s)

    result = _summary(lat_virtual, lat_pty, periods, log, fz, fl)
    _print_table(_table_rows(result, args, periods, log, fz, fl))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    flood_max = fl["applied_age_ms"]["max"]
    flood_ok = flood_max is not None and flood_max < fl["limit_ms"]
    return 0 if log["lost"] == 0 and fz["accepted_invalid"] == 0 and flood_ok else 1
