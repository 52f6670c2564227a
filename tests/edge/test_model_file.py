"""edge.model_file: layout, round trip, determinism, atomic write, every refusal, fuzzing."""

import hashlib
import json
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.model_file import (
    FORMAT_VERSION,
    ModelFile,
    ModelFileError,
    Schema,
    decode_model_bytes,
    encode_model_bytes,
    fuzz_model_file,
    read_model_file,
    write_model_file,
)

NAME = "sg-lstm_eth.sgm"


def example_model():
    rng = np.random.default_rng(0)
    tensors = {
        "lstm.w_ih_q": rng.integers(-127, 128, size=(16, 6)).astype(np.int8),  # (4 * hidden, embed)
        "lstm.w_ih_scale": rng.uniform(1e-3, 1e-1, size=16).astype(np.float32),  # (4 * hidden,)
        "lstm.b_q": rng.integers(-2**20, 2**20, size=16).astype(np.int32),  # (4 * hidden,)
        "embed.w": rng.normal(size=(6, 2)).astype(np.float16),  # (embed, 2)
        "grid.lut": np.arange(7, dtype=np.uint8),  # (7,)
        "zero_point": np.array(-3, dtype=np.int16),  # ()
        "no_rows": np.zeros((0, 4), np.float32),  # (0, 4)
    }
    meta = {
        "arch": "sg-lstm", "hidden": 4, "embed": 6, "grid": [4, 4], "obs_len": 8, "pred_len": 12, "dt_s": 0.4,
        "input_norm": {"mean_m": [0.1, -0.2], "std_m": [1.5, 1.25]},
        "quant": {"scheme": "int8-symmetric-per-channel", "activations": "float32"},
        "checkpoint_sha256": "ab" * 32, "train_data_sha256": "cd" * 32, "note": "Zürich → ETH",
    }
    return tensors, meta


SCHEMA = Schema(
    tensors={
        "lstm.w_ih_q": ("int8", (16, None)),
        "lstm.w_ih_scale": ("float32", (16,)),
        "lstm.b_q": ("int32", (16,)),
        "embed.w": ("float16", (6, 2)),
        "grid.lut": ("uint8", (None,)),
        "zero_point": ("int16", ()),
        "no_rows": ("float32", (0, 4)),
    },
    meta={"arch": str, "hidden": int, "dt_s": float, "quant.scheme": str, "grid": list},
)


@pytest.fixture
def model_path(tmp_path):
    path = tmp_path / NAME
    write_model_file(path, *example_model())
    return path


# ---------------------------------------------------------------- an independent statement of the layout


def seal(header, data, version=FORMAT_VERSION):
    """What the format says a file is: preamble, JSON, zero pad to 64, data, sha256 of all before."""
    header_bytes = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    head = b"SGNAVMDL" + struct.pack("<II", version, len(header_bytes)) + header_bytes
    body = head + bytes(-len(head) % 64) + data
    return body + hashlib.sha256(body).digest()


