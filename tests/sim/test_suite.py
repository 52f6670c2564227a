"""`sgnav sim --suite`: edge-run's pipeline with SG-LSTM; argument errors, and one real episode's figures."""

from __future__ import annotations

import json

import pytest

from edge.runtime.run_folder import CAN_LOG
from sim.cli import main


def test_perception_needs_the_suite_and_known_names(capsys):
    assert main(["--scenario", "zara01_00", "--perception", "truth,detector"]) == 2
    assert "need --suite" in capsys.readouterr().err
    assert main(["--suite", "--perception", "truth,radar"]) == 2
    assert "perceptions must be a non-empty list of truth, detector" in capsys.readouterr().err
    assert main(["--suite", "--group-source", "boxes"]) == 2
    assert "--group-source goes with --perception" in capsys.readouterr().err
    assert main(["--suite", "--predictor", "oracle"]) == 2
    assert "unknown predictor 'oracle'" in capsys.readouterr().err
    assert main(["--scenario", "zara01_00", "--workers", "2"]) == 2
    assert "add --suite" in capsys.readouterr().err


def test_the_suite_refuses_an_unknown_group_source():
    from edge.runtime.build import PipelineConfig
    from edge.runtime.errors import StartupError

    with pytest.raises(StartupError, match="group source must be one of tracks, boxes"):
        PipelineConfig(perception="detector", group_source="labels")


@pytest.mark.slow
def test_one_truth_episode_reports_the_suite_figures_and_stage_timing(tmp_path, capsys):
    out_json = tmp_path / "edge_suite.json"
    code = main(
        [
            "--suite",
            "--perception",
            "truth",  # the default is sensors; this one checks the oracle's figures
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
    assert (doc["loop"], doc["predictor"], doc["perception"]) == ("edge-run", "sg-lstm", "truth")
    assert "cores" in doc["machine"] and doc["commit"]  # where the figures were measured
    truth = doc["perceptions"]["truth"]
    assert doc["episodes"] == truth["episodes"] and doc["success_rate"] == truth["success_rate"]
    assert [e["name"] for e in doc["per_episode"]] == ["zara01_00"]
    assert truth["episodes"] == 1 and truth["per_scene"]["zara01"]["episodes"] == 1
    assert doc["group_source"] == "tracks"
    assert truth["falls"] == 0
    assert truth["frames"] > 100  # 30 fps over a crossing of several seconds
    assert set(truth["stages_ms_p99"]) >= {"tracker", "grouping", "predictor", "gvo"}
    run = tmp_path / "runs" / "suite" / "truth" / "zara01_00"
    assert (run / CAN_LOG).stat().st_size > 0 and (run / "topdown.png").stat().st_size > 0
    meta = json.loads((run / "metrics.json").read_text())
    assert meta["predictor"] == "sg-lstm" and meta["model_files"]["model"].endswith("sg-lstm_zara1.sgm")
    assert "truth perception" in capsys.readouterr().out


@pytest.mark.slow
def test_two_workers_give_the_serial_runs_episodes():
    """Episodes are independent tasks: in 2 processes they give what one process gives, episode by episode.
    At 5 fps with constant-velocity prediction a frame has 200 ms of budget, so the overrun policy, the one
    timing-dependent part, does not act; the outcomes say when it did and those are told apart."""
    from sim.crowd.scenario import Scenario, load_scenario
    from sim.episodes.tasks import run_tasks, suite_task

    tasks = []
    for name in ("zara01_00", "eth_00"):
        base = load_scenario(name)
        sc = Scenario(name, base.scene, base.start_step, base.start_m, base.goal_m, time_limit_s=4.0)
        tasks.append(suite_task(sc, "cv", "truth", fps=5.0, appearance_seed=3))
    serial = run_tasks(tasks, workers=1)
    parallel = run_tasks(tasks, workers=2)
    assert [o.name for o in parallel] == ["zara01_00", "eth_00"]  # in task order, whichever finished first
    same = [(a, b) for a, b in zip(serial, parallel, strict=True) if not (a.overrun_acted or b.overrun_acted)]
    assert same, "the overrun policy acted in every episode: nothing to compare"
    for a, b in same:
        assert a.per_episode() == b.per_episode()
        assert a.metrics.events == b.metrics.events and a.timing["frames"] == b.timing["frames"]


@pytest.mark.slow
def test_episodes_on_a_local_ray_instance_match_the_serial_run():
    pytest.importorskip("ray")
    import ray

    from sim.crowd.scenario import Scenario, load_scenario
    from sim.episodes.tasks import run_tasks, suite_task

    base = load_scenario("zara01_00")
    sc = Scenario("zara01_00", base.scene, base.start_step, base.start_m, base.goal_m, time_limit_s=3.0)
    tasks = [suite_task(sc, "cv", "truth", fps=5.0, appearance_seed=3)]
    serial = run_tasks(tasks)
    try:
        on_ray = run_tasks(tasks, ray="local")
    finally:
        ray.shutdown()
    assert len(on_ray) == 1 and on_ray[0].name == "zara01_00"
    if not (serial[0].overrun_acted or on_ray[0].overrun_acted):
        assert on_ray[0].per_episode() == serial[0].per_episode()
    assert on_ray[0].metrics.sim_s == serial[0].metrics.sim_s and on_ray[0].error == ""
