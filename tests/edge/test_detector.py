"""The detector: input tensor, head decoding and NMS, the PyTorch module and its batch-norm folding,
the NumPy runtime against PyTorch (float path) and against itself (int8), model-file refusals."""

import json

import numpy as np
import pytest
import torch

from edge.perception.detector_config import CLASSES, OUT_CHANNELS, DetectorConfig, conv_layout
from edge.perception.detector_decode import DecodeConfig, box_iou, decode, max3x3, nms
from edge.perception.detector_input import DetectorInputError, preprocess
from training.models.detector import DetectorNet, fold_batch_norm, preprocess_torch

TINY = DetectorConfig(
    width_px=64, height_px=48, widths=(4, 8), extra_convs=1, spp_pools=(3, 5), neck_width=8, head_width=8
)
TINY_RGBD = DetectorConfig(**{**TINY.to_dict(), "in_channels": 4})
PERSON, GROUP = CLASSES.index("person"), CLASSES.index("group")


def frame(config, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (config.height_px, config.width_px, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 12.0, (config.height_px, config.width_px)).astype(np.float32)
    return rgb, depth


# ---------------------------------------------------------------- config


def test_config_round_trips_through_json_lists():
    cfg = DetectorConfig(in_channels=4, widths=(8, 16), spp_pools=(3,))
    back = DetectorConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and isinstance(back.widths, tuple)


# ---------------------------------------------------------------- input tensor


def test_preprocess_scales_rgb_and_depth_and_zeroes_missing_depth():
    rgb, depth = frame(TINY_RGBD)
    depth[0, 0], depth[0, 1], depth[0, 2], depth[0, 3] = np.nan, np.inf, -1.0, 0.0
    x = preprocess(rgb, depth, TINY_RGBD)
    assert x.shape == (4, TINY.height_px, TINY.width_px) and x.dtype == np.float32
    np.testing.assert_allclose(x[:3], rgb.transpose(2, 0, 1) / 255.0, rtol=1e-6)
    np.testing.assert_allclose(x[3, 1:], depth[1:] / TINY.depth_scale_m, rtol=1e-6)
    assert (x[3, 0, :4] == 0).all()


def test_preprocess_torch_is_bit_identical_to_numpy():
    frames = [frame(TINY_RGBD, seed) for seed in range(2)]
    rgb = np.stack([f[0] for f in frames])
    depth = np.stack([f[1] for f in frames])
    depth[1, 3, 3] = np.nan
    x = preprocess_torch(torch.from_numpy(rgb), torch.from_numpy(depth), TINY_RGBD).numpy()
    for b in range(2):
        assert np.array_equal(x[b], preprocess(rgb[b], depth[b], TINY_RGBD))
    x3 = preprocess_torch(torch.from_numpy(rgb), None, TINY).numpy()
    assert np.array_equal(x3[0], preprocess(rgb[0], None, TINY))


@pytest.mark.parametrize(
    "rgb, depth, match",
    [
        (np.zeros((48, 64, 3), np.float32), np.ones((48, 64), np.float32), "uint8"),
        (np.zeros((64, 48, 3), np.uint8), np.ones((48, 64), np.float32), r"\(48, 64, 3\)"),
        (np.zeros((48, 64, 4), np.uint8), np.ones((48, 64), np.float32), "rgb"),
        (np.zeros((48, 64, 3), np.uint8), None, "depth_m is None"),
        (np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float64), "float32"),
        (np.zeros((48, 64, 3), np.uint8), np.ones((48, 63), np.float32), "depth_m"),
    ],
)
def test_preprocess_refuses_wrong_frames(rgb, depth, match):
    with pytest.raises(DetectorInputError, match=match):
        preprocess(rgb, depth, TINY_RGBD)


# ---------------------------------------------------------------- decoding


def empty_head(config, logit=-20.0):
    hg, wg = config.grid_hw
    head = np.zeros((OUT_CHANNELS, hg, wg), np.float32)
    head[0:2] = logit
    return head


def put_box(head, cls, gx, gy, off_xy, size_cells, logit=3.0):
    head[cls, gy, gx] = logit
    o = 2 + 2 * cls
    head[o, gy, gx], head[o + 1, gy, gx] = off_xy
    s = 6 + 2 * cls
    head[s, gy, gx], head[s + 1, gy, gx] = np.log(size_cells[0]), np.log(size_cells[1])


