"""`sgnav bench fuzz`: seeded mutation fuzzing of every parser that reads outside input.

    sgnav bench fuzz [--n 100000] [--targets can,mavlink,model,predictor,replay,config] [--seed 0] [--json PATH]

Targets (each gets --n inputs unless noted):
- can: valid frames of every type, mutated (bit flips over id + data, random bytes, wrong lengths,
  extended / remote / error flags, random ids), through `firmware_bridge.protocol.can_codec.decode_can_message`;
- mavlink: byte streams of 1-4 valid MAVLink 2 packets (setpoints, heartbeats, EStops, state),
  mutated (bit flips, inserted / deleted bytes, truncation, garbage, random bytes), into the real
  firmware link (`FirmwareMavlinkLink.handle_bytes` -> FirmwareNode) and the host's decoder;
- model: corrupted copies of a small model file through `edge.model_file` (its own fuzzer);
- predictor: corrupted copies of a shipped int8 SG-LSTM file through `edge.predict.predictor.Int8Predictor.from_bytes`
  (--n / 10: a full load is ~5 ms);
- replay: a small recorded RGB-D sequence (`edge.replay.recording`) with one of its files mutated per input,
  read with `ReplayReader` and every frame loaded (skipped when edge/replay/recording.py is absent);
- config: random mappings into the frozen configs (firmware, host, link, GVO) and random bus spec strings.

Outcomes per target: refused (the parser's own error type, the correct answer to bad input),
accepted, accepted_corrupted (a mutated input accepted as a *different* valid message: must be 0
where a CRC-32 guards it; MAVLink's CRC-16 lets about 1 in 65536 through), errors (any other
exception: must be 0), max_input_ms, slow_inputs (inputs over 1 s: a stall the robot would feel,
must be 0; a watchdog aborts the run if one input takes over --hang-s).
atheris is not used: it is not installed and `pip install atheris` needs the network.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import importlib.util
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from edge.model_file import ModelFileError, fuzz_model_file
from edge.paths import model_path
from edge.plan.config import ConfigError as GVOConfigError
from edge.plan.config import GVOConfig
from edge.predict.predictor import Int8Predictor
from edge.replay.recording import ReplayError, ReplayReader, ReplayWriter
from edge.runtime.pipeline import Frame
from firmware_bridge.clock import SimClock
from firmware_bridge.errors import ConfigError, FrameError
from firmware_bridge.firmware.link import FirmwareMavlinkLink, LinkConfig
from firmware_bridge.firmware.node import FirmwareConfig, FirmwareNode
from firmware_bridge.host.can_bus import parse_bus_spec
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.host.streaming import HostConfig
from firmware_bridge.protocol.can_codec import decode_can_message, encode
from firmware_bridge.protocol.mavlink_codec import (
    FIRMWARE_COMPONENT_ID,
    FIRMWARE_SYSTEM_ID,
    HOST_COMPONENT_ID,
    HOST_SYSTEM_ID,
    MavlinkCodec,
)
from firmware_bridge.protocol.messages import (
    Command,
    EStop,
    EStopReason,
    Fault,
    FirmwareHeartbeat,
    HostHeartbeat,
    Mode,
    Odometry,
    StatePose,
    StateTwist,
)
from firmware_bridge.protocol.spec import (
    BY_ID,
    FINGERPRINT,
    FIRMWARE_BOUND_IDS,
    PROTOCOL_VERSION,
    SPEED_RANGE_MPS,
    STEER_RANGE_RAD,
)

TARGETS = ("can", "mavlink", "model", "predictor", "replay", "config")
PREDICTOR_FILE = model_path("sg-lstm", "eth", "standard")
MAX_EXAMPLES = 5
SLOW_INPUT_S = 1.0  # one input taking longer than this is reported as a stall


class _Outcome:
    def __init__(self, target: str) -> None:
        self.figures: dict[str, Any] = {
            "target": target,
            "tried": 0,
            "refused": 0,
            "accepted": 0,
            "accepted_corrupted": 0,
            "errors": 0,
            "error_examples": [],
            "corrupted_examples": [],
            "max_input_ms": 0.0,
        }

    def error(self, what: str, exc: BaseException) -> None:
        self.figures["errors"] += 1
        if len(self.figures["error_examples"]) < MAX_EXAMPLES:
            self.figures["error_examples"].append(f"{what}: {type(exc).__name__}: {str(exc)[:160]}")

    def corrupted(self, what: str) -> None:
        self.figures["accepted_corrupted"] += 1
        if len(self.figures["corrupted_examples"]) < MAX_EXAMPLES:
            self.figures["corrupted_examples"].append(what[:200])


def _timed(out: _Outcome, n: int, one: Callable[[int], None], hang_s: float, hang_file=None, describe=None) -> None:
    """Run one(i) for i < n, re-arming the hang watchdog; record the slowest input and every input
    slower than SLOW_INPUT_S (a stall a robot would feel), described by describe() when given."""
    worst_ns = 0
    armed_ns = -(10**18)
    hang_ns = int(hang_s * 1e9)
    out.figures["slow_inputs"] = 0
    out.figures["slow_examples"] = []
    for i in range(n):
        t0 = time.perf_counter_ns()
        if t0 - armed_ns > hang_ns // 2:  # re-armed at least every hang_s / 2: one input over hang_s aborts
            faulthandler.dump_traceback_later(hang_s, exit=True, file=hang_file or sys.__stderr__)
            armed_ns = t0
        one(i)
        took_ns = time.perf_counter_ns() - t0
        worst_ns = max(worst_ns, took_ns)
        if took_ns > SLOW_INPUT_S * 1e9:
            out.figures["slow_inputs"] += 1
            if len(out.figures["slow_examples"]) < MAX_EXAMPLES:
                what = describe() if describe is not None else f"input {i}"
                out.figures["slow_examples"].append(f"{took_ns / 1e9:.1f} s: {what}")
        out.figures["tried"] += 1
    faulthandler.cancel_dump_traceback_later()
    out.figures["max_input_ms"] = round(worst_ns / 1e6, 3)


# ---- CAN ----------------------------------------------------------------------------------------------


def _valid_can_frames(rng: np.random.Generator, k: int) -> list[tuple[int, bytes]]:
    out = []
    for i in range(k):
        kind = i % 6
        s = int(rng.integers(16))
        if kind == 0:
            msg = Command(float(rng.uniform(*SPEED_RANGE_MPS)), float(rng.uniform(*STEER_RANGE_RAD)), s, bool(s % 2))
        elif kind == 1:
            msg = EStop(EStopReason(int(rng.integers(4))), s)
        elif kind == 2:
            msg = HostHeartbeat(FINGERPRINT, PROTOCOL_VERSION, s)
        elif kind == 3:
            msg = FirmwareHeartbeat(FINGERPRINT, PROTOCOL_VERSION, s, Mode(int(rng.integers(3))))
        elif kind == 4:
            msg = StatePose(float(rng.uniform(-100, 100)), float(rng.uniform(-100, 100)), float(rng.uniform(-3, 3)))
        else:
            msg = StateTwist(float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), Mode.DRIVE, s, Fault(s % 4))
        out.append(encode(msg))
    return out


def fuzz_can(n: int, seed: int = 0, hang_s: float = 60.0) -> dict[str, Any]:
    rng = np.random.default_rng([seed, 1])
    pool = _valid_can_frames(rng, 600)
    valid = set(pool)
    out = _Outcome("can")
    out.figures["accepted_corrupted_crc16"] = 0

    def one(i: int) -> None:
        can_id, data = pool[int(rng.integers(len(pool)))]
        ext = rtr = err = False
        kind = i % 6
        if kind <= 1:  # bit flips over 64 data + 11 id bits
            word = int.from_bytes(data, "little") | (can_id << 64)
            for bit in rng.choice(75, size=int(rng.integers(1, 9)), replace=False).tolist():
                word ^= 1 << bit
            can_id, data = word >> 64, (word & ((1 << 64) - 1)).to_bytes(8, "little")
        elif kind == 2:  # random payload on a known id
            can_id = int(rng.choice(list(BY_ID)))
            data = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        elif kind == 3:  # wrong length
            cut = int(rng.integers(0, 9))
            data = data[:cut] if rng.integers(2) else data + bytes(cut)
        elif kind == 4:  # frame flags and ids outside the protocol
            ext, rtr, err = bool(rng.integers(2)), bool(rng.integers(2)), bool(rng.integers(2))
            can_id = int(rng.integers(0, 1 << 29)) if ext else int(rng.integers(0, 1 << 11))
        else:  # a few bytes replaced
            b = bytearray(data)
            for pos in rng.integers(0, 8, size=int(rng.integers(1, 4))).tolist():
                b[pos] = int(rng.integers(256))
            data = bytes(b)
        msg = can.Message(
            arbitration_id=can_id, data=data, is_extended_id=ext, is_remote_frame=rtr, is_error_frame=err, dlc=len(data)
        )
        try:
            decode_can_message(msg)
        except FrameError:
            out.figures["refused"] += 1
            return
        except Exception as exc:  # counting these is the point
            out.error(f"id 0x{can_id:X} data {data.hex()}", exc)
            return
        out.figures["accepted"] += 1
        if (can_id, data) not in valid and not (ext or rtr or err):
            if can_id in FIRMWARE_BOUND_IDS:
                out.corrupted(f"id 0x{can_id:X} data {data.hex()}")
            else:
                out.figures["accepted_corrupted_crc16"] += 1

    _timed(out, n, one, hang_s)
    return out.figures


# ---- MAVLink ------------------------------------------------------------------------------------------


class _NullPort:
    """A BytePort with nothing on the other end (the fuzzer feeds the decoders directly)."""

    def write(self, data: bytes) -> None:
        return None

    def read(self, timeout_s: float) -> bytes:
        time.sleep(min(timeout_s, 0.05))
        return b""

    def close(self) -> None:
        return None


def _mavlink_pool(rng: np.random.Generator) -> tuple[list[bytes], set[tuple[float, float]]]:
    """400 valid MAVLink messages of both directions (setpoints, heartbeats, e-stops, state), and the
    setpoints a correct decoder may apply: exactly the pool's values."""
    host_codec = MavlinkCodec(HOST_SYSTEM_ID, HOST_COMPONENT_ID)
    fw_codec = MavlinkCodec(FIRMWARE_SYSTEM_ID, FIRMWARE_COMPONENT_ID)
    pool: list[bytes] = []
    for i in range(400):
        kind = i % 4
        if kind == 0:
            vx, yaw = float(rng.uniform(-1.0, 1.5)), float(rng.uniform(-2.0, 2.0))
            pool.append(host_codec.encode_setpoint(vx, yaw, i))
        elif kind == 1:
            pool.append(host_codec.encode_host_heartbeat())
        elif kind == 2:
            pool.append(
                host_codec.encode_estop() if i % 16 == 2 else fw_codec.encode_firmware_heartbeat(Mode(i % 3), Fault(0))
            )
        else:
            pool.append(fw_codec.encode_state(i, Odometry(float(rng.uniform(-50, 50)), 1.0, 0.5, 0.3, 0.1)))
    check = MavlinkCodec(FIRMWARE_SYSTEM_ID, FIRMWARE_COMPONENT_ID)
    valid = {(e.vx_mps, e.yaw_rate_rps) for e in check.decode(b"".join(pool)) if hasattr(e, "vx_mps")}
    return pool, valid


