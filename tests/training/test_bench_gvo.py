"""`sgnav bench gvo`, shortened: two real replay episodes end to end, and the JSON it writes."""

import json

import pytest

from training.studies.bench_gvo import main


@pytest.mark.slow
def test_two_episode_bench_writes_the_issue_json(tmp_path, capsys):
    out = tmp_path / "gvo.json"
    assert main(["--episodes", "2", "--timing-steps", "3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert list(report) == ["cv"]
    cv = report["cv"]
    assert set(cv) == {
        "episodes", "success_rate", "at_fault_collisions", "other_collisions",
        "group_splits", "min_distance_m", "time_ratio", "step_ms",
    }
    assert cv["episodes"] == 2
    assert 0.0 <= cv["success_rate"] <= 1.0
    counts = ("at_fault_collisions", "other_collisions", "group_splits")
    assert all(isinstance(cv[k], int) and cv[k] >= 0 for k in counts)
    assert cv["min_distance_m"] > 0.0
    assert set(cv["step_ms"]) == {"10", "50", "100"}
    assert all(set(v) == {"p50", "p99"} and 0 < v["p50"] <= v["p99"] for v in cv["step_ms"].values())
    printed = capsys.readouterr().out
    assert "eth" in printed and "hotel" in printed and "all" in printed
