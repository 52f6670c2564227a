"""Learned predictors: shapes, the pooling grid by hand, SG-LSTM vs S-LSTM, NLL closed form, training."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from training.data.agents import entity_agents, per_pedestrian_agents
from training.data.protocols import Protocol, WindowSet
from training.models import MODEL_NAMES, BackboneConfig, build_model
from training.models.backbone import bivariate_nll, grid_cells, heading_frames, scene_pairs

torch.set_num_threads(1)


def toy_scene(n=5, obs_len=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(n, 1, 2, generator=g) * 6.0
    vel = torch.randn(n, 1, 2, generator=g) * 0.4
    t = torch.arange(obs_len, dtype=torch.float32)[None, :, None]
    return start + t * vel + 0.02 * torch.randn(n, obs_len, 2, generator=g)


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("decoder", ["rollout", "direct"])
def test_forward_shapes_and_finite(name, decoder):
    obs = toy_scene()
    scene = torch.tensor([0, 0, 0, 1, 1])
    model = build_model(name, BackboneConfig(decoder=decoder, pred_len=12))
    out = model(obs, scene, 12)
    assert out["mu"].shape == (5, 12, 2) and out["sigma"].shape == (5, 12, 2)
    assert out["rho"].shape == (5, 12) and out["pred"].shape == (5, 12, 2)
    for v in out.values():
        assert torch.isfinite(v).all()
    assert (out["sigma"] > 0).all() and (out["rho"].abs() < 1).all()


def test_heading_frame_maps_last_step_to_plus_x():
    obs = torch.tensor([[[0.0, 0.0], [0.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]])  # north; standing still
    rot = heading_frames(obs, 0.05)
    np.testing.assert_allclose(rot[0] @ torch.tensor([0.0, 1.0]), [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rot[1], torch.eye(2))  # no heading: identity


def test_pooling_grid_two_by_two_by_hand():
    # agent 0 at the origin heading +x; 2x2 grid of 1 m cells spans [-1, 1) in both local axes.
    # cells are numbered (x bin) * 2 + (y bin): x bin 0 = behind, 1 = ahead; y bin 0 = right, 1 = left.
    pos = torch.tensor([[0.0, 0.0], [0.5, 0.5], [-0.5, 0.5], [0.2, 0.7], [1.5, 0.0]])
    rot = torch.eye(2).repeat(5, 1, 1)
    pi = torch.tensor([0, 0, 0, 0])
    pj = torch.tensor([1, 2, 3, 4])
    cell, inside, local = grid_cells(pos, rot, pi, pj, grid_size=2, cell_m=1.0)
    assert inside.tolist() == [True, True, True, False]
    assert cell[:3].tolist() == [3, 1, 3]
    model = build_model("s-lstm", BackboneConfig(grid_size=2, cell_m=1.0, hidden_dim=3, pool_motion=False))
    h = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0], [0, 0, 4.0], [9.0, 9, 9]])
    grid = model.pool_grid(h, pos, rot, pi, pj, torch.zeros(5, 2))
    expected = torch.zeros(5, 4, 3)
    expected[0, 3] = torch.tensor([1.0, 0, 4.0])  # neighbours 1 and 3 summed
    expected[0, 1] = torch.tensor([0, 2.0, 0])
    torch.testing.assert_close(grid, expected)
    occ = build_model("o-lstm", BackboneConfig(grid_size=2, cell_m=1.0)).pool_grid(h, pos, rot, pi, pj, None)
    assert occ[0].tolist() == [0.0, 1.0, 0.0, 2.0]


def test_pooling_grid_turns_with_the_agent():
    # agent heading +y: world (0, 0.5) is 0.5 m ahead -> local (0.5, 0) -> cell (1, 1) = 3;
    # world (0.5, -0.2) is local (-0.2, -0.5): behind and to the right -> cell (0, 0) = 0
    pos = torch.tensor([[0.0, 0.0], [0.0, 0.5], [0.5, -0.2]])
    rot = heading_frames(torch.tensor([[[0.0, -1.0], [0.0, 0.0]]] * 3), 0.05)
    cell, inside, local = grid_cells(pos, rot, torch.tensor([0, 0]), torch.tensor([1, 2]), 2, 1.0)
    torch.testing.assert_close(local, torch.tensor([[0.5, 0.0], [-0.2, -0.5]]))
    assert inside.all() and cell.tolist() == [3, 0]


def test_scene_pairs_only_within_scene():
    pi, pj = scene_pairs(torch.tensor([0, 1, 0, 1, 2]))
    pairs = set(zip(pi.tolist(), pj.tolist(), strict=True))
    assert pairs == {(0, 2), (2, 0), (1, 3), (3, 1)}


def tiny_windows(obs: np.ndarray, fut: np.ndarray, groups: np.ndarray) -> WindowSet:
    n = obs.shape[0]
    return WindowSet(Protocol("t", obs.shape[1], fut.shape[1]), obs, fut, np.arange(n), groups,
                     np.array([0, n]), np.array([0]), np.array([0.0]), np.array([0.4]), ("toy",), (True,), 2)


def test_sg_lstm_with_everyone_alone_is_s_lstm():
    obs = toy_scene(6).double().numpy()
    fut = np.zeros((6, 12, 2))
    ws = tiny_windows(obs, fut, -np.ones(6, np.int64))
    torch.manual_seed(0)
    s_model = build_model("s-lstm")
    sg_model = build_model("sg-lstm")
    sg_model.load_state_dict(s_model.state_dict())
    a_s, a_sg = per_pedestrian_agents(ws), entity_agents(ws)
    np.testing.assert_array_equal(a_s.obs_m, a_sg.obs_m)
    assert a_sg.n_members.tolist() == [1] * 6
    o = torch.tensor(obs, dtype=torch.float32)
    sc = torch.zeros(6, dtype=torch.long)
    torch.testing.assert_close(s_model(o, sc, 12)["pred"], sg_model(o, sc, 12)["pred"])


def test_sg_lstm_group_is_one_entity_at_the_centroid():
    obs = np.zeros((3, 8, 2))
    obs[0, :, 0] = obs[1, :, 0] = obs[2, :, 0] = np.arange(8) * 0.4
    obs[1, :, 1] = 1.0
    obs[2, :, 1] = 10.0  # same label but far away: its own entity
    ws = tiny_windows(obs, np.zeros((3, 12, 2)), np.array([5, 5, 5]))
    agents = entity_agents(ws)
    assert agents.obs_m.shape[0] == 2 and agents.n_members.tolist() == [2, 1]
    np.testing.assert_allclose(agents.obs_m[0, -1], [2.8, 0.5])
    np.testing.assert_allclose(agents.sample_offset_m[:2], [[0, -0.5], [0, 0.5]])


def test_nll_matches_closed_form_and_torch():
    target = torch.tensor([[0.3, -0.2]])
    mu = torch.tensor([[0.1, 0.1]])
    sigma = torch.tensor([[0.5, 0.8]])
    rho = torch.tensor([0.3])
    cov = torch.tensor([[0.25, 0.3 * 0.5 * 0.8], [0.3 * 0.5 * 0.8, 0.64]])
    ref = -torch.distributions.MultivariateNormal(mu[0], cov).log_prob(target[0])
    dx, dy = 0.2 / 0.5, -0.3 / 0.8
    by_hand = (math.log(2 * math.pi) + math.log(0.5 * 0.8) + 0.5 * math.log(1 - 0.09)
               + (dx * dx + dy * dy - 2 * 0.3 * dx * dy) / (2 * (1 - 0.09)))
    assert float(bivariate_nll(target, mu, sigma, rho)) == pytest.approx(float(ref), abs=1e-5)
    assert float(bivariate_nll(target, mu, sigma, rho)) == pytest.approx(by_hand, abs=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lstm", "sg-lstm"])
def test_twenty_training_steps_lower_the_loss(name, tmp_path):
    from training.predictors.train import TrainConfig, train

    cfg = TrainConfig(model=name, split="zara1", protocol="paper", epochs=1, max_steps=20, batch_agents=256,
                      lr=3e-3, patience=1)
    res = train(cfg, out_root=tmp_path, progress=False)
    import json

    log = json.loads(open(res["paths"]["log"]).read())
    steps = log["step_losses"]
    assert len(steps) == 20
    assert np.mean(steps[-5:]) < np.mean(steps[:5])
    assert (tmp_path / "paper" / f"{name}_zara1.pt").is_file()
    saved = json.loads(open(res["paths"]["config"]).read())
    assert saved["backbone"]["group_link_dv_mps"] == 0.15  # the paper protocol's validated rule


@pytest.mark.slow
def test_group_link_rule_per_protocol_and_override(tmp_path):
    from training.predictors.train import SG_LINK_DV_MPS, TrainConfig, train

    assert SG_LINK_DV_MPS == {"standard": 0.5, "paper": 0.15}
    cfg = TrainConfig(model="sg-lstm", split="zara1", protocol="standard", epochs=1, max_steps=2, batch_agents=256)
    import json

    res = train(cfg, out_root=tmp_path / "default", progress=False)
    assert json.loads(open(res["paths"]["config"]).read())["backbone"]["group_link_dv_mps"] == 0.5
    res = train(dataclasses.replace(cfg, group_link_dv_mps=0.3), out_root=tmp_path / "set", progress=False)
    assert json.loads(open(res["paths"]["config"]).read())["backbone"]["group_link_dv_mps"] == 0.3
    with pytest.raises(ValueError, match="TrainConfig.group_link_dv_mps"):  # never silently overridden
        train(dataclasses.replace(cfg, backbone=BackboneConfig(group_link_dv_mps=0.3)), out_root=tmp_path / "x")
    with pytest.raises(ValueError, match="finite speed"):
        train(dataclasses.replace(cfg, group_link_dv_mps=float("inf")), out_root=tmp_path / "y")
    # the other models keep the backbone default, so their shipped files do not change with the rule
    res = train(dataclasses.replace(cfg, model="lstm"), out_root=tmp_path / "lstm", progress=False)
    assert json.loads(open(res["paths"]["config"]).read())["backbone"]["group_link_dv_mps"] == 0.15
    with pytest.raises(ValueError, match="sg-lstm only"):
        train(dataclasses.replace(cfg, model="lstm", group_link_dv_mps=0.3), out_root=tmp_path / "z")


def _masked_grid(model, h, pos, rot, pi, pj, vel):
    """The grid as the pooling was written before PoolPlan: mask the pairs step by step."""
    c = model.config
    cell, inside, local = grid_cells(pos, rot, pi, pj, c.grid_size, c.cell_m)
    pi_in, pj_in = pi[inside], pj[inside]
    index = pi_in * c.n_cells + cell[inside]
    if c.pooling == "occupancy":
        return torch.zeros(h.shape[0] * c.n_cells).index_add_(0, index, torch.ones(index.shape[0]))
    feats = h[pj_in]
    if c.pool_motion:
        rel_vel = torch.einsum("pab,pb->pa", rot[pi_in], vel[pj_in]) / c.disp_scale_m
        feats = torch.cat([feats, local[inside] / c.cell_m, rel_vel, torch.ones(index.shape[0], 1)], dim=-1)
    return torch.zeros(h.shape[0] * c.n_cells, model.cell_features).index_add_(0, index, feats)


@pytest.mark.parametrize("pooling,motion", [("social", True), ("social", False), ("occupancy", False)])
def test_pool_plan_of_all_steps_is_bit_identical_to_masking_each_step(pooling, motion):
    obs = toy_scene(n=9, obs_len=8, seed=3) * 0.5  # dense enough that pairs fall in and out of the grid
    scene = torch.tensor([0, 0, 0, 0, 0, 1, 1, 1, 2])
    model = build_model("s-lstm", BackboneConfig(pooling=pooling, pool_motion=motion, grid_size=4, cell_m=0.5))
    rot = heading_frames(obs, 0.05)
    pi, pj = scene_pairs(scene)
    vel = obs[:, 1:] - obs[:, :-1]
    plan = model.pool_plan(obs[:, 1:], rot, pi, pj, vel)
    counts = []
    for t in range(vel.shape[1]):
        h = torch.randn(9, model.config.hidden_dim, requires_grad=True)
        new = model._grid(h, plan, t).reshape(-1)
        old = _masked_grid(model, h, obs[:, t + 1], rot, pi, pj, vel[:, t]).reshape(-1)
        assert torch.equal(new, old)
        counts.append(plan.index[t].shape[0])
        if pooling == "social":
            w = torch.randn(new.shape[0])
            g_new, = torch.autograd.grad((new * w).sum(), h)
            g_old, = torch.autograd.grad((old * w).sum(), h)
            assert torch.equal(g_new, g_old)  # training reproduces checkpoints made before the plan
    assert 0 < max(counts) < pi.shape[0]  # some pairs inside the grid, some outside (steps with none too)


class _MaskedEachStep(type(build_model("s-lstm"))):
    """The model as it pooled before PoolPlan: every step masks its own pairs."""

    def pool_plan(self, pos, rot, pi, pj, vel):
        return pos, rot, pi, pj, vel

    def _grid(self, h, plan, t):
        pos, rot, pi, pj, vel = plan
        grid = _masked_grid(self, h, pos[:, t], rot, pi, pj, None if vel is None else vel[:, t])
        return grid.view(h.shape[0], self.config.n_cells, *(() if self.config.pooling == "occupancy" else (-1,)))


@pytest.mark.parametrize("pooling,motion", [("social", True), ("social", False), ("occupancy", False)])
def test_model_outputs_and_parameter_gradients_equal_the_masked_model(pooling, motion):
    # scenes: dense, two singletons (no pairs), one far-apart pair (no pair inside the grid)
    obs = torch.cat([toy_scene(n=40, seed=5) * 0.5, toy_scene(n=2, seed=6) + 40.0,
                     torch.stack([toy_scene(n=1, seed=7)[0], toy_scene(n=1, seed=8)[0] + 30.0])])
    scene = torch.tensor([0] * 40 + [1, 2] + [3, 3])
    cfg = BackboneConfig(pooling=pooling, pool_motion=motion, decoder="direct", pred_len=12)
    torch.manual_seed(0)
    new = build_model("o-lstm" if pooling == "occupancy" else "s-lstm", cfg)
    ref = _MaskedEachStep(new.config)
    ref.load_state_dict(new.state_dict())
    grads = []
    for m in (new, ref):
        out = m(obs, scene, 12)
        loss = bivariate_nll(obs[:, -1:, :] + 0.3, out["mu"], out["sigma"], out["rho"]).mean() + out["pred"].sum()
        grads.append((out, torch.autograd.grad(loss, list(m.parameters()))))
    (out_new, g_new), (out_ref, g_ref) = grads
    for k in out_new:
        assert torch.equal(out_new[k], out_ref[k])
    assert all(torch.equal(a, b) for a, b in zip(g_new, g_ref, strict=True))
    assert any(a.abs().sum() > 0 for a in g_new[2:4])  # the pooling weights do receive gradient
    # the same model on the singletons alone: nobody has a neighbour, and nothing breaks
    alone = new(obs[40:42], torch.tensor([0, 1]), 12)
    assert torch.isfinite(alone["pred"]).all()


def test_training_on_given_tables_records_their_digest(tmp_path):
    import json

    from edge.replay.ethucy import load_split_tables
    from training.predictors.train import TrainConfig, data_sha256, tables_sha256, train

    tables = {"train": load_split_tables("zara1", "val"), "val": load_split_tables("zara1", "val")}
    cfg = TrainConfig(model="lstm", split="zara1", protocol="paper", epochs=1, max_steps=2, batch_agents=256)
    res = train(cfg, out_root=tmp_path, progress=False, tables=tables)
    saved = json.loads(open(res["paths"]["config"]).read())
    assert saved["train_data_sha256"] == tables_sha256(tables)
    assert saved["train_data_sha256"] != data_sha256("zara1")
    t = tables["val"][0]
    swapped = {"train": [], "val": [t, t]}  # the same tables in other parts, another step, no groups
    assert len({tables_sha256(d) for d in (tables, swapped, {"train": [dataclasses.replace(t, dt_s=0.5)],
                "val": [t]}, {"train": [dataclasses.replace(t, groups=[])], "val": [t]})}) == 4
    with pytest.raises(ValueError, match="'train' and 'val'"):
        train(cfg, out_root=tmp_path, progress=False, tables={"train": tables["train"]})


def test_residual_scale_shrinks_the_mean_toward_constant_velocity_only():
    from training.predictors.train import scale_residual

    obs, scene = toy_scene(n=6, obs_len=8, seed=9), torch.tensor([0, 0, 0, 1, 1, 1])
    torch.manual_seed(2)
    net = build_model("s-lstm", BackboneConfig(pred_len=12))
    with torch.no_grad():
        full = net(obs, scene, 12)
        scale_residual(net, 0.0)
        cv = net(obs, scene, 12)
        scale_residual(build_model("lstm", BackboneConfig(pred_len=12)), 0.5)  # another model: untouched here
    k = torch.arange(1, 13, dtype=torch.float32)[None, :, None]
    last = obs[:, -1] - obs[:, -2]
    torch.testing.assert_close(cv["pred"], obs[:, -1:, :] + k * last[:, None, :], atol=1e-5, rtol=0)
    assert torch.equal(cv["sigma"], full["sigma"]) and torch.equal(cv["rho"], full["rho"])
    assert (full["pred"] - cv["pred"]).abs().max() > 1e-3  # the residual was there before
    with pytest.raises(ValueError, match="direct decoder"):
        scale_residual(build_model("lstm", BackboneConfig(decoder="rollout")), 0.5)


@pytest.mark.slow
def test_training_picks_the_residual_scale_with_the_best_validation_ade(tmp_path):
    import json

    from training.predictors.train import RESIDUAL_SCALES, TrainConfig, calibrate_existing, train

    cfg = TrainConfig(model="lstm", split="zara1", protocol="paper", epochs=1, max_steps=20, batch_agents=256)
    res = train(cfg, out_root=tmp_path, progress=False)
    cal = json.loads(open(res["paths"]["config"]).read())["residual_calibration"]
    ades = {float(k): v for k, v in cal["val_ade"].items()}
    assert set(ades) == set(RESIDUAL_SCALES) and res["residual_scale"] == cal["scale"]
    assert ades[cal["scale"]] == min(ades.values())
    with pytest.raises(ValueError, match="already calibrated"):  # never folded in twice
        calibrate_existing("lstm", "zara1", "paper", tmp_path)


@pytest.mark.slow
def test_calibrating_an_older_checkpoint_folds_the_chosen_scale_into_its_head(tmp_path, monkeypatch):
    import json

    import training.predictors.train as tr

    monkeypatch.setattr(tr, "RESIDUAL_SCALES", (1.0,))  # train as before calibration existed
    cfg = tr.TrainConfig(model="lstm", split="zara1", protocol="paper", epochs=1, max_steps=20, batch_agents=256)
    res = tr.train(cfg, out_root=tmp_path, progress=False)
    meta_path = res["paths"]["config"]
    meta = json.loads(open(meta_path).read())
    trained_order = list(meta)
    del meta["residual_calibration"]
    open(meta_path, "w").write(json.dumps(meta))
    before, _ = tr.load_checkpoint("lstm", "zara1", "paper", tmp_path)
    monkeypatch.setattr(tr, "RESIDUAL_SCALES", (0.0, 0.5, 1.0))
    cal = tr.calibrate_existing("lstm", "zara1", "paper", tmp_path)
    after, meta = tr.load_checkpoint("lstm", "zara1", "paper", tmp_path)
    assert meta["residual_calibration"] == cal and cal["scale"] in (0.0, 0.5, 1.0)
    assert list(meta) == trained_order  # the same config layout as a checkpoint calibrated by train()
    tr.scale_residual(before, cal["scale"])
    for (k, a), b in zip(before.state_dict().items(), after.state_dict().values(), strict=True):
        assert torch.equal(a, b), k


@pytest.mark.slow
def test_calibrate_existing_cli_refuses_training_flags_and_skips_calibrated(tmp_path, capsys):
    from training.predictors.train import TrainConfig, train
    from training.train_cli import main

    assert main(["--model", "detector", "--calibrate-existing"]) == 2
    assert main(["--model", "lstm", "--epochs", "3", "--calibrate-existing"]) == 2
    assert "trains nothing" in capsys.readouterr().err
    cfg = TrainConfig(model="lstm", split="zara1", protocol="paper", epochs=1, max_steps=2, batch_agents=256)
    train(cfg, out_root=tmp_path, progress=False)
    assert main(["--model", "lstm", "--split", "zara1", "--protocol", "paper", "--out", str(tmp_path),
                 "--calibrate-existing"]) == 0
    assert "already calibrated: skipped" in capsys.readouterr().out
    # a checkpoint trained on other tables: its validation windows are unknown
    import json

    import training.predictors.train as tr

    tables = {"train": tr.load_split_tables("zara1", "val"), "val": tr.load_split_tables("zara1", "val")}
    res = train(cfg, out_root=tmp_path / "t", progress=False, tables=tables)
    meta = json.loads(open(res["paths"]["config"]).read())
    del meta["residual_calibration"]
    open(res["paths"]["config"], "w").write(json.dumps(meta))
    with pytest.raises(ValueError, match="not trained on the zara1 split"):
        tr.calibrate_existing("lstm", "zara1", "paper", tmp_path / "t")
