"""CAN logs: every python-can format, rotation, periodic flush, DBC decoding, and surviving SIGKILL."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import can
import cantools
import pytest

from firmware_bridge.errors import ConfigError
from firmware_bridge.host.can_log import SUFFIXES, CanLog
from firmware_bridge.protocol.can_codec import decode, encode
from firmware_bridge.protocol.dbc import DBC_PATH
from firmware_bridge.protocol.messages import Command, Fault, Mode, StatePose, StateTwist


def frames(n):
    out = []
    for i in range(n):
        message = (
            Command(0.001 * (i % 1000), -0.5, i % 16),
            StatePose(0.01 * i, -1.0, 0.5),
            StateTwist(0.2, 0.1, Mode.DRIVE, i % 16, Fault.NONE),
        )[i % 3]
        can_id, data = encode(message)
        out.append(
            can.Message(
                timestamp=1_700_000_000 + 0.001 * i,
                arbitration_id=can_id,
                data=data,
                is_extended_id=False,
                is_rx=i % 3 != 0,
                channel=0,
            )
        )
    return out


def read_all(paths):
    return [m for path in paths for m in can.LogReader(str(path))]


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_each_format_round_trips_and_decodes_with_the_dbc(tmp_path, suffix):
    sent = frames(300)
    with CanLog(tmp_path / f"can{suffix}") as log:
        for msg in sent:
            log.on_message_received(msg)
    back = read_all(log.paths)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ]
    db = cantools.database.load_file(DBC_PATH)
    for msg in back:
        ours = decode(msg.arbitration_id, msg.data)
        theirs = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        for name in ("speed_mps", "x_m", "vx_mps", "counter", "seq"):
            if hasattr(ours, name):
                assert abs(float(theirs[name]) - float(getattr(ours, name))) < 1e-9


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_rotation_by_size_keeps_every_frame_in_order(tmp_path, suffix):
    sent = frames(3000)
    log = CanLog(tmp_path / f"can{suffix}", max_bytes=8_000)
    for k in range(0, len(sent), 100):
        for msg in sent[k : k + 100]:
            log.on_message_received(msg)
        log.flush()
    log.stop()
    assert len(log.paths) > 2
    assert [p.name for p in log.paths[:3]] == [f"can{suffix}", f"can_001{suffix}", f"can_002{suffix}"]
    assert [bytes(m.data) for m in read_all(log.paths)] == [bytes(m.data) for m in sent]


def test_background_flush_makes_frames_readable_while_the_log_is_open(tmp_path):
    sent = frames(200)
    log = CanLog(tmp_path / "can.log", flush_interval_s=0.05)
    try:
        for msg in sent:
            log.on_message_received(msg)
        deadline = time.monotonic() + 5.0
        while log.flushed < len(sent) and time.monotonic() < deadline:  # no flush() call: the thread does it
            time.sleep(0.01)
        assert len(read_all(log.paths)) == len(sent)
    finally:
        log.stop()


def test_logconvert_reads_our_logs(tmp_path):
    sent = frames(100)
    with CanLog(tmp_path / "can.blf") as log:
        for msg in sent:
            log.on_message_received(msg)
    out = tmp_path / "converted.asc"
    proc = subprocess.run(
        [sys.executable, "-m", "can.logconvert", str(tmp_path / "can.blf"), str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert [bytes(m.data) for m in can.LogReader(str(out))] == [bytes(m.data) for m in sent]


def test_bad_config(tmp_path):
    with pytest.raises(ConfigError, match="suffix"):
        CanLog(tmp_path / "can.txt")
    with pytest.raises(ConfigError, match="flush_interval_s"):
        CanLog(tmp_path / "can.asc", flush_interval_s=0.5)


CHILD = textwrap.dedent("""
    import sys, time
    import can
    from firmware_bridge.host.can_log import CanLog
    log = CanLog(sys.argv[1], flush_interval_s=0.05)
    i, reported, t0 = 0, -1, time.monotonic()
    while True:
        target = int((time.monotonic() - t0) * 2000)  # 2000 frames/s, payload = frame number
        while i < target:
            msg = can.Message(timestamp=time.time(), arbitration_id=0x100, data=i.to_bytes(8, "little"),
                              is_extended_id=False, is_rx=bool(i % 2), channel=0)
            log.on_message_received(msg)
            i += 1
        flushed = log.flushed
        if flushed != reported:
            print(flushed, flush=True)
            reported = flushed
        time.sleep(0.001)
""")


def read_until_broken(path):
    """Frames up to the first unreadable record (a kill can cut the very last write short)."""
    out = []
    try:
        for msg in can.LogReader(str(path)):
            out.append(msg)
    except Exception as exc:  # any parse error ends the readable part
        print(f"log ends with an unreadable record: {exc!r}")
    return out


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_log_survives_sigkill(tmp_path, suffix):
    path = tmp_path / f"killed{suffix}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        for line in proc.stdout:
            flushed = int(line)
            if flushed >= 1000:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL and flushed >= 1000
    back = read_until_broken(path)
    assert len(back) >= flushed
    assert [int.from_bytes(m.data, "little") for m in back[:flushed]] == list(range(flushed))
