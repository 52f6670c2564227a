"""edge.predict.predictor: loading and refusing files, shapes and finiteness, sparse grid == dense grid,
entity formation, bad input, buffer growth. NumPy only (random well-formed model files)."""

import json
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.grouping.linking import link_groups
from edge.model_file import ModelFileError, decode_model_bytes, encode_model_bytes
from edge.predict.classical_predictor import ClassicalPredictor, load_predictor
from edge.predict.config import MODEL_POOLING, example_model
from edge.predict.grid import dense_grid, grid_pairs, heading_rotations
from edge.predict.predictor import Int8Predictor, form_entities

MODELS = tuple(MODEL_POOLING)


def scene(n, seed=0, obs_len=8, spread_m=12.0):
    """Pedestrians walking at 0.5-1.5 m/s, a third of them in labelled pairs walking together."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(0, spread_m, (n, 2))
    vel = rng.normal(0, 1, (n, 2))
    vel *= rng.uniform(0.5, 1.5, (n, 1)) * 0.4 / np.maximum(np.linalg.norm(vel, axis=1, keepdims=True), 1e-9)
    labels = -np.ones(n, np.int64)
    for k in range(0, n - 1, 3):  # pairs (k, k+1) side by side
        start[k + 1] = start[k] + [0.6, 0.0]
        vel[k + 1] = vel[k]
        labels[k] = labels[k + 1] = k
    t = np.arange(obs_len)[None, :, None]
    obs = start[:, None, :] + t * vel[:, None, :] + rng.normal(0, 0.01, (n, obs_len, 2))
    return obs, labels


def write(tmp_path, model="sg-lstm", name=None, **kw):
    tensors, meta = example_model(model, **kw)
    path = tmp_path / (name or f"{model}.sgm")
    path.write_bytes(encode_model_bytes(tensors, meta))
    return path


@pytest.fixture(scope="module")
def predictors(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    return {m: Int8Predictor.load(write(root, m)) for m in MODELS}


# ---------------------------------------------------------------- shapes, finiteness, determinism


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("n", [0, 1, 2, 7, 40])
def test_shapes_and_finite(predictors, model, n):
    p = predictors[model]
    obs, labels = scene(n, seed=n)
    mean, sigma, rho = p.predict(obs, labels, 0.4)
    assert mean.shape == (n, p.pred_len, 2) and sigma.shape == (n, p.pred_len, 2) and rho.shape == (n, p.pred_len)
    for a in (mean, sigma, rho):
        assert np.isfinite(a).all()
    assert (sigma > 0).all() and (np.abs(rho) <= 1).all()
    again = p.predict(obs.copy(), labels.copy(), 0.4)
    for x, y in zip((mean, sigma, rho), again, strict=True):
        np.testing.assert_array_equal(x, y)  # deterministic, buffers reused without leftovers


def test_scene_order_does_not_matter(predictors):
    p = predictors["s-lstm"]
    obs, labels = scene(25, seed=3)
    perm = np.random.default_rng(0).permutation(25)
    a = p.predict(obs, labels)[0]
    b = p.predict(obs[perm], labels[perm])[0]
    np.testing.assert_allclose(a[perm], b, atol=1e-5)


def test_buffers_grow_and_match(tmp_path):
    path = write(tmp_path)
    small, large = Int8Predictor.load(path, max_agents=4), Int8Predictor.load(path, max_agents=512)
    obs, labels = scene(60, seed=5)
    for x, y in zip(small.predict(obs, labels), large.predict(obs, labels), strict=True):
        np.testing.assert_array_equal(x, y)
    # and back to a small scene after growing
    obs2, labels2 = scene(3, seed=6)
    for x, y in zip(small.predict(obs2, labels2), large.predict(obs2, labels2), strict=True):
        np.testing.assert_array_equal(x, y)


def test_world_frame_gaussian_is_the_rotated_local_one(predictors):
    p = predictors["s-lstm"]
    obs, _ = scene(9, seed=2)
    mu, sig, rho, rot = p.predict_local(obs)
    mean, sig_w, rho_w = p.predict(obs)
    cov_l = np.stack([np.stack([sig[..., 0] ** 2, rho * sig[..., 0] * sig[..., 1]], -1),
                      np.stack([rho * sig[..., 0] * sig[..., 1], sig[..., 1] ** 2], -1)], -2)  # (n, L, 2, 2)
    cov_w = np.einsum("nba,nlbc,ncd->nlad", rot, cov_l, rot)  # R^T S R
    np.testing.assert_allclose(sig_w[..., 0], np.sqrt(cov_w[..., 0, 0]), rtol=1e-9)
    np.testing.assert_allclose(rho_w, cov_w[..., 0, 1] / (sig_w[..., 0] * sig_w[..., 1]), atol=1e-9)
    np.testing.assert_allclose(mean, obs[:, -1:, :] + np.einsum("nba,nlb->nla", rot, mu), atol=1e-9)


@pytest.mark.parametrize("model", ["lstm", "s-lstm"])
def test_int8_activations_run_close_to_float(tmp_path, model):
    pf = Int8Predictor.load(write(tmp_path, model, "f.sgm"))
    pq = Int8Predictor.load(write(tmp_path, model, "q.sgm", activations="int8"))
    assert pq.activations == "int8"
    obs, labels = scene(20, seed=1)
    a, b = pf.predict(obs, labels)[0], pq.predict(obs, labels)[0]
    assert np.isfinite(b).all()
    assert np.abs(a - b).max() < 0.2  # same weights; only the activation rounding differs


# ---------------------------------------------------------------- the sparse grid


def brute_force_cells(pos, rot, grid_size, cell_m):
    """(t, i, j) -> cell by a double loop over every pair (no prefilter)."""
    out = {}
    half = grid_size / 2.0
    for t in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            for j in range(pos.shape[1]):
                if i == j:
                    continue
                local = rot[i] @ (pos[t, j] - pos[t, i])
                bx, by = np.floor(local / cell_m + half)
                if 0 <= bx < grid_size and 0 <= by < grid_size:
                    out[(t, i, j)] = int(bx * grid_size + by)
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 14), seed=st.integers(0, 10**6), spread=st.sampled_from([2.0, 8.0, 30.0]),
       offset=st.sampled_from([0.0, 5e3, -7.5e4]))
def test_grid_pairs_equal_brute_force(n, seed, spread, offset):
    obs, _ = scene(n, seed=seed, spread_m=spread)
    obs = obs + offset
    rot = heading_rotations(obs, 0.05)
    pos = obs[:, 1:].transpose(1, 0, 2)
    vel = (obs[:, 1:] - obs[:, :-1]).transpose(1, 0, 2)
    gp = grid_pairs(pos, vel, rot, 4, 1.5, 0.4)
    t = np.repeat(np.arange(pos.shape[0]), np.diff(gp.step_start))
    got = {(int(a), int(b), int(c)): int(d) for a, b, c, d in zip(t, gp.i, gp.j, gp.cell, strict=True)}
    assert got == brute_force_cells(pos, rot, 4, 1.5)
    keys = t * n * n + gp.i * n + gp.j
    assert np.all(np.diff(keys) > 0)  # sorted by (t, i, j)


@pytest.mark.parametrize("seed", range(4))
def test_sparse_pooling_equals_dense_grid(predictors, seed):
    p = predictors["s-lstm"]
    cfg = p.config
    obs, _ = scene(18, seed=seed, spread_m=6.0)
    n, T1, H, A, C = obs.shape[0], obs.shape[1] - 1, cfg.hidden_dim, cfg.pool_embed_dim, cfg.n_cells
    rot = heading_rotations(obs, cfg.min_heading_disp_m)
    pairs = grid_pairs(obs[:, 1:].transpose(1, 0, 2), (obs[:, 1:] - obs[:, :-1]).transpose(1, 0, 2), rot,
                       cfg.grid_size, cfg.cell_m, cfg.disp_scale_m)
    assert pairs.n_pairs > 3 * n
    h_steps = np.random.default_rng(seed).uniform(-1, 1, (T1, n, H)).astype(np.float32)
    # dense reference: the (n, cells * (H + 5)) grid times the pool matrix in the PyTorch layout
    grid = dense_grid(pairs, h_steps, cfg.grid_size)  # (T1, n, C, H + 5)
    w_h = p.w_pool_h.reshape(H, C, A).transpose(2, 1, 0)  # (A, C, H)
    w_m = p.w_pool_m.reshape(A, C, 5)
    dense = np.einsum("tnch,ach->tan", grid[..., :H], w_h) + np.einsum("tncf,acf->tan", grid[..., H:], w_m)
    dense = np.maximum(dense + p.b_pool[None], 0.0)  # (T1, A, n)
    p._grow(n)
    p._grid_terms(pairs, n, T1)
    index = p._social_index(pairs, n, T1)
    pool_pre = p._view("pool_pre", T1, A, n)
    views = p._social_views(n, index.shape[1])
    for t in range(1, T1):
        a = np.zeros((A, n), np.float32)
        hT = np.ascontiguousarray(h_steps[t].T)
        p._social_pool(index[t], hT, a, pool_pre[t], views)
        np.testing.assert_allclose(a, dense[t], atol=2e-5)


# ---------------------------------------------------------------- entities


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 25), seed=st.integers(0, 10**6), n_labels=st.integers(1, 5),
       dv=st.sampled_from([0.15, np.inf]))
def test_entities_equal_link_groups_on_the_whole_scene(n, seed, n_labels, dv):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0, 6, (n, 8, 2))
    labels = rng.integers(-1, n_labels, n)
    ent, centroid, offset = form_entities(obs, labels, 0.4, 2.5, dv)
    vel = (obs[:, -1] - obs[:, -2]) / 0.4
    ref = link_groups(obs[:, -1], labels, 2.5, vel, dv) if n else np.zeros(0, np.int64)
    np.testing.assert_array_equal(ent, ref)
    if centroid is not None:
        for e in range(centroid.shape[0]):
            np.testing.assert_allclose(centroid[e], obs[ent == e].mean(axis=0))
        np.testing.assert_allclose(offset, obs[:, -1] - centroid[ent, -1])


def test_group_members_share_the_entity_prediction(predictors):
    p = predictors["sg-lstm"]
    obs, labels = scene(12, seed=4)
    mean, sigma, _ = p.predict(obs, labels, 0.4)
    ent, centroid, offset = form_entities(obs, labels, 0.4, 2.5, p.config.group_link_dv_mps)
    assert centroid is not None and centroid.shape[0] < 12
    ent_mean = p.predict_agents(centroid)[0]
    np.testing.assert_allclose(mean, ent_mean[ent] + offset[:, None], atol=1e-12)
    # nobody labelled: SG-LSTM is the network on every pedestrian
    np.testing.assert_array_equal(p.predict(obs, None)[0], p.predict_agents(obs)[0])


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad, what", [
    (lambda o: o[:, :5], "must be"),
    (lambda o: o[..., :1], "must be"),
    (lambda o: np.where(np.arange(o.size).reshape(o.shape) == 17, np.nan, o), "NaN or inf"),
    (lambda o: np.where(np.arange(o.size).reshape(o.shape) == 3, np.inf, o), "NaN or inf"),
    (lambda o: o + 2e5, "within"),
])
def test_bad_positions_are_refused(predictors, bad, what):
    obs, labels = scene(6)
    for p in predictors.values():
        with pytest.raises(ValueError, match=what):
            p.predict(bad(obs), labels, 0.4)


def test_bad_labels_and_dt_are_refused(predictors):
    p = predictors["sg-lstm"]
    obs, labels = scene(6)
    with pytest.raises(ValueError, match="labels"):
        p.predict(obs, labels[:3])
    with pytest.raises(ValueError, match="labels"):
        p.predict(obs, labels.astype(float))
    for dt in (0.0, -0.4, np.nan, 5.0):
        with pytest.raises(ValueError, match="dt_s"):
            p.predict(obs, labels, dt)


@pytest.mark.parametrize("kind", ["still", "teleport", "same_spot", "far_apart"])
def test_extreme_but_valid_scenes_give_finite_output(predictors, kind):
    rng = np.random.default_rng(0)
    obs = np.zeros((5, 8, 2))
    if kind == "teleport":  # 500 m per step
        obs = np.cumsum(rng.normal(0, 500, (5, 8, 2)), axis=1)
    elif kind == "same_spot":
        obs[:] = 3.0
    elif kind == "far_apart":
        obs = rng.uniform(-9e4, 9e4, (5, 1, 2)) + np.zeros((5, 8, 2))
    labels = np.zeros(5, np.int64)
    for p in predictors.values():
        for out in p.predict(obs, labels, 0.4):
            assert np.isfinite(out).all()


# ---------------------------------------------------------------- the loader refuses bad files


@pytest.fixture
def good(tmp_path):
    tensors, meta = example_model("sg-lstm")
    return tensors, meta, tmp_path / "m.sgm"


def refused(path, blob, match):
    path.write_bytes(blob)
    with pytest.raises(ModelFileError, match=match):
        Int8Predictor.load(path)


def test_loader_refusals(good):
    tensors, meta, path = good
    blob = encode_model_bytes(tensors, meta)
    refused(path, blob[:-40], "truncated")
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x10
    refused(path, bytes(flipped), "checksum")
    refused(path, blob[:8] + struct.pack("<I", 7) + blob[12:], "version 7")
    missing = dict(tensors)
    del missing["pool.motion.weight_q"]
    refused(path, encode_model_bytes(missing, meta), "missing tensor.*pool.motion.weight_q")
    extra = dict(tensors, bonus=np.zeros(3, np.float32))
    refused(path, encode_model_bytes(extra, meta), "unexpected tensor.*bonus")
    shape = dict(tensors, **{"head.weight_q": tensors["head.weight_q"][:, :10]})
    refused(path, encode_model_bytes(shape, meta), "head.weight_q.*shape")
    dtype = dict(tensors, **{"head.weight_q": tensors["head.weight_q"].astype(np.int16)})
    refused(path, encode_model_bytes(dtype, meta), "head.weight_q.*dtype")
    with pytest.raises(ModelFileError, match="cannot read"):
        Int8Predictor.load(path.with_name("absent.sgm"))


@pytest.mark.parametrize("edit, match", [
    (lambda m: m["backbone"].update(extra_knob=1), "unknown key.*extra_knob"),
    (lambda m: m["backbone"].pop("cell_m"), "missing key.*cell_m"),
    (lambda m: m["backbone"].update(decoder="rollout"), "decoder"),
    (lambda m: m["backbone"].update(hidden_dim=True), "hidden_dim"),
    (lambda m: m["backbone"].update(cell_m=-1.0), "cell_m"),
    (lambda m: m.update(model="x-lstm"), "model"),
    (lambda m: m.update(layout="something-else"), "layout"),
    (lambda m: m.pop("dt_s"), "dt_s"),
    (lambda m: m.update(dt_s="0.4"), "dt_s"),
    (lambda m: m["quant"].update(activations="int4"), "activations"),
    (lambda m: m["quant"].update(activations="int8"), "activation_scales"),
    (lambda m: m["quant"].update(scheme="int8-asymmetric"), "scheme"),
    (lambda m: m.update(pred_len=8), "pred_len"),
    (lambda m: m["input_norm"].update(disp_scale_m=1.0), "disp_scale_m"),
])
def test_meta_refusals(good, edit, match):
    tensors, meta, path = good
    meta = json.loads(json.dumps(meta))
    edit(meta)
    refused(path, encode_model_bytes(tensors, meta), match)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_files_are_refused_or_identical(good, data):
    """Random corruption: the loader either refuses with ModelFileError or (for bytes it never reads
    differently) loads the very same model; it never crashes otherwise and never runs a changed one."""
    tensors, meta, _ = good
    blob = bytearray(encode_model_bytes(tensors, meta))
    reference = decode_model_bytes(bytes(blob))
    kind = data.draw(st.sampled_from(["flip", "truncate", "splice"]))
    if kind == "flip":
        for pos in data.draw(st.lists(st.integers(0, len(blob) - 1), min_size=1, max_size=4)):
            blob[pos] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        blob = blob[: data.draw(st.integers(0, len(blob) - 1))]
    else:
        a = data.draw(st.integers(0, len(blob)))
        blob = blob[:a] + bytes(data.draw(st.binary(max_size=64))) + blob[a:]
    try:
        Int8Predictor.from_bytes(bytes(blob), where="<fuzz>")
    except ModelFileError:
        return
    got = decode_model_bytes(bytes(blob))
    assert got.meta == reference.meta
    for name, value in reference.tensors.items():
        np.testing.assert_array_equal(got.tensors[name], value)


# ---------------------------------------------------------------- classical predictors, one interface


@pytest.mark.parametrize("name", ["static", "cv", "linear"])
def test_classical_predictors_share_the_interface(name):
    p = load_predictor(name)
    assert isinstance(p, ClassicalPredictor)
    obs, labels = scene(5)
    mean, sigma, rho = p.predict(obs, labels, 0.4)
    assert mean.shape == (5, 12, 2) and sigma.shape == (5, 12, 2) and rho.shape == (5, 12)
    assert np.isfinite(mean).all() and (sigma > 0).all() and not rho.any()
    with pytest.raises(ValueError, match="finite"):
        p.predict(np.full((1, 8, 2), np.nan))


def test_load_predictor_reads_model_files(tmp_path):
    assert isinstance(load_predictor(write(tmp_path, "lstm")), Int8Predictor)


# ---------------------------------------------------------------- robot side: no torch


def test_predictor_runs_with_torch_and_onnxruntime_blocked(tmp_path):
    path = write(tmp_path)
    script = f"""
import sys
for name in ("torch", "mujoco", "onnxruntime", "onnx"):
    sys.modules[name] = None
import numpy as np
import edge.predict.predictor, edge.predict.classical_predictor, edge.predict.grid, edge.predict.config
import edge.int8_scheme
p = edge.predict.predictor.Int8Predictor.load({str(path)!r})
obs = np.cumsum(np.full((4, 8, 2), 0.4), axis=1) + np.arange(4)[:, None, None]
mean, sigma, rho = p.predict(obs, np.array([0, 0, -1, -1]), 0.4)
assert np.isfinite(mean).all() and mean.shape == (4, 12, 2)
assert not any(m in sys.modules and sys.modules[m] is not None for m in ("torch", "onnxruntime"))
print("ok")
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stdout + proc.stderr
