"""The suite through edge-run's pipeline: argument errors, and one real episode's figures."""

from __future__ import annotations

import json

import pytest

from edge.run_folder import CAN_LOG
from sim.cli import main


def test_perception_needs_the_suite_and_known_names(capsys):
    assert main(["--scenario", "zara01_00", "--perception", "truth"]) == 2
    assert "add --suite" in capsys.readouterr().err
    assert main(["--suite", "--perception", "truth,radar"]) == 2
    assert "comma list of truth,detector" in capsys.readouterr().err
    assert main(["--suite", "--group-source", "boxes"]) == 2
    assert "--group-source goes with --suite --perception" in capsys.readouterr().err
    assert main(["--suite", "--perception", "truth", "--group-source", "boxes"]) == 2
    assert "--group-source goes with" in capsys.readouterr().err


def test_the_suite_refuses_an_unknown_group_source():
    from sim.edge_suite import run_edge_suite

    with pytest.raises(ValueError, match="group_source must be one of tracks, boxes"):
        run_edge_suite(("zara01",), 1, 0, ("detector",), group_source="labels")


def test_one_truth_episode_reports_the_suite_figures_and_stage_timing(tmp_path, capsys):
    out_json = tmp_path / "edge_suite.json"
    code = main(
        [
            "--suite",
            "--perception",
            "truth",
            "--scenes",
            "zara01",
            "--episodes-per-scene",
            "1",
            "--out",
            str(tmp_path / "runs"),
            "--json",
            str(out_json),
        ]
    )
    assert code == 0
    doc = json.loads(out_json.read_text())
    truth = doc["perceptions"]["truth"]
    assert truth["episodes"] == 1 and truth["per_scene"]["zara01"]["episodes"] == 1
    assert doc["group_source"] == "tracks"
    assert truth["falls"] == 0
    assert truth["frames"] > 100  # 30 fps over a crossing of several seconds
    assert set(truth["stages_ms_p99"]) >= {"tracker", "grouping", "predictor", "gvo"}
    assert (tmp_path / "runs" / "edge_suite" / "truth" / "zara01_00" / CAN_LOG).stat().st_size > 0
    assert "truth perception" in capsys.readouterr().out
