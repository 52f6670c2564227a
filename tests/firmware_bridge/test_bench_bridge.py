"""`sgnav bench bridge` runs end to end (tiny sizes) and writes the JSON the issue specifies."""

import json

from firmware_bridge.bench import main


def test_bench_json_shape(tmp_path, capsys):
    out = tmp_path / "bridge.json"
    rc = main(["--seconds", "0.5", "--fuzz", "2000", "--latency-n", "50", "--json", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert set(result) == {"latency_us", "stream_period_ms", "logging", "fuzz", "flood"}
    assert set(result["latency_us"]) == {"virtual", "mavlink_pty"}
    for key in ("virtual", "mavlink_pty"):
        assert set(result["latency_us"][key]) == {"p50", "p99"}
    assert set(result["stream_period_ms"]) == {"p50", "p99", "max"}
    assert set(result["logging"]) == {"rate_hz", "sent", "logged", "lost"}
    assert result["logging"]["lost"] == 0 and result["logging"]["sent"] == result["logging"]["logged"]
    assert result["fuzz"] == {"tried": 2000, "accepted_invalid": 0}
    flood = result["flood"]
    assert set(flood) == {"rate_hz", "applied_age_ms", "stale_dropped"}
    assert set(flood["applied_age_ms"]) == {"p99", "max"}
    # a flood at the bus's full rate: far more frames than the 50 Hz stream, and the firmware drops the
    # commands it drains past; what it applied is younger than the failsafe's 3 periods (60 ms) by construction
    assert flood["rate_hz"] > 1000 and flood["stale_dropped"] > 0
    assert flood["applied_age_ms"]["p99"] <= flood["applied_age_ms"]["max"] < 60.0
    printed = capsys.readouterr().out
    assert "50 Hz stream period" in printed and "flood: applied command age" in printed