def test_decode_one_box_per_class_at_the_contract_geometry():
    cfg = TINY  # stride 4, grid 12 x 16
    head = empty_head(cfg)
    put_box(head, PERSON, gx=5, gy=3, off_xy=(0.5, 0.25), size_cells=(2.0, 4.0), logit=2.0)
    put_box(head, GROUP, gx=10, gy=8, off_xy=(0.0, 0.5), size_cells=(3.0, 1.0), logit=1.0)
    dets = decode(head, cfg, DecodeConfig(score_threshold=0.3))
    assert dets.classes.tolist() == [PERSON, GROUP]  # best score first
    np.testing.assert_allclose(dets.scores, 1 / (1 + np.exp([-2.0, -1.0])), rtol=1e-6)
    # person: centre ((5.5) * 4, (3.25) * 4) = (22, 13), size (8, 16)
    np.testing.assert_allclose(dets.boxes_px[0], [18, 5, 26, 21], atol=1e-4)
    # group: centre (40, 34), size (12, 4)
    np.testing.assert_allclose(dets.boxes_px[1], [34, 32, 46, 36], atol=1e-4)
    assert dets.boxes_px.dtype == np.float32 and dets.classes.dtype == np.int64


def test_decode_threshold_peaks_and_clipping():
    cfg = TINY
    head = empty_head(cfg)
    put_box(head, PERSON, gx=0, gy=0, off_xy=(0.0, 0.0), size_cells=(4.0, 4.0), logit=2.0)
    head[PERSON, 0, 1] = 1.5  # neighbour of the peak, lower: not a peak of its own
    head[PERSON, 5, 5] = -1.0  # below the threshold (score 0.27)
    dets = decode(head, cfg, DecodeConfig(score_threshold=0.3))
    assert len(dets.scores) == 1
    np.testing.assert_allclose(dets.boxes_px[0], [0, 0, 8, 8], atol=1e-5)  # clipped to the image
    assert len(decode(empty_head(cfg), cfg, DecodeConfig()).scores) == 0


def test_decode_huge_or_garbage_sizes_stay_inside_the_image():
    cfg = TINY
    head = empty_head(cfg)
    put_box(head, GROUP, gx=4, gy=4, off_xy=(0.5, 0.5), size_cells=(1.0, 1.0))
    head[8:10, 4, 4] = 1e6  # exp would overflow
    dets = decode(head, cfg, DecodeConfig())
    np.testing.assert_array_equal(dets.boxes_px[0], [0, 0, cfg.width_px, cfg.height_px])


def test_decode_drops_boxes_left_without_area_after_clipping():
    cfg = TINY
    head = empty_head(cfg)
    put_box(head, PERSON, gx=2, gy=2, off_xy=(100.0, 0.5), size_cells=(1.0, 1.0))  # centre far right of the image
    put_box(head, GROUP, gx=8, gy=8, off_xy=(0.5, 0.5), size_cells=(1.0, 1.0), logit=1.0)
    dets = decode(head, cfg, DecodeConfig())
    assert dets.classes.tolist() == [GROUP]


def test_decode_nms_is_per_class():
    cfg = TINY
    head = empty_head(cfg)
    # two person peaks two cells apart with big overlapping boxes: the weaker one is suppressed
    put_box(head, PERSON, gx=5, gy=5, off_xy=(0.5, 0.5), size_cells=(6.0, 6.0), logit=3.0)
    put_box(head, PERSON, gx=7, gy=5, off_xy=(0.5, 0.5), size_cells=(6.0, 6.0), logit=2.0)
    # a group box on the same spot survives: different class
    put_box(head, GROUP, gx=6, gy=5, off_xy=(0.5, 0.5), size_cells=(6.0, 6.0), logit=1.0)
    dets = decode(head, cfg, DecodeConfig(nms_iou=0.5))
    assert sorted(dets.classes.tolist()) == [PERSON, GROUP]
    keep_all = decode(head, cfg, DecodeConfig(nms_iou=1.0))
    assert len(keep_all.scores) == 3


def test_decode_caps_the_number_of_boxes():
    cfg = DetectorConfig(width_px=320, height_px=240)
    rng = np.random.default_rng(0)
    head = rng.normal(0, 3, (OUT_CHANNELS,) + cfg.grid_hw).astype(np.float32)
    head[6:] = np.log(0.3)  # tiny boxes: NMS keeps almost every peak
    dets = decode(head, cfg, DecodeConfig(score_threshold=0.0, max_candidates=1000, max_detections=40))
    assert len(dets.scores) == 40
    assert np.all(np.diff(dets.scores) <= 0)
    assert np.all(dets.boxes_px[:, 2] > dets.boxes_px[:, 0]) and np.all(dets.boxes_px[:, 3] > dets.boxes_px[:, 1])
    many = decode(head, cfg, DecodeConfig(score_threshold=0.0, max_candidates=1000, max_detections=1000))
    assert len(many.scores) > 100  # the cap, not the head, limited the first call


