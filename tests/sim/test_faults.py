"""Fault specs, the fault-injecting bus and port, perception faults, and one closed-loop episode with faults."""

import itertools
import math
import os
from dataclasses import dataclass

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.runtime.run_folder import CAN_LOG
from firmware_bridge.clock import SimClock, s_to_ns
from firmware_bridge.errors import TransportError
from firmware_bridge.host.byte_port import BytePort
from firmware_bridge.protocol.messages import Fault, Mode, VelocityCommand
from sim.faults.clock import JumpClock, StopMonitor
from sim.faults.perception import GHOST_ID_BASE, GHOST_PEOPLE, PerceptionFaults
from sim.faults.plan import FaultPlan
from sim.faults.serial import FaultyPort
from sim.faults.spec import FAULT_CLASSES, KEYS, FaultSpecError, fault_classes, parse_fault_spec
from sim.faults.wire import CAN_LINE_RATE_FPS, FLOOD_IDS, FaultyBus

_CH = itertools.count()


# ---- specs ----------------------------------------------------------------------------------------------


def test_the_issue_example_parses_with_its_values_and_windows():
    spec = parse_fault_spec("loss=0.1,delay_ms=50,jitter_ms=20,dup=0.02,reorder=0.02,bitflip=0.001,flood,busoff@5s")
    got = {i.key: (i.value, i.start_s, i.end_s) for i in spec.items}
    assert got["loss"] == (0.1, 0.0, math.inf) and got["delay_ms"] == (50.0, 0.0, math.inf)
    assert got["flood"][0] == 1.0 and got["busoff"][1:] == (5.0, 5.5)
    windowed = parse_fault_spec("loss=0.3@2s+3s,clock_jump=-0.5@250ms").items
    assert (windowed[0].start_s, windowed[0].end_s) == (2.0, 5.0)
    assert (windowed[1].value, windowed[1].start_s, windowed[1].end_s) == (-0.5, 0.25, 0.25)
    assert parse_fault_spec("none").empty


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("los=0.1", "unknown fault 'los'"),
        ("loss=1.5", "outside [0, 1]"),
        ("loss=1", "must be < 1"),
        ("loss=abc", "not a number"),
        ("busoff=2", "takes no value"),
        ("clock_jump=1@2s+1s", "instantaneous"),
        ("loss=0.1,loss=0.2", "given twice"),
        ("loss=0.1,,dup=0.1", "empty item"),
        ("all,loss=0.1", "cannot be combined"),
        ("garbage=0.1,loss=0.1", "MAVLink"),
        ("stall@-1s", ">= 0"),
        ("stall@soon", "not a time"),
        ("", "a fault spec is"),
    ],
)
def test_bad_specs_are_refused_with_a_message_naming_the_problem(text, needle):
    with pytest.raises(FaultSpecError) as info:
        parse_fault_spec(text)
    assert needle in str(info.value)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="lossdelay_msjitterbusoff=@+,.0123456789-all none", max_size=30))
def test_any_string_parses_or_is_refused_cleanly(text):
    try:
        spec = parse_fault_spec(text)
    except FaultSpecError:
        return
    assert all(i.key in KEYS and i.start_s <= i.end_s for i in spec.items)


def test_all_covers_every_fault_and_the_suite_classes_cover_every_key():
    composed = {i.key for i in parse_fault_spec("all").items}
    assert composed == {k for k, ks in KEYS.items() if ks.group != "serial"}
    rows = fault_classes("all")
    assert rows[0][0] == "none" and len(rows) == len(FAULT_CLASSES)
    assert {i.key for _, s in rows for i in s.items} == set(KEYS)
    assert [name for name, _ in fault_classes("loss=0.2")] == ["none", "loss=0.2"]


# ---- the bus ---------------------------------------------------------------------------------------------


def _pair(spec: str, seed: int = 0, role: str = "robot"):
    clock = SimClock()
    ch = f"test-faults-{os.getpid()}-{next(_CH)}"
    tx = can.Bus(interface="virtual", channel=ch)
    plan = FaultPlan(parse_fault_spec(spec), seed)
    rx = FaultyBus(can.Bus(interface="virtual", channel=ch), plan.wire, clock, rng=plan.rng("w"), role=role)
    return clock, tx, rx


def _frame(k: int) -> can.Message:
    return can.Message(arbitration_id=0x100, data=k.to_bytes(8, "little"), is_extended_id=False)


