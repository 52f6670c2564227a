"""`sgnav bench fuzz` at small budgets, plus hypothesis over the same parsers."""

import json

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.model_file import ModelFileError, decode_model_bytes
from firmware_bridge.errors import FrameError
from firmware_bridge.protocol.can_codec import decode_can_message, encode
from firmware_bridge.protocol.mavlink_codec import FIRMWARE_COMPONENT_ID, FIRMWARE_SYSTEM_ID, MavlinkCodec
from firmware_bridge.protocol.messages import Command
from training.studies import bench_fuzz


@pytest.mark.parametrize("target", ["can", "mavlink", "model", "predictor"])
def test_each_target_runs_its_budget_without_unhandled_errors(target):
    r = bench_fuzz.FUZZERS[target](400, seed=1)
    assert r["tried"] == 400 and r["errors"] == 0, r["error_examples"]
    assert r["refused"] + r["accepted"] == 400
    assert r["refused"] > 0  # the mutations do reach the checks
    assert not bench_fuzz.problems(r)


def test_can_fuzz_accepts_the_unmutated_share_and_no_corrupted_command():
    r = bench_fuzz.fuzz_can(3000, seed=2)
    assert r["accepted_corrupted"] == 0 and r["accepted"] > 0


def test_mavlink_fuzz_applies_only_setpoints_that_were_sent():
    r = bench_fuzz.fuzz_mavlink(600, seed=3)
    assert r["accepted"] > 0 and r["accepted_corrupted"] == 0 and r["node_invalid_frames"] > 0


def test_config_fuzz_refuses_every_bad_config_cleanly():
    r = bench_fuzz.fuzz_config(600, seed=0)
    assert r["errors"] == 0, r["error_examples"]


@pytest.mark.skipif(not bench_fuzz.replay_available(), reason="edge/replay/recording.py is not in this build")
def test_replay_fuzz_refuses_every_corrupted_sequence_cleanly():
    r = bench_fuzz.fuzz_replay(300, seed=0)
    assert r["errors"] == 0, r["error_examples"]


def test_main_writes_figures_and_fails_on_an_unknown_target(tmp_path, capsys):
    path = tmp_path / "fuzz.json"
    assert bench_fuzz.main(["--n", "200", "--targets", "can,mavlink,model", "--json", str(path)]) == 0
    doc = json.loads(path.read_text())
    assert [t["target"] for t in doc["targets"]] == ["can", "mavlink", "model"]
    assert all(t["tried"] == 200 for t in doc["targets"])
    assert "can" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        bench_fuzz.main(["--targets", "nope"])


# ---- hypothesis over the same parsers ----------------------------------------------------------------------


@settings(max_examples=400, deadline=None)
@given(
    st.integers(0, 2**29 - 1),
    st.binary(max_size=12),
    st.booleans(),
    st.booleans(),
)
def test_can_decoder_raises_only_frame_errors(can_id, data, ext, rtr):
    msg = can.Message(
        arbitration_id=can_id if ext else can_id % 2048, data=data[:8], is_extended_id=ext, is_remote_frame=rtr
    )
    try:
        decode_can_message(msg)
    except FrameError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 74), st.integers(0, 74))
def test_one_or_two_flipped_bits_of_a_command_are_always_refused(a, b):
    can_id, data = encode(Command(0.5, 0.1, 3))
    word = (int.from_bytes(data, "little") | can_id << 64) ^ (1 << a) ^ (1 << b)
    if a == b:
        return
    msg = can.Message(arbitration_id=word >> 64, data=(word & (2**64 - 1)).to_bytes(8, "little"), is_extended_id=False)
    with pytest.raises(FrameError):
        decode_can_message(msg)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=120), max_size=6))
def test_mavlink_decoder_never_raises(chunks):
    codec = MavlinkCodec(FIRMWARE_SYSTEM_ID, FIRMWARE_COMPONENT_ID)
    for chunk in chunks:
        for event in codec.decode(chunk):
            assert not isinstance(event, Exception) or isinstance(event, FrameError)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_model_file_decoder_raises_only_model_file_errors(blob):
    with pytest.raises(ModelFileError):
        decode_model_bytes(blob)
