"""The command stream in a process of its own: `ProcessHost`, a `HostTransport` like the others.

An in-process host (`CanHost`, `MavlinkHost`) streams from a thread that shares the Python GIL with
perception. When the pipeline thread holds the GIL and the OS then runs something else, or when it
sits in one long C call, the stream thread cannot run either. `sgnav bench budget` measured gaps of
50-190 ms (2.5-9.6 periods at 50 Hz) that way on a 2-core box, some of them with the whole process
using under 2 ms of CPU while it waited. A child process has its own interpreter and GIL, so the
stream only waits for the OS scheduler:

    host = ProcessHost(can="socketcan:can0", config={"log_path": "run/can.blf"})
    host.wait_ready(5.0)               # the child opened the wire, or TransportError with its reason
    host.set_setpoint(0.4, 0.1)        # one pipe message; the child's host stamps and streams it
    host.latest_state(), host.stats()  # a snapshot the child publishes in shared memory every period
    host.close()                       # the child closes its host (log flushed) and exits

The child runs the ordinary host (`open_host_transport`: the same wire code, the same CAN log) with
stream=True, so what the thread host guarantees holds here too: a setpoint older than
`setpoint_timeout_s` is streamed as zero speed, an EStop is latched until cleared. One guarantee is
added: when the parent dies (killed or crashed: the pipe reads end-of-file) or the child alone gets
SIGTERM, the child stops the robot as edge-run does at exit (`firmware_bridge.host.streaming.orderly_stop`: zero
speed for `STOP_PERIODS`), latches an EStop, closes the log and exits,
so the firmware sees an orderly stop rather than a timeout. The child ignores SIGINT: Ctrl-C reaches
the whole process group, and the parent stops the robot in order itself.

Priority: the child asks for SCHED_RR priority 10 before it opens the wire (its threads inherit it), else
nice -10, else keeps the default; `ProcessHost.priority` says which it got. It sleeps almost all the
time, so a real-time policy costs the rest of the board nothing, and a loaded board then delays the
stream only by the kernel's wake-up latency. (Without it, `sgnav bench budget` at a load average of
3.5-4.4 on 2 cores still saw a 3.3-period gap: the child waited for a CPU like everyone else.)

The child is forked where the platform can (it inherits the imported wire code: no second start-up),
otherwise spawned. `probe="module:function"` runs function(host, spec) in the child after the host
opens, and the object it returns is stopped at close: `stop()` returns a picklable report, handed
back as `ProcessHost.probe_report` (benches use it to put a firmware stand-in beside the stream).
"""

from __future__ import annotations

import gc
import importlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Mapping
from typing import Any

from firmware_bridge.errors import BridgeError, ConfigError, TransportError
from firmware_bridge.host.can_host import CanHostConfig
from firmware_bridge.host.mavlink_host import MavlinkHostConfig
from firmware_bridge.host.streaming import HostConfig, HostStats, HostTransport, check_setpoint, orderly_stop
from firmware_bridge.host.transport import open_host_transport
from firmware_bridge.protocol.messages import EStopReason, Fault, Mode, State

STREAM_RT_PRIORITY = 10  # SCHED_RR priority the child asks for (low among real-time tasks)
STREAM_NICE = -10  # the fallback when real-time scheduling is not permitted
ERROR_BYTES = 240  # the last error message published to the parent, truncated to this

# the shared snapshot: one float64 row; integers are exact below 2**53
_SEQ, _STATE_OK, _T_NS, _X, _Y, _YAW, _VX, _WZ, _MODE, _FAULTS = range(10)
_STAT_FIELDS = (
    "commands_sent",
    "estops_sent",
    "heartbeats_sent",
    "frames_received",
    "bad_frames",
    "foreign_frames",
    "overruns",
    "stale_setpoints",
    "no_feedback_commands",
)
_STAT0 = 10
_COMPATIBLE = _STAT0 + len(_STAT_FIELDS)  # -1 unknown, 0 no, 1 yes
_FW_MODE = _COMPATIBLE + 1  # -1 unknown
_SILENT = _FW_MODE + 1  # 1: no firmware frame within the feedback timeout
_N_FIELDS = _SILENT + 1


def _config_for(can: str | None, mavlink: str | None, config: Mapping[str, Any] | None) -> HostConfig:
    """Validate in the parent, before any process starts (a bad key or bus spec fails here)."""
    if (can is None) == (mavlink is None):
        raise ConfigError("give exactly one of --can INTERFACE:CHANNEL or --mavlink DEVICE")
    extra = {**dict(config or {}), "stream": True}
    if can is not None:
        return CanHostConfig.from_dict({**extra, "bus": can})
    return MavlinkHostConfig.from_dict({**extra, "device": mavlink})


