"""The committed DBC is generated from protocol.spec and describes every frame."""

import cantools

from firmware_bridge.protocol.dbc import DBC_PATH, dbc_text, write_dbc
from firmware_bridge.protocol.spec import FINGERPRINT, FRAMES


def test_committed_dbc_equals_generated():
    assert DBC_PATH.read_text(encoding="ascii") == dbc_text(), (
        "sgnav.dbc is stale: run `python -m firmware_bridge.protocol.dbc`"
    )


def test_write_dbc_round_trips(tmp_path):
    path = write_dbc(tmp_path / "x.dbc")
    assert path.read_text(encoding="ascii") == dbc_text()


def test_cantools_sees_every_frame_as_specified():
    db = cantools.database.load_file(DBC_PATH)
    assert f"0x{FINGERPRINT:04X}" in db.version
    assert len(db.messages) == len(FRAMES)
    for frame in FRAMES:
        msg = db.get_message_by_frame_id(frame.can_id)
        assert msg.name == frame.name and msg.length == 8 and not msg.is_extended_frame
        assert msg.senders == [frame.sender]
        assert msg.cycle_time == (frame.period_ms or None)
        assert [s.name for s in msg.signals] == [s.name for s in frame.signals]
        for ours, theirs in zip(frame.signals, msg.signals, strict=True):
            assert (theirs.start, theirs.length, theirs.is_signed) == (
                ours.start_bit,
                ours.length,
                ours.signed,
            )
            assert theirs.byte_order == "little_endian"
            assert theirs.scale == ours.scale and theirs.offset == 0
            if (
                ours.minimum == ours.maximum == 0
            ):  # DBC reads [0|0] as "no range"; the comment says "must be 0"
                assert (theirs.minimum, theirs.maximum) == (None, None)
            else:
                assert (theirs.minimum, theirs.maximum) == (ours.minimum, ours.maximum)
            assert (theirs.unit or "") == ours.unit
            if ours.choices:
                assert {int(k): str(v) for k, v in theirs.choices.items()} == ours.choices