def test_decode_refuses_a_head_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"\(10, 12, 16\)"):
        decode(np.zeros((10, 16, 12), np.float32), TINY, DecodeConfig())


def test_decode_config_refuses_bad_values():
    with pytest.raises(ValueError, match="score_threshold"):
        DecodeConfig(score_threshold=1.0)
    with pytest.raises(ValueError, match="max_detections"):
        DecodeConfig(max_detections=0)


def test_max3x3_and_iou_and_nms_by_hand():
    x = np.array([[1, 5, 2], [0, 3, 9], [4, 4, 4]], np.float32)
    np.testing.assert_array_equal(max3x3(x), [[5, 9, 9], [5, 9, 9], [4, 9, 9]])
    boxes = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]], np.float64)
    np.testing.assert_allclose(box_iou(boxes[0], boxes), [1.0, 50 / 150, 0.0, 1.0])
    scores = np.array([0.9, 0.8, 0.7, 0.95])
    assert nms(boxes, scores, 0.5).tolist() == [3, 1, 2]
    assert nms(boxes, scores, 0.3).tolist() == [3, 2]


# ---------------------------------------------------------------- PyTorch module


def test_torch_net_shapes_and_layout():
    net = DetectorNet(TINY)
    y = net(torch.zeros(2, 3, TINY.height_px, TINY.width_px))
    assert y.shape == (2, OUT_CHANNELS) + TINY.grid_hw
    names = [s.name for s in conv_layout(TINY)]
    assert names == ["stem", "stage1", "extra0", "neck", "head", "out"]
    assert conv_layout(TINY)[3].in_channels == TINY.spp_channels == 24
    with pytest.raises(ValueError, match="expected input"):
        net(torch.zeros(1, 4, TINY.height_px, TINY.width_px))


@pytest.mark.slow
def test_fold_batch_norm_matches_eval_mode():
    torch.manual_seed(0)
    net = DetectorNet(TINY_RGBD, batch_norm=True)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    x = torch.rand(2, 4, TINY.height_px, TINY.width_px)
    plain = fold_batch_norm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in plain.modules())
    with torch.no_grad():
        want, got = net(x), plain(x)
    assert want.abs().max() > 1e-3
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- NumPy runtime


def random_net(config, seed=0, batch_norm=False):
    torch.manual_seed(seed)
    net = DetectorNet(config, batch_norm=batch_norm)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.Conv2d):
                m.bias.uniform_(-0.1, 0.1)  # nonzero biases: a wrong bias path shows
    return net.eval()


def runtimes(net):
    """(int8 Detector from the file's bytes, float Detector on the unquantised weights, file bytes)."""
    from edge.model_file import ModelFile, decode_model_bytes
    from edge.perception.detector import Detector
    from quantize.detector.convert import float_tensors, net_bytes

    blob = net_bytes(net)
    mf = decode_model_bytes(blob)
    fdet = Detector(ModelFile(meta=mf.meta, tensors=float_tensors(net), sha256="", version=1, path="<float>"))
    return Detector.from_bytes(blob, "<int8>"), fdet, blob


def torch_head(net, rgb, depth):
    d = None if depth is None else torch.from_numpy(depth[None])
    with torch.no_grad():
        return net(preprocess_torch(torch.from_numpy(rgb[None]), d, net.config))[0].numpy()


@pytest.mark.parametrize(
    "config",
    [TINY, TINY_RGBD, DetectorConfig(**{**TINY.to_dict(), "spp_pools": (5, 3, 1)})],
    ids=["rgb", "rgbd", "unsorted-pools"],
)
def test_numpy_float_path_matches_torch(config):
    net = random_net(config)
    _, fdet, _ = runtimes(net)
    rgb, depth = frame(config, seed=3)
    depth[::7, ::5] = np.nan  # no return
    want = torch_head(net, rgb, depth if config.in_channels == 4 else None)
    got = fdet.forward(rgb, depth if config.in_channels == 4 else None)
    assert np.abs(want).max() > 1e-2
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_numpy_float_path_matches_torch_at_full_size():
    config = DetectorConfig()
    net = random_net(config, seed=1)
    _, fdet, _ = runtimes(net)
    rgb, _ = frame(config, seed=4)
    np.testing.assert_allclose(fdet.forward(rgb), torch_head(net, rgb, None), rtol=1e-4, atol=1e-5)