def split(blob):
    """(header dict, data bytes) of a well-formed file."""
    header_nbytes = struct.unpack_from("<I", blob, 12)[0]
    data_start = -(-(16 + header_nbytes) // 64) * 64
    return json.loads(blob[16:16 + header_nbytes]), blob[data_start:-32]


def refusal(blob, expect=None):
    with pytest.raises(ModelFileError) as info:
        decode_model_bytes(blob, where=NAME, expect=expect)
    message = str(info.value)
    assert NAME in message and "make quantize" in message, message
    return message


def test_layout_is_as_documented(model_path):
    blob = model_path.read_bytes()
    assert blob[:8] == b"SGNAVMDL"
    assert struct.unpack_from("<I", blob, 8)[0] == FORMAT_VERSION
    header, data = split(blob)
    assert seal(header, data) == blob  # sorted keys, fixed separators, zero padding, sha256 last
    assert blob[-32:] == hashlib.sha256(blob[:-32]).digest()
    assert header["format"] == "sgnav-model" and header["checksum"] == "sha256" and header["alignment"] == 64
    assert header["data_nbytes"] == len(data)
    assert (len(blob) - 32 - len(data)) % 64 == 0  # data starts 64-aligned
    tensors, _ = example_model()
    assert [e["name"] for e in header["tensors"]] == list(tensors)  # the dict's order
    for entry, arr in zip(header["tensors"], tensors.values(), strict=True):
        assert entry["offset"] % 64 == 0 and entry["dtype"] == arr.dtype.name and entry["shape"] == list(arr.shape)
        raw = data[entry["offset"]:entry["offset"] + entry["nbytes"]]
        assert raw == arr.astype(arr.dtype.newbyteorder("<")).tobytes()


# ---------------------------------------------------------------- round trip, determinism, atomic write


def test_round_trip_keeps_values_dtypes_shapes_and_meta(model_path):
    tensors, meta = example_model()
    model = read_model_file(model_path, expect=SCHEMA)
    assert isinstance(model, ModelFile) and model.version == FORMAT_VERSION and model.path == str(model_path)
    assert model.meta == meta
    assert list(model.tensors) == list(tensors)
    for name, arr in tensors.items():
        got = model.tensors[name]
        assert got.dtype == arr.dtype and got.shape == arr.shape and np.array_equal(got, arr), name
        assert got.flags.c_contiguous and not got.flags.writeable
        with pytest.raises(ValueError):
            got[...] = 0
    assert model.sha256 == hashlib.sha256(model_path.read_bytes()).hexdigest()


def test_same_inputs_give_same_bytes_and_hash(tmp_path):
    tensors, meta = example_model()
    sha_a = write_model_file(tmp_path / "a", tensors, meta)
    # Same values as big-endian, Fortran-order, and a dict with keys inserted in another order.
    shuffled = {k: np.asarray(v, order="F").astype(v.dtype.newbyteorder(">"), order="F") for k, v in tensors.items()}
    assert not shuffled["lstm.w_ih_q"].flags.c_contiguous
    sha_b = write_model_file(tmp_path / "b", shuffled, dict(reversed(list(meta.items()))))
    assert (tmp_path / "a").read_bytes() == (tmp_path / "b").read_bytes()
    assert sha_a == sha_b == hashlib.sha256((tmp_path / "a").read_bytes()).hexdigest()
    assert encode_model_bytes(tensors, meta) == (tmp_path / "a").read_bytes()


@pytest.mark.parametrize("fail_at", ["fsync", "replace"])
def test_a_crash_while_writing_leaves_the_old_file_untouched(tmp_path, monkeypatch, fail_at):
    path = tmp_path / NAME
    tensors, meta = example_model()
    write_model_file(path, tensors, meta)
    before = path.read_bytes()

    def crash(*args):
        raise OSError("simulated power loss")

    monkeypatch.setattr(os, fail_at, crash)
    with pytest.raises(OSError, match="simulated"):
        write_model_file(path, tensors, {**meta, "hidden": 5})
    with pytest.raises(OSError, match="simulated"):
        write_model_file(tmp_path / "new.sgm", tensors, meta)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [NAME]  # no temp file, no half new file


def test_write_refuses_what_would_not_round_trip(tmp_path):
    tensors, meta = example_model()
    cases = [
        ({**tensors, "w64": np.zeros(3)}, meta, "dtype float64"),
        ({**tensors, "wl": [1, 2]}, meta, "dtype int64"),
        ({**tensors, "nan": np.array([1.0, np.nan], np.float32)}, meta, "NaN/inf"),
        ({**tensors, "inf": np.array([np.inf], np.float16)}, meta, "NaN/inf"),
        ({**tensors, "": np.zeros(1, np.int8)}, meta, "non-empty UTF-8 str"),
        ({**tensors, "w\ud800": np.zeros(1, np.int8)}, meta, "non-empty UTF-8 str"),
        (tensors, {**meta, "note": "\ud800"}, "meta['note'] is not encodable as UTF-8"),
        (tensors, {**meta, "grid": (4, 4)}, "meta['grid'] is a tuple"),
        (tensors, {**meta, 3: "x"}, "non-str key 3"),
        (tensors, {**meta, "dt_s": float("nan")}, "meta['dt_s'] is nan"),
        (tensors, {**meta, "hidden": np.int64(4)}, "meta['hidden'] is a int64"),
    ]
    for bad_tensors, bad_meta, needle in cases:
        with pytest.raises(ModelFileError, match=None) as info:
            write_model_file(tmp_path / NAME, bad_tensors, bad_meta)
        assert needle in str(info.value), (needle, str(info.value))
        assert not (tmp_path / NAME).exists()


def test_unreadable_path_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="cannot read"):
        read_model_file(tmp_path / "absent.sgm")


