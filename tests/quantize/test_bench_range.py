"""`sgnav bench runtime`'s range-detector stage runs end to end on a tiny budget (figures present; no timing
is asserted, ever)."""

import json

import pytest

pytest.importorskip("mujoco")  # the sweeps are cast in the sim
pytest.importorskip("threadpoolctl")

from quantize.bench_range import format_range_report, run_range_bench  # noqa: E402
from quantize.bench_runtime import main as bench_runtime_main  # noqa: E402


def test_range_stage_figures_on_real_sim_sweeps():
    doc = run_range_bench(reps=3, n_sweeps=2)
    assert doc["scene"] == "students03-busiest" and doc["sweeps"] == 2 and doc["pattern"] == "5 x 432"
    assert doc["people"] > 30 and doc["returns"] > 1000 and doc["people_found"] > 5  # a real crowd in the sweep
    assert doc["reps"] == 3 and doc["threads"] == 1 and doc["target_ms"] == 1.0
    assert 0 < doc["p50_ms"] <= doc["p99_ms"] <= doc["max_ms"]
    assert doc["ratio_to_target"] == pytest.approx(doc["p50_ms"] / doc["target_ms"])
    report = format_range_report(doc)
    assert "range detector" in report and "target" in report and "ratio" in report
    assert "skipped" in format_range_report({"skipped": "no MuJoCo"})


def test_bench_runtime_range_alone_writes_its_json(tmp_path, capsys):
    out = tmp_path / "runtime.json"
    assert bench_runtime_main(["--range", "--range-reps", "3", "--threads", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["rows"] == [] and doc["range_detector"]["reps"] == 3
    assert "range detector (edge.perception.range_detector" in capsys.readouterr().out