def test_int8_weights_agree_with_float_and_buffers_are_reused():
    net = random_net(TINY_RGBD, seed=2)
    det, fdet, _ = runtimes(net)
    rgb, depth = frame(TINY_RGBD, seed=5)
    want = fdet.forward(rgb, depth).copy()
    got = det.forward(rgb, depth)
    err = np.abs(got - want).max()
    assert 0 < err < 0.02 * np.abs(want).max()  # quantised (not identical), but close
    rgb2, depth2 = frame(TINY_RGBD, seed=6)
    det.forward(rgb2, depth2)
    np.testing.assert_array_equal(det.forward(rgb, depth), got)  # no state leaks between frames


def test_int8_activations_agree_with_float():
    from edge.model_file import decode_model_bytes
    from edge.perception.detector import Detector
    from quantize.detector.convert import calibrate, net_bytes

    net = random_net(TINY, seed=3)
    rgbs = np.stack([frame(TINY, s)[0] for s in range(4)])
    scales, amax = calibrate(net, rgbs, None, 100.0)
    assert set(scales) == {"stage1", "extra0", "neck", "head", "out"}
    det8 = Detector(decode_model_bytes(net_bytes(net, "int8", scales)))
    assert det8.activations == "int8"
    want = torch_head(net, rgbs[0], None)
    got = det8.forward(rgbs[0])
    err = np.abs(got - want).max()
    assert 0 < err < 0.05 * np.abs(want).max()


def test_detect_returns_decoded_boxes_of_the_head():
    net = random_net(TINY, seed=4)
    det, _, _ = runtimes(net)
    rgb, _ = frame(TINY, seed=7)
    dets = det.detect(rgb)
    ref = decode(det.forward(rgb).copy(), TINY, det.decode_config)
    np.testing.assert_array_equal(dets.boxes_px, ref.boxes_px)
    np.testing.assert_array_equal(dets.scores, ref.scores)


def test_detector_refuses_wrong_frames():
    det, _, _ = runtimes(random_net(TINY_RGBD))
    rgb, depth = frame(TINY_RGBD)
    with pytest.raises(DetectorInputError, match="uint8"):
        det.detect(rgb.astype(np.float32), depth)
    with pytest.raises(DetectorInputError, match="depth_m is None"):
        det.detect(rgb, None)
    with pytest.raises(DetectorInputError, match=r"\(48, 64, 3\)"):
        det.detect(rgb[:-1], depth)


# ---------------------------------------------------------------- model file


def test_file_refusals_name_the_problem(tmp_path):
    from edge.model_file import ModelFileError, decode_model_bytes, encode_model_bytes
    from edge.perception.detector import Detector
    from edge.predict.config import example_model
    from edge.predict.predictor import Int8Predictor

    _, _, blob = runtimes(random_net(TINY))
    path = tmp_path / "detector.sgm"
    path.write_bytes(blob)
    assert Detector.load(path).config == TINY
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x40
    with pytest.raises(ModelFileError, match="checksum"):
        Detector.from_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match="sgnav-detector"):
        Detector.from_bytes(encode_model_bytes(*example_model()))
    with pytest.raises(ModelFileError, match="sgnav-detector"):  # a detector file is not a predictor
        Int8Predictor.from_bytes(blob)
    mf = decode_model_bytes(blob)
    tensors, meta = dict(mf.tensors), json.loads(json.dumps(mf.meta))

    def refused(t, m, match):
        with pytest.raises(ModelFileError, match=match):
            Detector.from_bytes(encode_model_bytes(t, m))

    refused({k: v for k, v in tensors.items() if k != "head.bias"}, meta, "missing tensor.*head.bias")
    refused({**tensors, "neck.weight_q": tensors["neck.weight_q"][:, :-1]}, meta, "neck.weight_q.*shape")
    refused({**tensors, "out.bias": tensors["out.bias"].astype(np.float16)}, meta, "out.bias.*dtype")
    refused(tensors, {**meta, "detector": {**meta["detector"], "widths": [4, 16]}}, "stage1.weight_q")
    refused(tensors, {**meta, "detector": {**meta["detector"], "anchors": 3}}, "unknown key.*anchors")
    refused(tensors, {**meta, "decode": {k: v for k, v in meta["decode"].items() if k != "nms_iou"}}, "nms_iou")
    refused(tensors, {**meta, "quant": {**meta["quant"], "activations": "int4"}}, "activations")
    refused(tensors, {**meta, "quant": {**meta["quant"], "activations": "int8"}}, "activation_scales")
    refused(tensors, {**meta, "input_norm": {**meta["input_norm"], "depth_scale_m": 5.0}}, "depth_scale_m")
    refused(tensors, {**meta, "layout_version": 2}, "layout_version")