# ---------------------------------------------------------------- refusals the issue lists


def test_truncated_file_is_refused_at_every_length_class(model_path):
    blob = model_path.read_bytes()
    header_end = 16 + struct.unpack_from("<I", blob, 12)[0]
    for n in (0, 7, 15, 16, 95, header_end - 1, header_end + 1, len(blob) // 2, len(blob) - 33, len(blob) - 1):
        assert "truncated" in refusal(blob[:n]), n


def test_flipped_byte_is_refused(model_path):
    blob = model_path.read_bytes()
    _, data = split(blob)
    data_start = len(blob) - 32 - len(data)
    for pos in (data_start, data_start + 100, len(blob) - 1):  # in the data, and in the checksum itself
        flipped = bytearray(blob)
        flipped[pos] ^= 0x01
        assert "checksum mismatch" in refusal(bytes(flipped))
    for pos in range(len(blob)):  # anywhere at all: refused, whatever the message
        flipped = bytearray(blob)
        flipped[pos] ^= 0x80
        refusal(bytes(flipped))


def test_wrong_version_is_refused_naming_both_versions(model_path):
    blob = model_path.read_bytes()
    message = refusal(blob[:8] + struct.pack("<I", 2) + blob[12:])
    assert "format version 2 is not supported" in message and "reads version(s) 1" in message


def test_missing_tensor_is_refused(model_path):
    tensors, meta = example_model()
    del tensors["lstm.b_q"]
    assert "missing tensor(s) 'lstm.b_q'" in refusal(encode_model_bytes(tensors, meta), SCHEMA)


def test_extra_tensor_is_refused(model_path):
    tensors, meta = example_model()
    tensors["lstm.w_hh_q"] = np.zeros((16, 4), np.int8)
    assert "unexpected tensor(s) 'lstm.w_hh_q'" in refusal(encode_model_bytes(tensors, meta), SCHEMA)


def test_wrong_shape_and_wrong_dtype_are_refused():
    tensors, meta = example_model()
    message = refusal(encode_model_bytes({**tensors, "embed.w": np.zeros((2, 6), np.float16)}, meta), SCHEMA)
    assert "tensor 'embed.w' has shape [2, 6], expected [6, 2]" in message
    message = refusal(encode_model_bytes({**tensors, "lstm.w_ih_q": np.zeros((15, 6), np.int8)}, meta), SCHEMA)
    assert "tensor 'lstm.w_ih_q' has shape [15, 6], expected [16, '*']" in message
    message = refusal(encode_model_bytes({**tensors, "lstm.b_q": np.zeros(16, np.int16)}, meta), SCHEMA)
    assert "tensor 'lstm.b_q' has dtype int16, expected int32" in message
    assert decode_model_bytes(encode_model_bytes({**tensors, "lstm.w_ih_q": np.zeros((16, 9), np.int8)}, meta),
                              expect=SCHEMA).tensors["lstm.w_ih_q"].shape == (16, 9)  # None is a wildcard


def test_missing_or_mistyped_meta_key_is_refused():
    tensors, meta = example_model()
    del meta["quant"]["scheme"]
    assert "meta key 'quant.scheme' is missing" in refusal(encode_model_bytes(tensors, meta), SCHEMA)
    _, meta = example_model()
    assert "meta key 'hidden' is True (bool), expected int" in refusal(
        encode_model_bytes(tensors, {**meta, "hidden": True}), SCHEMA)
    assert "meta key 'dt_s' is '0.4' (str), expected float" in refusal(
        encode_model_bytes(tensors, {**meta, "dt_s": "0.4"}), SCHEMA)
    assert decode_model_bytes(encode_model_bytes(tensors, {**meta, "dt_s": 1}), expect=SCHEMA).meta["dt_s"] == 1


# ---------------------------------------------------------------- every other refusal, in the order checked


def edited(blob, edit):
    header, data = split(blob)
    data = edit(header, bytearray(data))
    return seal(header, bytes(data))


def set_entry(i, key, value):
    def edit(header, data):
        header["tensors"][i][key] = value
        return data
    return edit


def set_key(key, value):
    def edit(header, data):
        header[key] = value
        return data
    return edit


def del_key(key):
    def edit(header, data):
        del header[key]
        return data
    return edit


def write_nan(header, data):
    entry = next(e for e in header["tensors"] if e["name"] == "lstm.w_ih_scale")
    data[entry["offset"] + 4:entry["offset"] + 8] = np.float32(np.nan).tobytes()
    return data


RESEALED = [  # (edit of the header or data with the checksum recomputed, words the message must hold)
    (del_key("tensors"), "missing key(s) tensors"),
    (set_key("extra", 1), "unknown key(s) extra"),
    (set_key("format", "gguf"), "header format is 'gguf'"),
    (set_key("version", 2), "header version 2 does not match"),
    (set_key("data_nbytes", -64), "data_nbytes is -64"),
    (set_key("meta", []), "meta is a list"),
    (set_entry(0, "dtype", "float64"), "tensor 'lstm.w_ih_q' has unknown dtype 'float64'"),
    (set_entry(0, "shape", [16, -6]), "tensor 'lstm.w_ih_q' shape [16, -6] is not a list"),
    (set_entry(0, "shape", [16, 6.0]), "tensor 'lstm.w_ih_q' shape [16, 6.0] is not a list"),
    (set_entry(0, "shape", [1] * 9), "at most 8 ints"),
    (set_entry(0, "nbytes", 95), "tensor 'lstm.w_ih_q' nbytes is 95, but shape [16, 6] of int8 needs 96"),
    (set_entry(1, "offset", 129), "tensor 'lstm.w_ih_scale' offset 129 is not a non-negative multiple of 64"),
    (set_entry(1, "offset", 64), "tensor 'lstm.w_ih_scale' at offset 64 overlaps"),
    (set_entry(1, "offset", 10**6), "lie outside the data region"),
    (set_entry(1, "offset", 192), "tensor 'lstm.w_ih_scale' offset is 192, but written contiguously it would be 128"),
    (set_entry(1, "name", "lstm.w_ih_q"), "tensor 'lstm.w_ih_q' appears twice"),
    (set_entry(1, "unit", "m"), "tensor entry 1 has keys"),
    (write_nan, "tensor 'lstm.w_ih_scale' holds 1 NaN/inf values"),
]


@pytest.mark.parametrize("edit, needle", RESEALED, ids=[n for _, n in RESEALED])
def test_structural_faults_are_refused_even_with_a_valid_checksum(model_path, edit, needle):
    message = refusal(edited(model_path.read_bytes(), edit))
    assert needle in message, message


def test_framing_faults_are_refused(model_path):
    blob = model_path.read_bytes()
    header, data = split(blob)
    assert "bad magic" in refusal(b"GGUF" + blob[4:])
    assert "header length 1 is out of range" in refusal(blob[:12] + struct.pack("<I", 1) + blob[16:])
    assert "header length 4294967295 is out of range" in refusal(blob[:12] + struct.pack("<I", 2**32 - 1) + blob[16:])
    not_utf8 = b"SGNAVMDL" + struct.pack("<II", 1, 2) + b"\xff\xfe" + bytes(46) + bytes(32)
    assert "not valid UTF-8 JSON" in refusal(not_utf8)
    array_header = b"[1]"
    assert "header is a JSON list, not an object" in refusal(
        b"SGNAVMDL" + struct.pack("<II", 1, 3) + array_header + bytes(45) + bytes(32))
    duplicate = json.dumps(header, sort_keys=True)[:-1] + ',"meta":{}}'
    assert "duplicate key" in refusal(
        b"SGNAVMDL" + struct.pack("<II", 1, len(duplicate)) + duplicate.encode() + bytes(64))
    for hostile in (b"[" * 100_000, b'{"a":' + b"1" * 5000 + b"}", b'{"a":1e999}', b'{"a":NaN}'):
        framed = b"SGNAVMDL" + struct.pack("<II", 1, len(hostile)) + hostile
        assert "not valid UTF-8 JSON" in refusal(framed + bytes(-len(framed) % 64) + bytes(32))
    assert "8 bytes of trailing garbage" in refusal(blob + bytes(8))
    assert "data region is" in refusal(edited(blob, lambda h, d: (h.update(data_nbytes=len(d) + 64), d + bytes(64))[1]))


# ---------------------------------------------------------------- fuzzing: only ModelFileError, never a wrong model

ORIGINAL = encode_model_bytes(*example_model())
REFERENCE = decode_model_bytes(ORIGINAL)
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8) | st.sampled_from(["int8", "float32", "float64", "lstm.b_q"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


@st.composite
def corruption(draw):
    """(bytes, resealed): the original file damaged one way or another."""
    n = len(ORIGINAL)
    kind = draw(st.sampled_from(["truncate", "flip", "random", "prefixed", "header_text", "reseal"]))
    if kind == "truncate":
        return ORIGINAL[:draw(st.integers(0, n - 1))], False
    if kind == "flip":
        out = bytearray(ORIGINAL)
        for pos, mask in draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(1, 255)), min_size=1, max_size=4)):
            out[pos] ^= mask
        return bytes(out), False
    if kind == "random":
        return draw(st.binary(max_size=2 * n)), False
    if kind == "prefixed":  # a plausible preamble, then junk
        return ORIGINAL[:16] + draw(st.binary(max_size=2 * n)), False
    header, data = split(ORIGINAL)
    header_nbytes = struct.unpack_from("<I", ORIGINAL, 12)[0]
    if kind == "header_text":  # checksum not recomputed: must be refused
        text = bytearray(ORIGINAL[16:16 + header_nbytes])
        pos = draw(st.integers(0, len(text) - 1))
        text[pos:pos + draw(st.integers(0, 3))] = draw(st.binary(max_size=3))
        return ORIGINAL[:12] + struct.pack("<I", len(text)) + bytes(text) + ORIGINAL[16 + header_nbytes:], False
    target = draw(st.sampled_from([header, *header["tensors"]]))
    key = draw(st.sampled_from(sorted(target) + ["extra"]))
    if draw(st.booleans()):
        target.pop(key, None)
    else:
        target[key] = draw(JSON_VALUES)
    return seal(header, data), True


