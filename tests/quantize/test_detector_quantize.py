"""quantize.detector.convert / onnx_export / `sgnav quantize --detector`: a randomly initialised tiny
checkpoint (with batch norm) converted end to end, bit-identical reruns, ONNX export parity."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from edge.model_file import decode_model_bytes, read_model_file
from edge.perception.detector import Detector
from edge.perception.detector_config import DetectorConfig
from edge.perception.detector_input import preprocess
from quantize.cli import main as quantize_main
from quantize.detector import convert as detector_convert
from quantize.detector.convert import DetectorQuantizeOptions, calibrate, float_tensors, net_bytes, quantize_detector
from quantize.detector.onnx_export import build_detector_onnx
from training.models.detector import DetectorNet, fold_batch_norm, preprocess_torch

TINY = DetectorConfig(
    in_channels=4, width_px=64, height_px=48, widths=(4, 8), extra_convs=1, spp_pools=(3, 5), neck_width=8, head_width=8
)


def frames(n, config=TINY, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, config.height_px, config.width_px, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 12.0, (n, config.height_px, config.width_px)).astype(np.float32)
    return rgb, depth


def trained_like_net(config=TINY, seed=0):
    """A BN net whose running statistics and affine parameters are not the identity (as after training)."""
    torch.manual_seed(seed)
    net = DetectorNet(config, batch_norm=True)
    rgb, depth = frames(4, config, seed)
    net.train()
    with torch.no_grad():
        net(preprocess_torch(torch.from_numpy(rgb), torch.from_numpy(depth), config))  # running stats move
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return net.eval()


@pytest.fixture
def checkpoint(tmp_path):
    net = trained_like_net()
    ck = tmp_path / "checkpoints" / "detector" / "detector.pt"
    ck.parent.mkdir(parents=True)
    torch.save(net.state_dict(), ck)
    cfg = {k: list(v) if isinstance(v, tuple) else v for k, v in TINY.to_dict().items()}
    ck.with_suffix(".json").write_text(json.dumps(cfg))
    return ck, net


def torch_head(net, rgb, depth):
    with torch.no_grad():
        return net(preprocess_torch(torch.from_numpy(rgb[None]), torch.from_numpy(depth[None]), net.config))[0].numpy()


def test_convert_end_to_end_is_deterministic_and_agrees_with_the_float_net(checkpoint, tmp_path):
    ck, net = checkpoint
    out = tmp_path / "models" / "detector.sgm"
    row = quantize_detector(ck, out)
    first = out.read_bytes()
    row2 = quantize_detector(ck, out)
    assert out.read_bytes() == first and row["sha256"] == row2["sha256"]
    assert row["bytes"] == len(first) < detector_convert.MAX_FILE_BYTES
    mf = read_model_file(out)
    assert mf.meta["layout"] == "sgnav-detector" and mf.meta["quant"]["activations"] == "float32"
    assert mf.tensors["head.weight_q"].dtype == np.int8
    assert mf.meta["source"]["checkpoint_sha256"] == detector_convert.file_sha256(ck)
    det = Detector.load(out)
    assert det.config == TINY
    rgb, depth = frames(1, seed=9)
    want = torch_head(net, rgb[0], depth[0])  # the BN net itself, eval mode
    got = det.forward(rgb[0], depth[0])
    assert np.abs(want).max() > 1e-2
    np.testing.assert_allclose(got, want, atol=0.02 * np.abs(want).max())


def test_file_budget_is_enforced(checkpoint, tmp_path):
    ck, _ = checkpoint
    with pytest.raises(ValueError, match="over the budget"):
        quantize_detector(ck, tmp_path / "d.sgm", max_bytes=1000)
    assert not (tmp_path / "d.sgm").exists()


def test_int8_activations_are_calibrated_on_dataset_frames(checkpoint, tmp_path, monkeypatch):
    ck, net = checkpoint
    rgb, depth = frames(6, seed=3)
    monkeypatch.setattr(detector_convert, "calibration_frames", lambda dataset, n: (rgb[:n], depth[:n], "test"))
    out = tmp_path / "detector8.sgm"
    quantize_detector(ck, out, DetectorQuantizeOptions(activations="int8", calib_frames=4))
    first = out.read_bytes()
    quantize_detector(ck, out, DetectorQuantizeOptions(activations="int8", calib_frames=4))
    assert out.read_bytes() == first
    det = Detector.load(out)
    assert det.activations == "int8"
    assert set(det.meta["quant"]["activation_scales"]) == {"stage1", "extra0", "neck", "head", "out"}
    want = torch_head(net, rgb[5], depth[5])
    np.testing.assert_allclose(det.forward(rgb[5], depth[5]), want, atol=0.05 * np.abs(want).max())


def test_cli_writes_the_detector_file_and_refuses_a_missing_checkpoint(checkpoint, tmp_path, capsys):
    ck, _ = checkpoint
    root = ck.parent.parent
    summary = tmp_path / "q.json"
    rc = quantize_main(["--detector", "--checkpoints", str(root), "--out", str(tmp_path / "m"), "--json", str(summary)])
    assert rc == 0
    assert (tmp_path / "m" / "detector.sgm").is_file()
    assert json.loads(summary.read_text())["files"][0]["model"] == "detector"
    rc = quantize_main(["--detector", "--checkpoints", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m")])
    assert rc == 2
    assert "no detector checkpoint" in capsys.readouterr().err


def session(graph):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.log_severity_level = 3
    return ort.InferenceSession(graph.SerializeToString(), so, providers=["CPUExecutionProvider"])


def test_onnx_float_and_int8_qdq_match_torch_and_the_edge_runtime():
    net = fold_batch_norm(trained_like_net(seed=1))
    rgb, depth = frames(5, seed=4)
    x = preprocess(rgb[4], depth[4], TINY)[None]
    want = torch_head(net, rgb[4], depth[4])
    fp32 = session(build_detector_onnx(float_tensors(net), TINY)).run(["head"], {"x": x})[0][0]
    np.testing.assert_allclose(fp32, want, rtol=1e-4, atol=1e-5)

    scales, _ = calibrate(net, rgb[:4], depth[:4], 100.0)
    blob = net_bytes(net, "int8", scales)
    tensors = dict(decode_model_bytes(blob).tensors)
    int8 = session(build_detector_onnx(tensors, TINY, act_scales=scales)).run(["head"], {"x": x})[0][0]
    edge8 = Detector.from_bytes(blob).forward(rgb[4], depth[4])
    scale = np.abs(want).max()
    assert np.abs(int8 - fp32).max() > 0  # really quantised
    np.testing.assert_allclose(int8, want, atol=0.05 * scale)
    np.testing.assert_allclose(int8, edge8, atol=0.02 * scale)  # the same integer scheme, up to rounding
    with pytest.raises(ValueError, match="int8 weight"):
        build_detector_onnx(float_tensors(net), TINY, act_scales=scales)


def test_runtime_bench_rows_for_every_runtime(checkpoint, tmp_path):
    from quantize.detector.bench import RUNTIMES, format_detector_report, run_detector_bench

    ck, _ = checkpoint
    doc = run_detector_bench(
        [1],
        reps=3,
        checkpoint=ck,
        models_root=tmp_path,
        dataset=tmp_path / "none",
        n_frames=2,
        progress=lambda msg: None,
    )
    rows = doc["rows"]
    assert [r["runtime"] for r in rows] == list(RUNTIMES)
    assert all(r["model"] == "detector" and r["p50_ms"] > 0 and r["threads"] == 1 for r in rows)
    fastest_peer = min(
        r["p50_ms"] for r in rows if r["runtime"] in ("torch-fp32", "torch-fp32-cl", "ort-fp32", "ort-int8")
    )
    for r in rows:
        assert r["ratio_to_fastest_peer"] == pytest.approx(r["p50_ms"] / fastest_peer)
    assert "random frames" in doc["detector"]["frames"]
    assert "edge-int8" in format_detector_report(rows, doc["detector"])