class ProcessHost(HostTransport):
    def __init__(
        self,
        can: str | None = None,
        mavlink: str | None = None,
        config: Mapping[str, Any] | None = None,
        *,
        probe: str | None = None,
        start_method: str | None = None,
    ) -> None:
        self.config = _config_for(can, mavlink, config)
        ctx = child_context(start_method)
        self._snap = ctx.RawArray("d", _N_FIELDS)
        self._snap[_COMPATIBLE] = self._snap[_FW_MODE] = -1.0
        self._snap[_SILENT] = 1.0
        self._error = ctx.RawArray("c", ERROR_BYTES + 1)
        self._conn, child_conn = ctx.Pipe(duplex=True)
        wire = {"can": can, "mavlink": mavlink, "config": self.config.to_dict()}
        self._proc = ctx.Process(
            target=_child_main,
            args=(wire, probe, child_conn, self._conn, os.getpid(), self._snap, self._error),
            name="sgnav-host-stream",
            daemon=True,  # a parent that exits without close() still takes the child down (SIGTERM: safe stop)
        )
        self._proc.start()
        child_conn.close()
        self._send_lock = threading.Lock()
        self._ready = False
        self._closed = False
        self.child_pid = self._proc.pid
        self.priority = "unknown (not started yet)"  # set by wait_ready: the scheduling the child got
        self.probe_report: Any = None

    # ---- start-up ----------------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Block until the child has opened the wire; TransportError with the child's reason otherwise."""
        if self._ready:
            return
        if not self._conn.poll(timeout_s):
            raise TransportError(f"the command stream process did not start within {timeout_s} s")
        try:
            kind, detail = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise TransportError(f"the command stream process exited at start-up ({self._exit_text()})") from exc
        if kind != "ready":
            self._proc.join(2.0)
            raise TransportError(f"the command stream process could not open the wire: {detail}")
        self.priority = str(detail["priority"])
        self._ready = True

    # ---- HostTransport -----------------------------------------------------------------------------
    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None:
        speed_mps, steer_rad = check_setpoint(speed_mps, steer_rad)
        self._send(("set", speed_mps, steer_rad))

    def estop(self, reason: EStopReason = EStopReason.OPERATOR) -> None:
        self._send(("estop", int(reason)))

    def clear_estop(self) -> None:
        self._send(("clear",))

    def latest_state(self) -> State | None:
        row = self._read()
        if row[_STATE_OK] != 1.0:
            return None
        return State(
            int(row[_T_NS]), row[_X], row[_Y], row[_YAW], row[_VX], row[_WZ], Mode(int(row[_MODE])),
            Fault(int(row[_FAULTS])),
        )  # fmt: skip

    def stats(self) -> HostStats:
        row = self._read()
        out = HostStats(**{name: int(row[_STAT0 + i]) for i, name in enumerate(_STAT_FIELDS)})
        out.firmware_compatible = None if row[_COMPATIBLE] < 0 else bool(row[_COMPATIBLE])
        out.firmware_mode = None if row[_FW_MODE] < 0 else Mode(int(row[_FW_MODE]))
        out.firmware_silent = row[_SILENT] != 0.0
        out.last_error = self._error.value.decode("utf-8", "replace")
        if not self._closed and not self._proc.is_alive() and not out.last_error:
            out.last_error = f"the command stream process exited ({self._exit_text()})"
        return out

    def close(self, timeout_s: float = 5.0) -> None:
        """Tell the child to close its host and wait for it; it is terminated after `timeout_s`."""
        if self._closed:
            return
        self._closed = True
        try:
            with self._send_lock:
                self._conn.send(("close",))
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and self._conn.poll(max(deadline - time.monotonic(), 0.0)):
                kind, detail = self._conn.recv()
                if kind == "closed":
                    self.probe_report = detail
                    break
        except (EOFError, OSError):
            pass  # the child is gone already
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout_s)
        self._conn.close()

    # ---- internals ---------------------------------------------------------------------------------
    def _send(self, message: tuple) -> None:
        if self._closed:
            raise TransportError("the command stream process is closed")
        try:
            with self._send_lock:
                self._conn.send(message)
        except (BrokenPipeError, EOFError, OSError) as exc:
            raise TransportError(f"the command stream process has exited ({self._exit_text()})") from exc

    def _read(self) -> list[float]:
        """A consistent copy of the snapshot (seqlock: retry while the child is writing)."""
        snap = self._snap
        for _ in range(1000):
            seq = snap[_SEQ]
            if seq % 2 == 0:
                row = snap[:]
                if snap[_SEQ] == seq:
                    return row
            time.sleep(0)
        return snap[:]  # a writer stuck mid-update for ~ms: take what is there

    def _exit_text(self) -> str:
        code = self._proc.exitcode
        return "still running" if code is None else f"exit code {code}"