def _mutate_mavlink(blob: bytearray, kind: int, rng: np.random.Generator) -> bytearray:
    """Damage of kind 0..5 to a byte stream: bit flips, inserted noise, a cut-out, truncation, all noise,
    or none (kind 5: valid bytes, the decoder must take them)."""
    if kind == 0:
        for bit in rng.integers(0, 8 * len(blob), size=int(rng.integers(1, 6))).tolist():
            blob[bit // 8] ^= 1 << (bit % 8)
    elif kind == 1:
        pos = int(rng.integers(0, len(blob) + 1))
        blob[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
    elif kind == 2:
        a = int(rng.integers(0, len(blob)))
        del blob[a : a + int(rng.integers(1, 20))]
    elif kind == 3:
        blob = blob[: int(rng.integers(0, len(blob)))]
    elif kind == 4:
        blob = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes())
    return blob


def fuzz_mavlink(n: int, seed: int = 0, hang_s: float = 60.0) -> dict[str, Any]:
    rng = np.random.default_rng([seed, 2])
    pool, valid = _mavlink_pool(rng)
    clock = SimClock()
    node = FirmwareNode(clock=clock)
    applied: list[tuple[float, float]] = []
    real = node.on_velocity_command

    def record(vx_mps, yaw_rate_rps, *args):
        applied.append((vx_mps, yaw_rate_rps))
        real(vx_mps, yaw_rate_rps, *args)

    node.on_velocity_command = record
    link = FirmwareMavlinkLink(_NullPort(), node)
    host = MavlinkHost(_NullPort(), MavlinkHostConfig(stream=False), clock=clock)
    out = _Outcome("mavlink")
    out.figures["events"] = 0

    def one(i: int) -> None:
        k = int(rng.integers(1, 5))
        blob = bytearray(b"".join(pool[int(j)] for j in rng.integers(0, len(pool), k)))
        kind = i % 6
        blob = _mutate_mavlink(blob, kind, rng)
        clock.advance(20_000_000)
        before = len(applied)
        try:
            out.figures["events"] += link.handle_bytes(bytes(blob))
            link.service(Odometry())
            host.handle_bytes(bytes(blob))
        except Exception as exc:  # handle_bytes must never raise
            out.error(f"kind {kind} bytes {bytes(blob[:40]).hex()}", exc)
            return
        new = applied[before:]
        out.figures["accepted" if new else "refused"] += 1
        for vx, yaw in new:
            if (vx, yaw) not in valid:
                out.corrupted(f"setpoint vx {vx!r} yaw {yaw!r} from {bytes(blob[:40]).hex()}")

    try:
        _timed(out, n, one, hang_s)
    finally:
        host.close()
    out.figures["node_invalid_frames"] = node.counters.invalid_frames
    return out.figures


# ---- model files --------------------------------------------------------------------------------------


def fuzz_model(n: int, seed: int = 0, hang_s: float = 60.0) -> dict[str, Any]:
    out = _Outcome("model")
    faulthandler.dump_traceback_later(max(hang_s, n * 1e-3 * 10), exit=True, file=sys.__stderr__)  # ~0.1 ms/input
    t0 = time.perf_counter()
    r = fuzz_model_file(n, seed)
    faulthandler.cancel_dump_traceback_later()
    out.figures.update(
        tried=r["tried"],
        refused=r["refused"],
        accepted=r["tried"] - r["refused"] - r["errors"],
        accepted_corrupted=r["accepted_invalid"],
        errors=r["errors"],
        error_examples=r["error_examples"],
        accepted_resealed=r["accepted_resealed"],
        max_input_ms=None,
        mean_input_ms=round((time.perf_counter() - t0) * 1e3 / max(n, 1), 4),
    )
    return out.figures


def fuzz_predictor(n: int, seed: int = 0, hang_s: float = 60.0, path: Path = PREDICTOR_FILE) -> dict[str, Any]:
    original = path.read_bytes()
    rng = np.random.default_rng([seed, 4])
    out = _Outcome("predictor")
    out.figures["file"] = path.name

    def one(i: int) -> None:
        blob = bytearray(original)
        kind = i % 4
        if kind == 0:
            for pos in rng.integers(0, len(blob), int(rng.integers(1, 5))).tolist():
                blob[pos] ^= int(rng.integers(1, 256))
        elif kind == 1:
            blob = blob[: int(rng.integers(0, len(blob)))]
        elif kind == 2:
            a = int(rng.integers(0, len(blob)))
            blob[a:a] = rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
        else:  # the header only (the first 4 KB): what a hand edit would touch
            for pos in rng.integers(0, min(4096, len(blob)), int(rng.integers(1, 4))).tolist():
                blob[pos] = int(rng.integers(256))
        try:
            Int8Predictor.from_bytes(bytes(blob), where=f"<fuzz {i}>")
        except ModelFileError:
            out.figures["refused"] += 1
            return
        except Exception as exc:
            out.error(f"kind {kind}", exc)
            return
        out.figures["accepted"] += 1
        if bytes(blob) != original:
            out.corrupted(f"kind {kind}: a mutated file loaded")

    _timed(out, n, one, hang_s)
    return out.figures


# ---- recorded sequences -------------------------------------------------------------------------------


@contextlib.contextmanager
def _quiet_stderr():
    """fd 2 to /dev/null for C libraries; yields a file on the real stderr for the watchdog."""
    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    os.close(null)
    real = os.fdopen(os.dup(saved), "w")
    try:
        yield real
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        real.close()


def replay_available() -> bool:
    return importlib.util.find_spec("edge.replay.recording") is not None


def _write_sequence(root: Path, depth: str) -> None:
    rng = np.random.default_rng(7)
    with ReplayWriter(root, 8, 6, 15.0, depth=depth, goal_m=(5.0, 0.0), source="fuzz") as w:
        for k in range(3):
            rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
            d = rng.uniform(0.5, 9.0, (6, 8)).astype(np.float32)
            w.write(
                Frame(0.1 * k, 0.1 * k, 0.0, 0.0, 0.5, rgb, d, np.array([[1.0, 2.0]]), np.array([3]), np.array([-1]))
            )


def fuzz_replay(n: int, seed: int = 0, hang_s: float = 60.0) -> dict[str, Any]:
    if not replay_available():
        return {"target": "replay", "skipped": "edge/replay/recording.py is not in this build"}

    rng = np.random.default_rng([seed, 5])
    tmp = Path(tempfile.mkdtemp(prefix="sgnav-fuzz-replay-"))
    out = _Outcome("replay")
    try:
        seqs = []
        for depth in ("png16", "npy"):
            root = tmp / depth
            _write_sequence(root, depth)
            files = sorted(p for p in root.rglob("*") if p.is_file())
            seqs.append((root, [(p, p.read_bytes()) for p in files]))
        text_tokens = [b",", b"\n", b"-", b"1e400", b"nan", b"inf", b"0", b"999999", b'"', b"{", b"}", b"null", b"\xff"]

        def one(i: int) -> None:
            root, files = seqs[i % 2]
            path, original = files[int(rng.integers(len(files)))]
            blob = bytearray(original)
            kind = int(rng.integers(6))
            if kind == 0 and blob:
                for pos in rng.integers(0, len(blob), int(rng.integers(1, 5))).tolist():
                    blob[pos] ^= int(rng.integers(1, 256))
            elif kind == 1:
                blob = blob[: int(rng.integers(0, len(blob) + 1))]
            elif kind == 2:
                pos = int(rng.integers(0, len(blob) + 1))
                blob[pos:pos] = text_tokens[int(rng.integers(len(text_tokens)))]
            elif kind == 3 and blob:  # replace a token-sized run
                a = int(rng.integers(0, len(blob)))
                blob[a : a + int(rng.integers(1, 6))] = text_tokens[int(rng.integers(len(text_tokens)))]
            elif kind == 4:
                blob = bytearray(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes())
            removed = kind == 5 and rng.integers(4) == 0
            changed = [k for k in range(min(len(blob), len(original))) if blob[k] != original[k]][:8]
            last[0] = (
                f"{root.name}/{path.relative_to(root)} kind {kind} ({len(original)} -> {len(blob)} bytes, "
                f"changed at {changed}){' removed' if removed else ''}; mutated file: {bytes(blob).hex()[:400]}"
            )
            try:
                if removed:
                    path.unlink()
                else:
                    path.write_bytes(bytes(blob))
                try:
                    reader = ReplayReader(root)
                    for k in range(len(reader)):
                        reader.frame(k)
                except ReplayError:
                    out.figures["refused"] += 1
                except Exception as exc:
                    out.error(f"{path.relative_to(root)} kind {kind}", exc)
                else:
                    out.figures["accepted"] += 1
            finally:
                path.write_bytes(original)

        last = [""]
        with _quiet_stderr() as hang_file:  # libpng and OpenCV print a line for every corrupt PNG
            _timed(out, n, one, hang_s, hang_file, describe=lambda: last[0])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out.figures


# ---- configs and spec strings ---------------------------------------------------------------------------


def fuzz_config(n: int, seed: int = 0, hang_s: float = 60.0) -> dict[str, Any]:
    rng = np.random.default_rng([seed, 6])
    classes = [FirmwareConfig, HostConfig, LinkConfig, GVOConfig]
    values: list[Any] = [0, -1, 1, 2.5, -0.0, 1e308, math.inf, -math.inf, math.nan, True, None, "", "x", [], {}, 3]
    words = ["virtual", "socketcan", "slcan", "udp_multicast", "config", ":", "@", "ch0", "", " ", "/dev/x", "1e9"]
    out = _Outcome("config")

    def one(i: int) -> None:
        kind = i % 2
        try:
            if kind == 0:
                cls = classes[int(rng.integers(len(classes)))]
                names = [f.name for f in dataclasses.fields(cls)] + ["unknown_key"]
                data = {names[int(j)]: values[int(rng.integers(len(values)))] for j in rng.integers(0, len(names), 3)}
                cls.from_dict(data)
            elif rng.integers(2):
                parse_bus_spec("".join(words[int(j)] for j in rng.integers(0, len(words), int(rng.integers(1, 6)))))
            else:
                parse_bus_spec("".join(chr(int(c)) for c in rng.integers(32, 127, int(rng.integers(0, 20)))))
        except (ConfigError, GVOConfigError):
            out.figures["refused"] += 1
        except Exception as exc:
            out.error(f"kind {kind}", exc)
        else:
            out.figures["accepted"] += 1

    _timed(out, n, one, hang_s)
    return out.figures


FUZZERS: dict[str, Callable[..., dict[str, Any]]] = {
    "can": fuzz_can,
    "mavlink": fuzz_mavlink,
    "model": fuzz_model,
    "predictor": fuzz_predictor,
    "replay": fuzz_replay,
    "config": fuzz_config,
}


def problems(result: dict[str, Any]) -> list[str]:
    """What makes a target's result a failure."""
    if "skipped" in result:
        return []
    bad = []
    if result["errors"]:
        bad.append(f"{result['errors']} unhandled exception(s): {result['error_examples'][:2]}")
    if result.get("slow_inputs"):
        bad.append(f"{result['slow_inputs']} input(s) took over {SLOW_INPUT_S:g} s: {result['slow_examples'][:1]}")
    if result["target"] in ("can", "model", "predictor") and result["accepted_corrupted"]:
        bad.append(f"{result['accepted_corrupted']} corrupted input(s) accepted: {result['corrupted_examples'][:2]}")
    return bad


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sgnav bench fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=100_000, help="inputs per target (100000)")
    parser.add_argument("--targets", default=",".join(TARGETS), help=f"comma-separated subset of {','.join(TARGETS)}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hang-s", type=float, default=60.0, help="abort if one input takes longer (60 s)")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    targets = [t for t in args.targets.split(",") if t]
    unknown = [t for t in targets if t not in FUZZERS]
    if unknown or not targets:
        parser.error(f"unknown target(s) {','.join(unknown) or '(none given)'}; choose from {','.join(TARGETS)}")
    if args.n < 1 or not args.hang_s > 0:
        parser.error("--n must be >= 1 and --hang-s > 0")
    results = []
    failed = False
    print(f"fuzz: {args.n} inputs per target (predictor: {max(args.n // 10, 1)}), seed {args.seed}")
    print(
        f"{'target':<10} {'tried':>8} {'refused':>8} {'accepted':>8} {'corrupted':>9} {'errors':>6} "
        f"{'max_ms':>8} {'wall_s':>7}  verdict"
    )
    for t in targets:
        n = max(args.n // 10, 1) if t == "predictor" else args.n
        t0 = time.perf_counter()
        r = FUZZERS[t](n, args.seed, args.hang_s)
        r["wall_s"] = round(time.perf_counter() - t0, 2)
        results.append(r)
        if "skipped" in r:
            print(f"{t:<10} skipped: {r['skipped']}")
            continue
        bad = problems(r)
        failed |= bool(bad)
        mx = "-" if r["max_input_ms"] is None else f"{r['max_input_ms']:.2f}"
        print(
            f"{t:<10} {r['tried']:>8d} {r['refused']:>8d} {r['accepted']:>8d} {r['accepted_corrupted']:>9d} "
            f"{r['errors']:>6d} {mx:>8} {r['wall_s']:>7.1f}  {'; '.join(bad) or 'ok'}"
        )
        sys.stdout.flush()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"n": args.n, "seed": args.seed, "targets": results}, indent=2) + "\n")
    return 1 if failed else 0
