"""quantize: bit-identical files, parity of the NumPy int8 runtime with the fake-quant reference on a
small trained model, the ONNX graphs, `sgnav eval --runtime edge`'s hook, the CLI, the bench's JSON, and
the shipped models/."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from edge.model_file import decode_model_bytes, read_model_file  # noqa: E402
from edge.paths import MODELS_DIR, model_path  # noqa: E402
from edge.predict.config import NetConfig  # noqa: E402
from edge.predict.predictor import Int8Predictor  # noqa: E402
from edge.replay.ethucy import load_split_tables  # noqa: E402
from quantize.cli import main as quantize_main  # noqa: E402
from quantize.predictor.convert import QuantizeOptions, file_sha256, quantized_bytes  # noqa: E402
from quantize.predictor.fake_quant import FakeQuantNet  # noqa: E402
from quantize.predictor.parity import PARITY_LIMIT_M, parity_one, reference_predictions  # noqa: E402
from training.data.protocols import get_protocol, sample_windows  # noqa: E402
from training.models import BackboneConfig, build_model  # noqa: E402
from training.predictors.edge_eval import load_edge_predictor, predict_windows_edge  # noqa: E402
from training.predictors.train import CHECKPOINTS, TrainConfig, checkpoint_paths, load_checkpoint, train  # noqa: E402

MODELS = ("lstm", "o-lstm", "s-lstm", "sg-lstm")


def random_checkpoint(root: Path, model: str, split: str, protocol: str, seed: int = 0) -> None:
    """An untrained model with perturbed weights, saved the way `training.predictors.train` saves checkpoints."""
    proto = get_protocol(protocol)
    torch.manual_seed(seed)
    net = build_model(model, BackboneConfig(pred_len=proto.pred_len))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    paths = checkpoint_paths(model, split, protocol, root)
    paths["weights"].parent.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), paths["weights"])
    meta = {"model": model, "split": split, "protocol": protocol, "obs_len": proto.obs_len,
            "pred_len": proto.pred_len, "backbone": net.config.to_dict(), "train_data_sha256": "ab" * 32,
            "best_epoch": 0, "best_val_ade": 1.0}
    paths["config"].write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def ck_root(tmp_path_factory):
    """A briefly trained SG-LSTM (standard, zara1) plus random-weight checkpoints of the others."""
    root = tmp_path_factory.mktemp("checkpoints")
    torch.set_num_threads(1)
    train(TrainConfig(model="sg-lstm", split="zara1", protocol="standard", epochs=1, max_steps=15), out_root=root,
          progress=False)
    for model in ("lstm", "o-lstm", "s-lstm"):
        random_checkpoint(root, model, "zara1", "standard", seed=MODELS.index(model))
    random_checkpoint(root, "sg-lstm", "zara1", "paper", seed=7)
    return root


@pytest.fixture(scope="module")
def models_root(ck_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("models")
    assert quantize_main(["--checkpoints", str(ck_root), "--out", str(out), "--splits", "zara1",
                          "--protocols", "standard"]) == 0
    assert quantize_main(["--checkpoints", str(ck_root), "--out", str(out), "--models", "sg-lstm",
                          "--splits", "zara1", "--protocols", "paper"]) == 0
    return out


@pytest.fixture(scope="module")
def zara1_test():
    return sample_windows(load_split_tables("zara1", "test"), get_protocol("standard"))


# ---------------------------------------------------------------- files


@pytest.mark.slow
def test_quantize_is_bit_identical(ck_root, models_root, tmp_path):
    again = tmp_path / "again"
    assert quantize_main(["--checkpoints", str(ck_root), "--out", str(again), "--splits", "zara1",
                          "--protocols", "standard"]) == 0
    for model in MODELS:
        a = model_path(model, "zara1", "standard", models_root).read_bytes()
        assert a == model_path(model, "zara1", "standard", again).read_bytes()
    opts = QuantizeOptions(activations="int8", calib_windows=40)
    assert quantized_bytes("s-lstm", "zara1", "standard", ck_root, opts) == \
        quantized_bytes("s-lstm", "zara1", "standard", ck_root, opts)


def test_file_contents(ck_root, models_root):
    path = model_path("sg-lstm", "zara1", "standard", models_root)
    mf = read_model_file(path)
    assert path.stat().st_size <= 150 * 1024
    meta = mf.meta
    ck = checkpoint_paths("sg-lstm", "zara1", "standard", ck_root)
    assert meta["source"]["checkpoint_sha256"] == file_sha256(ck["weights"])
    assert meta["source"]["train_data_sha256"] == json.loads(ck["config"].read_text())["train_data_sha256"]
    assert (meta["obs_len"], meta["pred_len"], meta["dt_s"]) == (8, 12, 0.4)
    assert meta["quant"]["activations"] == "float32"
    assert all(v.dtype == np.int8 for k, v in mf.tensors.items() if k.endswith("_q"))
    assert all(v.dtype == np.float32 for k, v in mf.tensors.items() if not k.endswith("_q"))
    net, _ = load_checkpoint("sg-lstm", "zara1", "standard", ck_root)
    w = net.state_dict()["head.weight"].numpy()
    deq = mf.tensors["head.weight_scale"][:, None] * mf.tensors["head.weight_q"]
    assert np.abs(w - deq).max() <= mf.tensors["head.weight_scale"].max() / 2 + 1e-7


def test_cli_refuses_missing_checkpoints(tmp_path, capsys):
    assert quantize_main(["--checkpoints", str(tmp_path), "--out", str(tmp_path / "m"), "--models", "lstm",
                          "--splits", "eth", "--protocols", "standard"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert quantize_main(["--checkpoints", str(tmp_path), "--out", str(tmp_path / "m"), "--models", "lstm",
                          "--splits", "eth", "--protocols", "standard", "--skip-missing"]) == 0
    assert quantize_main(["--models", "x-lstm"]) == 2


# ---------------------------------------------------------------- parity


def test_parity_trained_sg_lstm_full_test_split(ck_root, models_root):
    row = parity_one("sg-lstm", "zara1", "standard", models_root, ck_root)
    assert row["samples"] > 2000
    assert row["max_abs_vs_reference_m"] <= PARITY_LIMIT_M
    assert row["ade_rel"] <= 0.01 and row["fde_rel"] <= 0.01


@pytest.mark.parametrize("model", ["lstm", "o-lstm", "s-lstm"])
def test_parity_other_models(models_root, zara1_test, model):
    path = model_path(model, "zara1", "standard", models_root)
    sub = sample_windows(load_split_tables("zara1", "test")[:1], get_protocol("standard"))
    edge = predict_windows_edge(Int8Predictor.load(path), sub)
    ref = reference_predictions(FakeQuantNet(read_model_file(path)), model, sub)
    assert np.abs(edge - ref).max() <= PARITY_LIMIT_M


def test_parity_paper_protocol(models_root):
    path = model_path("sg-lstm", "zara1", "paper", models_root)
    ws = sample_windows(load_split_tables("zara1", "test")[:1], get_protocol("paper"))
    edge = predict_windows_edge(Int8Predictor.load(path), ws)
    ref = reference_predictions(FakeQuantNet(read_model_file(path)), "sg-lstm", ws)
    assert edge.shape == ws.fut_m.shape and np.abs(edge - ref).max() <= PARITY_LIMIT_M


def test_int8_activations_parity(ck_root, zara1_test):
    """int8 activations: the reference rounds the same values; NumPy's and torch's tanh/sigmoid differ in
    the last bit, which can move a value across a rounding boundary, so the bound is looser."""
    blob = quantized_bytes("s-lstm", "zara1", "standard", ck_root, QuantizeOptions("int8", calib_windows=40))
    mf = decode_model_bytes(blob)
    p = Int8Predictor.from_bytes(blob)
    assert p.activations == "int8" and set(mf.meta["quant"]["activation_scales"]) == {"e", "a", "h"}
    sub = sample_windows(load_split_tables("zara1", "test")[:1], get_protocol("standard"))
    edge = predict_windows_edge(p, sub)
    ref = reference_predictions(FakeQuantNet(mf), "s-lstm", sub)
    assert np.abs(edge - ref).max() <= 2e-3


@pytest.mark.parametrize("model", MODELS)
def test_fake_quant_reference_is_the_pytorch_model(ck_root, model):
    """With the float weights (unit scales) the reference computes what TrajectoryLSTM computes."""
    from quantize.predictor.onnx_export import float_tensors
    from training.studies.scenes_synthetic import synthetic_scene

    net, _ = load_checkpoint(model, "zara1", "standard", ck_root)
    cfg = NetConfig.from_dict(net.config.to_dict())
    mf = decode_model_bytes(quantized_bytes(model, "zara1", "standard", ck_root))
    ref = FakeQuantNet(type(mf)(mf.meta, float_tensors(net.state_dict(), cfg), "", 1))
    obs, _ = synthetic_scene(30, 8, seed=4)
    with torch.no_grad():
        want = net(torch.tensor(obs, dtype=torch.float32), torch.zeros(30, dtype=torch.long), 12)["pred"].numpy()
    assert np.abs(ref.predict_world(obs, np.zeros(30, np.int64)) - want).max() < 1e-4


# ---------------------------------------------------------------- ONNX


@pytest.mark.parametrize("model", MODELS)
def test_onnx_graphs(ck_root, models_root, model):
    ort = pytest.importorskip("onnxruntime")
    from quantize.predictor.onnx_export import build_onnx, float_tensors, scene_pair_indices
    from training.studies.scenes_synthetic import synthetic_scene

    net, _ = load_checkpoint(model, "zara1", "standard", ck_root)
    cfg = NetConfig.from_dict(net.config.to_dict())
    obs, _ = synthetic_scene(25, 8, seed=2)
    feeds = {"obs": obs.astype(np.float32)}
    if cfg.pooling != "none":
        feeds["pair_i"], feeds["pair_j"] = scene_pair_indices(25)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.log_severity_level = 3
    fp32 = build_onnx(float_tensors(net.state_dict(), cfg), cfg, 8, model)
    pred = ort.InferenceSession(fp32.SerializeToString(), so).run(["pred"], feeds)[0]
    with torch.no_grad():
        want = net(torch.tensor(obs, dtype=torch.float32), torch.zeros(25, dtype=torch.long), 12)["pred"].numpy()
    assert np.abs(pred - want).max() < 1e-4
    mf = read_model_file(model_path(model, "zara1", "standard", models_root))
    scales = {k: 1.0 / 127 if k == "h" else 8.0 / 127 for k in ("e", "a", "h", "grid_h", "grid_m", "occ")}
    int8 = build_onnx(dict(mf.tensors), cfg, 8, model, act_scales=scales)
    ops = {n.op_type for n in int8.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    pred8 = ort.InferenceSession(int8.SerializeToString(), so).run(["pred"], feeds)[0]
    assert np.isfinite(pred8).all() and np.abs(pred8 - want).max() < 0.5


# ---------------------------------------------------------------- sgnav eval --runtime edge


def test_load_edge_predictor(models_root, zara1_test):
    predict = load_edge_predictor("sg-lstm", "zara1", get_protocol("standard"), root=models_root)
    out = predict(zara1_test)
    assert out.shape == zara1_test.fut_m.shape and np.isfinite(out).all()
    with pytest.raises(FileNotFoundError, match="sgnav quantize"):
        load_edge_predictor("sg-lstm", "eth", "standard", root=models_root)


# ---------------------------------------------------------------- sgnav bench runtime


@pytest.mark.slow
def test_bench_runtime_json(ck_root, models_root, tmp_path):
    from quantize.bench_runtime import format_report, run_bench
    from quantize.predictor.runtimes import RUNTIMES

    doc = run_bench(["sg-lstm", "s-lstm"], "standard", "zara1", [1], reps=2, sizes=[10], dense_windows=1,
                    runtimes=RUNTIMES, checkpoint_root=ck_root, models_root=models_root, activation_study=False,
                    progress=lambda _msg: None, calib_windows=20)
    assert isinstance(doc["sgemm_peak_gflops"], float) and doc["sgemm_peak_gflops"] > 0
    keys = {"model", "scene", "n", "threads", "runtime", "p50_ms", "p99_ms"}
    assert len(doc["rows"]) == 2 * 2 * len(RUNTIMES)
    for row in doc["rows"]:
        assert keys <= set(row) and row["runtime"] in RUNTIMES and row["scene"] in ("univ-dense", "synthetic")
        assert row["p50_ms"] > 0 and row["p99_ms"] >= row["p50_ms"]
    json.dumps(doc)
    report = format_report(doc)
    assert "SG-LSTM / S-LSTM" in report and "per-call floor" in report
    es = doc["entity_study"]
    assert {"s-lstm", "sg-lstm"} <= set(es["floor_ms"]) and set(es["window_ms"]) == {"s-lstm", "sg-lstm"}
    assert all(v > 0 for v in [*es["floor_ms"].values(), *es["window_ms"].values()])
    assert math.isfinite(es["sg_over_s_above_floor"])


# ---------------------------------------------------------------- what is shipped


SHIPPED = sorted(MODELS_DIR.glob("*/*.sgm"))


@pytest.mark.parametrize("path", SHIPPED, ids=[f"{p.parent.name}/{p.name}" for p in SHIPPED])
def test_shipped_models_load_and_regenerate(path):
    p = Int8Predictor.load(path)
    assert path.stem == f"{p.name}_{p.meta['split']}" and path.parent.name == p.meta["protocol"]
    if p.name == "sg-lstm":
        assert path.stat().st_size <= 150 * 1024
    ck = checkpoint_paths(p.name, p.meta["split"], p.meta["protocol"], CHECKPOINTS)
    if not ck["weights"].is_file():
        pytest.skip("checkpoint not present (checkpoints/ is not in git)")
    if file_sha256(ck["weights"]) != p.meta["source"]["checkpoint_sha256"]:
        pytest.fail(f"{path} was made from another checkpoint than {ck['weights']}: run `make quantize`")
    if p.name in ("sg-lstm",) or p.meta["split"] == "zara1":  # regenerating all 40 would take ~20 s
        assert quantized_bytes(p.name, p.meta["split"], p.meta["protocol"], CHECKPOINTS) == path.read_bytes()