# ---- the child ---------------------------------------------------------------------------------------
def _publish(host: HostTransport, snap, error_buf) -> None:
    stats = host.stats()
    state = host.latest_state()
    snap[_SEQ] += 1.0  # odd: writing
    if state is not None:
        snap[_T_NS], snap[_X], snap[_Y], snap[_YAW] = float(state.t_ns), state.x_m, state.y_m, state.yaw_rad
        snap[_VX], snap[_WZ] = state.vx_mps, state.yaw_rate_rps
        snap[_MODE], snap[_FAULTS] = float(int(state.mode)), float(int(state.faults))
        snap[_STATE_OK] = 1.0
    for i, name in enumerate(_STAT_FIELDS):
        snap[_STAT0 + i] = float(getattr(stats, name))
    snap[_COMPATIBLE] = -1.0 if stats.firmware_compatible is None else float(stats.firmware_compatible)
    snap[_FW_MODE] = -1.0 if stats.firmware_mode is None else float(int(stats.firmware_mode))
    snap[_SILENT] = float(stats.firmware_silent)
    error_buf.value = stats.last_error.encode("utf-8", "replace")[:ERROR_BYTES]
    snap[_SEQ] += 1.0  # even: done


def _start_probe(probe: str, host: HostTransport, wire: dict) -> Any:
    module, _, name = probe.partition(":")
    if not module or not name:
        raise ConfigError(f"probe must be 'module:function', got {probe!r}")
    return getattr(importlib.import_module(module), name)(host, wire)


def child_context(start_method: str | None = None):
    """A multiprocessing context: `start_method`, else fork where the platform has it, else spawn."""
    methods = multiprocessing.get_all_start_methods()
    method = start_method or ("fork" if "fork" in methods else "spawn")
    if method not in methods:
        raise ConfigError(f"start method {method!r} is not available here (have: {', '.join(methods)})")
    return multiprocessing.get_context(method)


def raise_priority() -> str:
    """Real-time round-robin if permitted, else a negative nice, else nothing; says which."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(STREAM_RT_PRIORITY))
        return f"SCHED_RR {STREAM_RT_PRIORITY}"
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, STREAM_NICE)
        return f"nice {STREAM_NICE}"
    except (AttributeError, OSError):
        return "default (not permitted to raise it)"


def _child_main(wire: dict, probe: str | None, conn, parent_end, parent_pid: int, snap, error_buf) -> None:
    parent_end.close()  # a forked child holds both ends: without this it would never read end-of-file
    # A forked child inherits the parent's whole heap (models, NumPy, ...): a full garbage collection
    # would walk all of it with the GIL held, copying every page it touches, and the stream would wait.
    gc.freeze()  # the inherited objects are never collected here; only what the child allocates is

    terminated = threading.Event()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent stops the robot and closes us
    signal.signal(signal.SIGTERM, lambda *_: terminated.set())
    priority = raise_priority()  # before the host starts its threads: they inherit it
    try:
        host = open_host_transport(can=wire["can"], mavlink=wire["mavlink"], config=wire["config"])
    except Exception as exc:  # noqa: BLE001 - any failure to open is reported to the parent, not raised here
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    period_s = 1.0 / float(wire["config"]["rate_hz"])
    tap = None
    try:
        tap = _start_probe(probe, host, wire) if probe else None
        conn.send(("ready", {"pid": os.getpid(), "priority": priority}))
        orderly = False
        while not terminated.is_set() and os.getppid() == parent_pid:  # re-parented: the parent died
            _publish(host, snap, error_buf)
            try:
                if not conn.poll(period_s):
                    continue
                message = conn.recv()
            except (EOFError, OSError):
                break  # the parent is gone
            op = message[0]
            try:
                if op == "set":
                    host.set_setpoint(message[1], message[2])
                elif op == "estop":
                    host.estop(EStopReason(message[1]))
                elif op == "clear":
                    host.clear_estop()
                elif op == "close":
                    orderly = True
                    break
            except BridgeError as exc:  # recorded for the parent; the stream goes on
                error_buf.value = f"{op}: {exc}".encode("utf-8", "replace")[:ERROR_BYTES]
        if not orderly:  # nobody will tell the robot to stop: do it here
            orderly_stop(host, EStopReason.HOST_FAULT, period_s)
    finally:
        host.close()
        _publish(host, snap, error_buf)  # after the stream stopped: the parent's stats() holds every frame sent
        report = tap.stop() if tap is not None else None
        try:
            conn.send(("closed", report))
        except (BrokenPipeError, OSError):
            pass
        conn.close()