def _stream(spec: str, n: int, seed: int = 0, step_ns: int = 2_000_000, drain_ns: int = 0):
    """Send n numbered frames one per step; return the numbers received (in order) and the bus."""
    clock, tx, rx = _pair(spec, seed)
    got = []
    try:
        for k in range(n + drain_ns // step_ns + 1):
            if k < n:
                tx.send(_frame(k))
            while (m := rx.recv(0.0)) is not None:
                got.append(int.from_bytes(m.data, "little") if m.arbitration_id == 0x100 else -1)
            clock.advance(step_ns)
    finally:
        tx.shutdown()
        rx.shutdown()
    return got, rx


def test_loss_is_seeded_and_near_its_rate():
    got, rx = _stream("loss=0.25", 4000, seed=3)
    again, _ = _stream("loss=0.25", 4000, seed=3)
    other, _ = _stream("loss=0.25", 4000, seed=4)
    assert got == again and got != other
    assert 0.22 < rx.counters.lost / 4000 < 0.28
    assert len(got) == 4000 - rx.counters.lost and got == sorted(got)


def test_delay_holds_every_frame_until_due():
    clock, tx, rx = _pair("delay_ms=50")
    try:
        tx.send(_frame(7))
        assert rx.recv(0.0) is None  # the firmware polls every tick: the frame is now held
        clock.advance(s_to_ns(0.049))
        assert rx.recv(0.0) is None
        clock.advance(s_to_ns(0.001))
        assert int.from_bytes(rx.recv(0.0).data, "little") == 7
    finally:
        tx.shutdown()
        rx.shutdown()


def test_jitter_reorders_but_loses_nothing():
    got, _ = _stream("jitter_ms=20", 500, drain_ns=s_to_ns(0.1))
    assert sorted(got) == list(range(500)) and got != list(range(500))


def test_reorder_swaps_neighbours_and_dup_repeats():
    got, _ = _stream("reorder=1", 6)
    assert got == [1, 0, 3, 2, 5, 4]
    got, rx = _stream("dup=0.5", 200, seed=1)
    assert len(got) == 200 + rx.counters.duplicated and 60 < rx.counters.duplicated < 140
    assert sorted(set(got)) == list(range(200))


def test_bit_flips_change_bits_and_keep_standard_ids():
    clock, tx, rx = _pair("bitflip=0.05", seed=2)
    changed = 0
    try:
        for k in range(300):
            tx.send(_frame(k))
            m = rx.recv(0.0)
            assert m is not None and 0 <= m.arbitration_id < 2**11 and not m.is_extended_id
            changed += (m.arbitration_id, bytes(m.data)) != (0x100, k.to_bytes(8, "little"))
            clock.advance(2_000_000)
    finally:
        tx.shutdown()
        rx.shutdown()
    expected = 1 - 0.95**75  # a frame has 75 bits that can flip
    assert changed == rx.counters.corrupted and abs(changed / 300 - expected) < 0.05


def test_flood_runs_at_its_fraction_of_line_rate_on_foreign_ids():
    got, rx = _stream("flood=0.5", 500)  # 1 s
    assert abs(rx.counters.flood - 0.5 * CAN_LINE_RATE_FPS) < 0.01 * CAN_LINE_RATE_FPS
    assert got.count(-1) == rx.counters.flood and [g for g in got if g >= 0] == list(range(500))
    assert FLOOD_IDS[0] > 0x701  # above every id of ours


def test_bus_off_refuses_host_sends_and_silences_the_robot_side():
    clock, tx, host = _pair("busoff@0.1s+0.2s", role="host")
    try:
        host.send(_frame(1))
        clock.advance(s_to_ns(0.15))
        with pytest.raises(can.CanOperationError, match="bus-off"):
            host.send(_frame(2))
        clock.advance(s_to_ns(0.2))
        host.send(_frame(3))  # reconnected
        assert host.counters.send_refused == 1 and host.counters.sent == 2
    finally:
        tx.shutdown()
        host.shutdown()
    got, rx = _stream("busoff@0.1s+0.2s", 200)  # 2 ms per frame: frames 50..149 fall in the window
    assert got == list(range(50)) + list(range(150, 200)) and rx.counters.busoff_dropped == 100


# ---- the serial port -------------------------------------------------------------------------------------


class MemoryPort(BytePort):
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.incoming = b""

    def write(self, data: bytes) -> None:
        self.sent.append(bytes(data))

    def read(self, timeout_s: float) -> bytes:
        data, self.incoming = self.incoming, b""
        return data

    def close(self) -> None:
        pass


def test_serial_faults_corrupt_writes_and_unplug_raises():
    clock = SimClock()
    plan = FaultPlan(parse_fault_spec("garbage=0.3,truncate=0.3"), 1)
    inner = MemoryPort()
    port = FaultyPort(inner, plan.serial, clock, rng=plan.rng("s"))
    packet = bytes(range(40))
    for _ in range(300):
        port.write(packet)
    c = port.counters
    assert 60 < c.garbage < 120 and 60 < c.truncated < 120
    assert sum(p == packet for p in inner.sent) > 100
    assert sum(len(p) < len(packet) and packet.startswith(p) for p in inner.sent) > 0  # cut short
    unplug = FaultyPort(inner, parse_fault_spec("unplug@1s+0.5s").group("serial"), clock, rng=plan.rng("u"))
    clock.advance(s_to_ns(1.2))
    inner.incoming = b"lost"
    with pytest.raises(TransportError, match="unplugged"):
        unplug.write(packet)
    assert unplug.read(0.0) == b"" and unplug.counters.discarded_bytes == 4
    clock.advance(s_to_ns(0.4))
    unplug.write(packet)  # plugged back in
    assert inner.sent[-1] == packet


# ---- perception ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray
    depth_m: np.ndarray


def _good_frame() -> Frame:
    rng = np.random.default_rng(0)
    return Frame(rng.integers(20, 200, (24, 32, 3), dtype=np.uint8), rng.uniform(0.5, 8, (24, 32)).astype(np.float32))


def _problem(frame) -> str:
    """What edge-run's frame gate says about a camera frame (None: it never arrived)."""
    from edge.runtime.pipeline import Frame as EdgeFrame
    from edge.runtime.pipeline import FrameGate

    rgb, depth = (None, None) if frame is None else (frame.rgb, frame.depth_m)
    return FrameGate(require_image=True).problem(EdgeFrame(1.0, 0.0, 0.0, 0.0, 0.0, rgb, depth))


@pytest.mark.parametrize(
    ("key", "expect"),
    [("depth_nan", "non-finite depth"), ("depth_inf", "non-finite depth"), ("black", "black image")],
)
def test_frame_faults_produce_frames_the_edge_refuses(key, expect):
    assert _problem(_good_frame()) == ""
    pf = PerceptionFaults(parse_fault_spec(f"{key}=1").items, np.random.default_rng(1))
    got = pf.frame(_good_frame(), 1.0)
    assert _problem(got) == expect and getattr(pf.counters, key) == 1


def test_dropped_and_frozen_frames():
    pf = PerceptionFaults(parse_fault_spec("freeze=1").items, np.random.default_rng(1))
    first, second = _good_frame(), Frame(np.ones((24, 32, 3), np.uint8) * 50, np.ones((24, 32), np.float32))
    assert pf.frame(first, 0.0) is first  # nothing to repeat yet
    assert pf.frame(second, 0.1) is first and pf.counters.frozen == 1
    pd = PerceptionFaults(parse_fault_spec("drop_frames=1").items, np.random.default_rng(1))
    assert pd.frame(first, 0.0) is None and pd.counters.dropped == 1
    assert _problem(None) == "no image"


def _people(n: int):
    return np.stack([np.arange(n, dtype=np.float64), np.zeros(n)], axis=1), np.arange(n), np.full(n, -1)


def test_people_faults_nobody_hundreds_of_ghosts_and_a_jump():
    robot = np.array([1.0, 2.0])
    none = PerceptionFaults(parse_fault_spec("no_detections=1").items, np.random.default_rng(0))
    xy, ids, labels = none.people(*_people(5), 1.0, robot)
    assert xy.shape == (0, 2) and ids.size == 0 and labels.size == 0
    many = PerceptionFaults(parse_fault_spec("many_boxes=1").items, np.random.default_rng(0))
    xy, ids, labels = many.people(*_people(5), 1.0, robot)
    assert xy.shape == (5 + GHOST_PEOPLE, 2) and np.all(ids[5:] >= GHOST_ID_BASE) and np.all(labels[5:] == -1)
    assert np.all(np.abs(xy[5:] - robot) <= 15.0 + 1e-9)
    tp = PerceptionFaults(parse_fault_spec("teleport=1").items, np.random.default_rng(0))
    before = _people(5)
    xy, ids, _ = tp.people(*before, 1.0, robot)
    jumps = np.hypot(*(xy - before[0]).T)
    assert np.count_nonzero(jumps) == 1 and 5.0 <= jumps.max() <= 50.0 and np.array_equal(ids, before[1])


# ---- the LiDAR ------------------------------------------------------------------------------------------


def _sweep(stamp_s: float, seed: int = 0):
    """A 4-ring sweep of a room 2-8 m round the sensor (noise: no two sweeps alike)."""
    from edge.perception.scan import LaserScan, full_turn

    a0, da = full_turn(540)
    ranges = np.random.default_rng(seed).uniform(2.0, 8.0, (4, 540)).astype(np.float32)
    return LaserScan(stamp_s, a0, da, 0.05, 30.0, np.radians([2.0, 6.0, 11.0, 17.0]), ranges, mount_m=(0.28, 0, 0.1))


def _scan_problem(gate, t_s: float, scan) -> str:
    from edge.runtime.pipeline import Frame as EdgeFrame

    return gate.check(EdgeFrame(t_s, 0.0, 0.0, 0.0, 0.0, scan=scan))


def test_lidar_specs_parse_and_the_lidar_group_selects_its_rows():
    spec = parse_fault_spec("lidar_drop=1@3s+2s,lidar_blind")
    assert spec.needs_lidar() and not spec.needs_camera()
    assert spec.get("lidar_blind").value == 90.0 and spec.get("lidar_drop").end_s == 5.0
    with pytest.raises(FaultSpecError, match="outside"):
        parse_fault_spec("lidar_blind=400")
    rows = fault_classes("lidar")
    assert [n for n, _ in rows] == ["none", "lidar_dropout", "lidar_frozen", "lidar_phantom", "lidar_blind"]
    assert [n for n, _ in fault_classes("host")] == ["none", "host_restart", "stage_stall"]


def test_lidar_faults_drop_and_freeze_sweeps_and_the_gate_refuses_them():
    from edge.runtime.pipeline import FrameGate
    from sim.faults.lidar import LidarFaults

    drop = LidarFaults(parse_fault_spec("lidar_drop=1").items, np.random.default_rng(0))
    assert drop.scan(_sweep(0.0), 0.0) is None and drop.counters.dropped == 1
    freeze = LidarFaults(parse_fault_spec("lidar_freeze=1").items, np.random.default_rng(3))
    first = _sweep(0.0)
    assert freeze.scan(first, 0.0) is first  # nothing to repeat yet
    gate = FrameGate(require_scan=True)
    assert _scan_problem(gate, 0.0, first) == ""
    same = restamped = 0
    for k in range(1, 9):
        got = freeze.scan(_sweep(0.1 * k, seed=k), 0.1 * k)
        assert np.array_equal(got.ranges_m, first.ranges_m)  # the sensor is stuck on its first sweep
        same += got is first
        restamped += got is not first and got.stamp_s == pytest.approx(0.1 * k)
        if got is not first:
            assert _scan_problem(gate, 0.1 * k, got) == "frozen scan"
    assert same and restamped and same + restamped == 8 == freeze.counters.frozen
    assert _scan_problem(gate, 0.8, first) == "stale scan"  # the stuck stamp, 0.8 s on


def test_phantoms_are_nearer_returns_and_a_blinded_sector_reads_nothing_the_free_space_rule_trusts():
    from edge.plan.free_space import FreeSpaceConfig, view_from_scan
    from edge.runtime.pipeline import FrameGate
    from sim.faults.lidar import BLIND_FROM_DEG, BLIND_NEAR_M, LidarFaults

    clean = _sweep(0.0)
    ghost = LidarFaults(parse_fault_spec("lidar_phantom=1").items, np.random.default_rng(0)).scan(clean, 0.0)
    nearer = ghost.ranges_m < clean.ranges_m
    assert nearer.any() and np.all(ghost.ranges_m[~nearer] == clean.ranges_m[~nearer])
    assert np.all(nearer.sum(axis=0)[nearer.all(axis=0)] == 4)  # the blob stands on every ring
    assert _scan_problem(FrameGate(require_scan=True), 0.0, ghost) == ""  # phantoms look like the world
    turn = np.degrees(np.mod(clean.angles_rad() - np.radians(BLIND_FROM_DEG), 2 * np.pi))
    inside = turn <= 90.0
    for seed in range(6):
        faults = LidarFaults(parse_fault_spec("lidar_blind=90").items, np.random.default_rng(seed))
        out = faults.scan(clean, 0.0)
        want = BLIND_NEAR_M if faults.blind_near else np.nan
        np.testing.assert_array_equal(out.ranges_m[:, inside], np.full((4, inside.sum()), want, np.float32))
        assert np.array_equal(out.ranges_m[:, ~inside], clean.ranges_m[:, ~inside])
        assert _scan_problem(FrameGate(require_scan=True), 0.0, out) == ""  # the gate passes it: a quarter blind
        view = view_from_scan(out, (0.0, 0.0, 0.0), FreeSpaceConfig())
        bins = np.degrees(view.angle_min_rad + view.bin_rad * (np.arange(view.known.size) + 0.5))
        assert not view.known[(bins > 15.0) & (bins < 95.0)].any() and view.known[(bins < 5.0) | (bins > 105)].all()


def test_the_lidar_rows_expect_their_own_answer():
    from sim.episodes.metrics import EpisodeMetrics
    from sim.suites.fault_suite import expected, row_summary

    def row(**over):
        return row_summary("x", "", [(EpisodeMetrics("x_00", "x", success=True), _report(**over))])

    stopped = row(refused_by_reason={"stale scan": 20}, frames_refused=20, perception_stops=10)
    assert expected("lidar_dropout", stopped, "lidar") == [] and expected("lidar_frozen", stopped, "truth") == []
    assert "expected refused sweeps and a stop" in expected("lidar_dropout", row(), "lidar")[0]
    assert expected("lidar_blind", row(free_space_limited=30), "lidar") == []
    assert "free-space rule" in expected("lidar_blind", row(), "sensors")[0]
    assert expected("lidar_blind", row(), "truth") == []  # ground truth sees everything: the rule is off
    assert expected("lidar_phantom", row(), "lidar") == [] and expected("loss_10", row(), "lidar") == []


def _zara01_crossing(time_limit_s: float):
    """The zara01_00 crossing cut to time_limit_s: a short closed-loop episode for the fault tests."""
    from sim.crowd.scenario import Scenario, load_scenario

    base = load_scenario("zara01_00")
    return Scenario(base.name, base.scene, base.start_step, base.start_m, base.goal_m, time_limit_s=time_limit_s)


@pytest.mark.slow
def test_a_lidar_episode_with_faults_stops_for_silence_and_keeps_out_of_the_blind_sector(tmp_path):
    pytest.importorskip("mujoco")
    from sim.episodes.tasks import run_task, suite_task

    sc = _zara01_crossing(6.0)
    spec = "lidar_drop=1@1.5s+1.5s,lidar_phantom=0.3,lidar_blind=90"
    outcome = run_task(suite_task(sc, "cv", "lidar", out_dir=str(tmp_path / "ep"), fault_spec=spec, fault_seed=1))
    m, r = outcome.metrics, outcome.fault_report
    assert outcome.error == "" and not m.fell and m.at_fault_collisions == 0 and r["nonfinite_outputs"] == 0
    assert r["lidar"]["dropped"] == 15 and r["lidar"]["phantom"] > 0 and r["lidar"]["blinded"] > 0
    assert r["refused_by_reason"]["stale scan"] > 0 and r["perception_stops"] > 0  # silent: refused, then stopped
    assert r["free_space_limited"] > 0  # the blind sector: controls into it forbidden
    assert r["frames_logged"] == r["frames_sent"]


# ---- clock and monitor -----------------------------------------------------------------------------------


def test_jump_clock_and_stop_monitor():
    base = SimClock()
    jc = JumpClock(base, s_to_ns(1.0), -0.5)
    base.advance(s_to_ns(0.9))
    assert jc.now_ns() == s_to_ns(0.9)
    base.advance(s_to_ns(0.2))
    assert jc.now_ns() == s_to_ns(0.6)

    class Node:
        last_command = None

    @dataclass
    class Cmd:
        count: int

    node, mon = Node(), StopMonitor(0.02)
    for tick in range(100):  # commands every 10 ticks until tick 50, then a stop at tick 80
        t = tick * 2_000_000
        if tick % 10 == 0 and tick <= 50:
            node.last_command = Cmd(tick)
        mode, faults = (Mode.DRIVE, Fault.NONE) if tick < 80 else (Mode.STOP, Fault.COMMAND_TIMEOUT)
        mon.on_tick(t, node, VelocityCommand(t, 0.5 if tick < 80 else 0.0, 0.0, mode, faults))
    assert mon.failsafe_stops == 1 and mon.stop_reasons == {"command_timeout": 1}
    assert mon.fault_to_stop_periods == [pytest.approx(3.0)]
    assert mon.max_drive_gap_periods == pytest.approx(2.9)


# ---- one closed-loop episode -----------------------------------------------------------------------------


@pytest.mark.slow
def test_episode_with_faults_keeps_the_contract(tmp_path):
    pytest.importorskip("mujoco")
    from sim.episodes.tasks import run_task, suite_task

    sc = _zara01_crossing(5.0)
    spec = "loss=0.1,dup=0.05,host_restart@1.5s+0.5s,drop_frames=0.3,no_detections=0.2"
    outcome = run_task(suite_task(sc, "sg-lstm", "truth", out_dir=str(tmp_path / "ep"), fault_spec=spec, fault_seed=2))
    m, r = outcome.metrics, outcome.fault_report
    assert outcome.error == "" and not m.fell and r["host_restarts"] == 1 and r["nonfinite_outputs"] == 0
    assert r["frames_sent"] > 500 and r["frames_logged"] == r["frames_sent"]
    assert r["failsafe_stops"] >= 1 and r["fault_to_stop_periods_max"] <= 3.1 + 1e-6
    assert r["max_drive_gap_periods"] <= 3.1 + 1e-6
    # every dropped camera frame reached edge-run's gate as a frame without an image and was refused
    assert r["perception"]["dropped"] > 0 and r["refused_by_reason"]["no image"] == r["perception"]["dropped"]
    assert r["perception"]["no_detections"] > 0 and r["coasted"] > 0  # nobody reported: the tracks coasted
    assert (tmp_path / "ep" / CAN_LOG).is_file()


def _report(**over):
    r = {
        "failsafe_stops": 1, "fault_to_stop_periods_max": 3.0, "max_drive_gap_periods": 2.5, "nonfinite_outputs": 0,
        "stop_reasons": {"command_timeout": 1}, "frames_sent": 100, "frames_logged": 100, "serial": None,
        "frames_refused": 0, "perception_stops": 0, "counters": {},
    }
    r.update(over)
    return r


def test_fault_suite_rows_carry_the_issue_keys_and_the_verdict_names_each_broken_line():
    from sim.episodes.metrics import EpisodeMetrics
    from sim.suites.fault_suite import row_summary, stop_limit_periods, verdict

    def metrics(at_fault=0, base=0, fell=False):
        m = EpisodeMetrics("x_00", "x", success=not (at_fault or fell), at_fault_collisions=at_fault)
        m.at_fault_base, m.fell = base, fell
        return m

    limit = stop_limit_periods()
    none = row_summary("none", "", [(metrics(), _report()), (metrics(base=1), _report())])
    keys = {"fault", "episodes", "at_fault_collisions", "falls", "failsafe_stops", "fault_to_stop_periods_max",
            "frames_sent", "frames_logged"}
    assert keys <= set(none) and none["episodes"] == 2 and none["at_fault_base"] == 1
    assert none["frames_sent"] == none["frames_logged"] == 200 and verdict(none, None, limit) == []
    bad = row_summary(
        "loss", "loss=0.1",
        [(metrics(at_fault=1, fell=True), _report(fault_to_stop_periods_max=3.5, frames_logged=99))],
    )
    broken = "; ".join(verdict(bad, none, limit))
    needles = ("1 fall", "at-fault collisions 1 > fault-free 0", "a stop took 3.50", "frames logged 99 != sent 100")
    for needle in needles:
        assert needle in broken
    serial = row_summary("serial", "garbage=0.05", [(metrics(), _report(serial={}, frames_sent=None,
                                                                             frames_logged=None))])
    assert serial["frames_sent"] is None and verdict(serial, none, limit) == []  # MAVLink rows have no CAN log