@pytest.mark.slow
@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(corruption())
def test_fuzzed_files_raise_only_model_file_error_and_never_load_a_different_model(case):
    blob, resealed = case
    try:
        model = decode_model_bytes(blob, where=NAME)
    except ModelFileError:
        return
    if not resealed:  # damage the checksum did not see would be a silently wrong model
        assert blob == ORIGINAL or (model.meta == REFERENCE.meta and all(
            np.array_equal(model.tensors[k], v) and model.tensors[k].dtype == v.dtype
            for k, v in REFERENCE.tensors.items()) and list(model.tensors) == list(REFERENCE.tensors))


def test_fuzz_model_file_counts_no_crash_and_no_wrong_model():
    result = fuzz_model_file(3000, seed=0)
    assert result["tried"] == 3000
    assert result["errors"] == 0, result["error_examples"]
    assert result["accepted_invalid"] == 0
    assert result["refused"] > 0.9 * result["tried"]


def test_module_never_mentions_pickle():
    import edge.model_file

    with open(edge.model_file.__file__, encoding="utf-8") as f:
        assert "pickle" not in f.read()


def test_module_imports_and_fuzzes_without_torch_mujoco_or_hypothesis():
    script = (
        "import sys\n"
        "for m in ('torch', 'mujoco', 'hypothesis'): sys.modules[m] = None\n"
        "from edge.model_file import fuzz_model_file\n"
        "r = fuzz_model_file(70, seed=1)\n"
        "assert r['errors'] == 0 and r['accepted_invalid'] == 0, r\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
