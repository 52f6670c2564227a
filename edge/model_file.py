"""The edge model file: one self-describing binary file per model, read and written only here.

Layout (integers little-endian; positions in bytes from the start of the file):

    0            magic           8 bytes    b"SGNAVMDL"
    8            version         uint32     FORMAT_VERSION
    12           header_nbytes   uint32     length of the JSON header, padding excluded
    16           header          UTF-8 JSON object, then zero bytes up to
                                 data_start = align64(16 + header_nbytes)
    data_start   data            data_nbytes bytes: the tensors in the order of header["tensors"]
                                 (= the writer's dict order), each C-order little-endian, each
                                 starting 64-byte aligned, zero padding after each one up to the
                                 next multiple of 64; nothing else
    data_end     sha256          32 bytes: SHA-256 of every byte before it (data_end = data_start + data_nbytes)
    data_end+32  end of file     nothing may follow

Header (json.dumps with sorted keys, separators "," and ":", no NaN; offsets relative to data_start):

    {"alignment": 64, "checksum": "sha256", "data_nbytes": int, "format": "sgnav-model",
     "meta": {...the writer's: architecture, hyperparameters, quantization, obs/pred lengths, dt_s...},
     "tensors": [{"dtype": "int8", "name": str, "nbytes": int, "offset": int, "shape": [int, ...]}, ...],
     "version": 1}

Like llama2.c's export header, everything is checked before a weight is touched: size, magic,
version, header, checksum, every tensor entry's byte range, then the caller's `Schema`, then
the values (no NaN/inf). Every refusal is one `ModelFileError` naming the file and the field.
`fuzz_model_file` feeds the reader corrupted files and counts anything else that happens.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import struct
import tempfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAGIC = b"SGNAVMDL"
FORMAT_NAME = "sgnav-model"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)
ALIGN_NBYTES = 64
CHECKSUM_NAME = "sha256"
CHECKSUM_NBYTES = 32
PREAMBLE = struct.Struct("<8sII")  # magic, version, header_nbytes
MIN_HEADER_NBYTES = 2  # "{}"
MAX_HEADER_NBYTES = 1 << 20
MAX_NDIM = 8
DTYPES = {  # the whitelist: name in the header -> on-disk (little-endian) dtype
    "int8": np.dtype("i1"),
    "int16": np.dtype("<i2"),
    "int32": np.dtype("<i4"),
    "uint8": np.dtype("u1"),
    "float16": np.dtype("<f2"),
    "float32": np.dtype("<f4"),
}
HEADER_KEYS = ("alignment", "checksum", "data_nbytes", "format", "meta", "tensors", "version")
ENTRY_KEYS = ("dtype", "name", "nbytes", "offset", "shape")
REMEDY = "regenerate it with `make quantize`"


class ModelFileError(ValueError):
    """A model file (or what is about to be written as one) is invalid; the message names the field."""


@dataclass(frozen=True)
class ModelFile:
    meta: dict[str, Any]
    tensors: dict[str, np.ndarray]  # read-only, native byte order, C-contiguous, in file order
    sha256: str  # hex SHA-256 of the whole file (what write_model_file returned)
    version: int
    path: str = "<bytes>"


@dataclass(frozen=True)
class Schema:
    """What a caller expects to find: the exact set of tensors, and the meta keys it reads.

    tensors: name -> (dtype name, shape), None in a shape matches any size on that axis.
    meta: key -> type or tuple of types; "a.b" means meta["a"]["b"]; `float` also accepts an
    int, and `int` never accepts a bool.
    """

    tensors: dict[str, tuple[str, tuple[int | None, ...]]]
    meta: dict[str, type | tuple[type, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, (dtype, shape) in self.tensors.items():
            if dtype not in DTYPES:
                raise ValueError(f"Schema: tensor {name!r} dtype {dtype!r} is not one of {', '.join(DTYPES)}")
            if not all(d is None or (_is_int(d) and d >= 0) for d in shape):
                raise ValueError(f"Schema: tensor {name!r} shape {shape!r} must hold ints >= 0 or None")


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_utf8(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _align(n: int) -> int:
    return -(-n // ALIGN_NBYTES) * ALIGN_NBYTES


def _fail(where: str, what: str, remedy: str = REMEDY) -> ModelFileError:
    return ModelFileError(f"{where}: {what}; {remedy}")


# ---------------------------------------------------------------- writing


def _check_json(value: Any, where: str, path: str) -> None:
    """Refuse anything that would not come back from JSON exactly as given."""
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise _fail(where, f"{path} has a non-str key {key!r}", "use str keys")
            _check_json(key, where, f"{path} key {key!r}")
            _check_json(item, where, f"{path}[{key!r}]")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_json(item, where, f"{path}[{i}]")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise _fail(where, f"{path} is {value!r}", "meta values must be finite")
    elif isinstance(value, str):
        if not _is_utf8(value):
            raise _fail(where, f"{path} is not encodable as UTF-8", "remove the lone surrogate")
    elif not (value is None or isinstance(value, bool | int)):
        raise _fail(where, f"{path} is a {type(value).__name__}", "use dict, list, str, int, float, bool or None")


def _dumps(header: dict[str, Any]) -> bytes:
    return json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def _seal(header_bytes: bytes, data: bytes, version: int = FORMAT_VERSION) -> bytes:
    """Preamble + header + zero padding + data + sha256 of all that."""
    head = PREAMBLE.pack(MAGIC, version, len(header_bytes)) + header_bytes
    body = head + bytes(_align(len(head)) - len(head)) + data
    return body + hashlib.sha256(body).digest()


def encode_model_bytes(tensors: dict[str, np.ndarray], meta: dict[str, Any], where: str = "<bytes>") -> bytes:
    """The file's bytes; the same tensors (in the same dict order) and meta give the same bytes."""
    if not isinstance(tensors, dict):
        raise _fail(where, f"tensors must be a dict name -> array, got {type(tensors).__name__}", "pass a dict")
    if not isinstance(meta, dict):
        raise _fail(where, f"meta must be a dict, got {type(meta).__name__}", "pass a dict")
    _check_json(meta, where, "meta")
    entries, chunks, offset = [], [], 0
    for name, value in tensors.items():
        if not isinstance(name, str) or not name or not _is_utf8(name):
            raise _fail(where, f"tensor name {name!r} must be a non-empty UTF-8 str", "rename it")
        arr = np.asarray(value)
        if arr.dtype.name not in DTYPES:
            raise _fail(where, f"tensor {name!r} has dtype {arr.dtype}, not one of {', '.join(DTYPES)}",
                        "cast it explicitly, e.g. .astype(np.float32)")
        if arr.ndim > MAX_NDIM:
            raise _fail(where, f"tensor {name!r} has {arr.ndim} dims, at most {MAX_NDIM}", "reshape it")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise _fail(where, f"tensor {name!r} holds {int((~np.isfinite(arr)).sum())} NaN/inf values",
                        "fix the checkpoint")
        raw = arr.astype(DTYPES[arr.dtype.name], copy=False).tobytes(order="C")
        entries.append({"name": name, "dtype": arr.dtype.name, "shape": list(arr.shape),
                        "offset": offset, "nbytes": len(raw)})
        chunks += [raw, bytes(_align(len(raw)) - len(raw))]
        offset += _align(len(raw))
    header = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "checksum": CHECKSUM_NAME,
              "alignment": ALIGN_NBYTES, "data_nbytes": offset, "tensors": entries, "meta": meta}
    header_bytes = _dumps(header)
    if len(header_bytes) > MAX_HEADER_NBYTES:
        raise _fail(where, f"header is {len(header_bytes)} bytes, at most {MAX_HEADER_NBYTES}",
                    "move large meta values into tensors")
    return _seal(header_bytes, b"".join(chunks))


def write_model_file(path: str | os.PathLike, tensors: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    """Write atomically (temp file in the same folder, fsync, os.replace); return the file's sha256 hex."""
    path = os.fspath(path)
    blob = encode_model_bytes(tensors, meta, where=path)
    decode_model_bytes(blob, where=path)  # never write a file the reader would refuse
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp_path = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_path)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable
        dir_fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    return hashlib.sha256(blob).hexdigest()


# ---------------------------------------------------------------- reading


def _refuse_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        raise ValueError("duplicate key in a JSON object")
    return out


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"non-finite number {text}")
    return value


def _refuse_constant(text: str) -> None:
    raise ValueError(f"{text} is not allowed")


def _parse_header(raw: bytes, where: str) -> dict[str, Any]:
    try:
        header = json.loads(raw.decode("utf-8"), object_pairs_hook=_refuse_duplicates,
                            parse_float=_finite_float, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise _fail(where, f"header is not valid UTF-8 JSON ({type(e).__name__}: {str(e)[:120]})") from None
    if not isinstance(header, dict):
        raise _fail(where, f"header is a JSON {type(header).__name__}, not an object")
    missing = [k for k in HEADER_KEYS if k not in header]
    if missing:
        raise _fail(where, f"header is missing key(s) {', '.join(missing)}")
    unknown = sorted(set(header) - set(HEADER_KEYS))
    if unknown:
        raise _fail(where, f"header has unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(HEADER_KEYS)}")
    expected = {"format": FORMAT_NAME, "checksum": CHECKSUM_NAME, "alignment": ALIGN_NBYTES}
    for key, want in expected.items():
        if header[key] != want or type(header[key]) is not type(want):
            raise _fail(where, f"header {key} is {header[key]!r}, expected {want!r}")
    if not _is_int(header["data_nbytes"]) or header["data_nbytes"] < 0:
        raise _fail(where, f"header data_nbytes is {header['data_nbytes']!r}, expected an int >= 0")
    if not isinstance(header["tensors"], list):
        raise _fail(where, f"header tensors is a {type(header['tensors']).__name__}, expected a list")
    if not isinstance(header["meta"], dict):
        raise _fail(where, f"header meta is a {type(header['meta']).__name__}, expected an object")
    return header


def _check_entries(entries: list[Any], data_nbytes: int, where: str) -> None:
    """Each entry well-typed, whitelisted, sized, and laid out exactly as the writer lays it out."""
    names: set[str] = set()
    next_offset = 0  # where the writer puts the next tensor
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or sorted(entry) != list(ENTRY_KEYS):
            keys = sorted(entry) if isinstance(entry, dict) else type(entry).__name__
            raise _fail(where, f"tensor entry {i} has keys {keys}, expected {list(ENTRY_KEYS)}")
        name, dtype, shape = entry["name"], entry["dtype"], entry["shape"]
        if not isinstance(name, str) or not name:
            raise _fail(where, f"tensor entry {i} name {name!r} is not a non-empty str")
        if name in names:
            raise _fail(where, f"tensor {name!r} appears twice")
        names.add(name)
        label = f"tensor {name!r}"
        if not isinstance(dtype, str) or dtype not in DTYPES:
            raise _fail(where, f"{label} has unknown dtype {dtype!r}; allowed: {', '.join(DTYPES)}")
        if not isinstance(shape, list) or len(shape) > MAX_NDIM or not all(_is_int(d) and d >= 0 for d in shape):
            raise _fail(where, f"{label} shape {shape!r} is not a list of at most {MAX_NDIM} ints >= 0")
        offset, nbytes = entry["offset"], entry["nbytes"]
        if not _is_int(nbytes) or nbytes != math.prod(shape) * DTYPES[dtype].itemsize:
            want = math.prod(shape) * DTYPES[dtype].itemsize
            raise _fail(where, f"{label} nbytes is {nbytes!r}, but shape {shape} of {dtype} needs {want}")
        if not _is_int(offset) or offset < 0 or offset % ALIGN_NBYTES:
            raise _fail(where, f"{label} offset {offset!r} is not a non-negative multiple of {ALIGN_NBYTES}")
        if offset < next_offset:
            raise _fail(where, f"{label} at offset {offset} overlaps the tensor before it (which ends at "
                               f"{next_offset} after padding)")
        if offset + nbytes > data_nbytes:
            raise _fail(where, f"{label} bytes [{offset}, {offset + nbytes}) lie outside the data region "
                               f"[0, {data_nbytes})")
        if offset != next_offset:
            raise _fail(where, f"{label} offset is {offset}, but written contiguously it would be {next_offset}")
        next_offset = offset + _align(nbytes)
    if next_offset != data_nbytes:
        raise _fail(where, f"data region is {data_nbytes} bytes, but the tensors fill {next_offset}")


def _check_schema(entries: list[dict[str, Any]], meta: dict[str, Any], expect: Schema, where: str) -> None:
    by_name = {e["name"]: e for e in entries}
    missing = [n for n in expect.tensors if n not in by_name]
    if missing:
        raise _fail(where, f"missing tensor(s) {', '.join(map(repr, missing))}")
    extra = [n for n in by_name if n not in expect.tensors]
    if extra:
        raise _fail(where, f"unexpected tensor(s) {', '.join(map(repr, extra))}; expected exactly "
                           f"{', '.join(map(repr, expect.tensors))}")
    for name, (dtype, shape) in expect.tensors.items():
        got = by_name[name]["shape"]
        if len(got) != len(shape) or any(w is not None and g != w for g, w in zip(got, shape, strict=False)):
            want = [("*" if w is None else w) for w in shape]
            raise _fail(where, f"tensor {name!r} has shape {got}, expected {want}")
        if by_name[name]["dtype"] != dtype:
            raise _fail(where, f"tensor {name!r} has dtype {by_name[name]['dtype']}, expected {dtype}")
    check_meta(meta, expect.meta, where)


def check_meta(meta: dict[str, Any], meta_types: dict[str, Any], where: str) -> None:
    """Every dotted key of `meta_types` present in `meta` with its type (`float` accepts an int, `int` or
    `float` never a bool); a `ModelFileError` names the first key that is not."""
    for key, types in meta_types.items():
        types = types if isinstance(types, tuple) else (types,)
        value: Any = meta
        for part in key.split("."):
            if not isinstance(value, dict) or part not in value:
                raise _fail(where, f"meta key {key!r} is missing")
            value = value[part]
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        ok = ok or (float in types and _is_int(value))
        if not ok:
            names = " or ".join(t.__name__ for t in types)
            raise _fail(where, f"meta key {key!r} is {value!r} ({type(value).__name__}), expected {names}")


def decode_model_bytes(blob: bytes, where: str = "<bytes>", expect: Schema | None = None) -> ModelFile:
    """Validate and decode a model file's bytes; `where` names the file in error messages."""
    blob = bytes(blob)
    min_nbytes = _align(PREAMBLE.size + MIN_HEADER_NBYTES) + CHECKSUM_NBYTES
    if len(blob) < min_nbytes:
        raise _fail(where, f"file is truncated: {len(blob)} bytes, a model file has at least {min_nbytes}")
    magic, version, header_nbytes = PREAMBLE.unpack_from(blob)
    if magic != MAGIC:
        raise _fail(where, f"bad magic {magic!r}, expected {MAGIC!r} (not an sgnav model file)")
    if version not in SUPPORTED_VERSIONS:
        raise _fail(where, f"format version {version} is not supported; this loader reads version(s) "
                           f"{', '.join(map(str, SUPPORTED_VERSIONS))}", REMEDY + " or update sgnav")
    if not MIN_HEADER_NBYTES <= header_nbytes <= MAX_HEADER_NBYTES:
        raise _fail(where, f"header length {header_nbytes} is out of range "
                           f"[{MIN_HEADER_NBYTES}, {MAX_HEADER_NBYTES}]")
    data_start = _align(PREAMBLE.size + header_nbytes)
    if data_start + CHECKSUM_NBYTES > len(blob):
        raise _fail(where, f"file is truncated: header length {header_nbytes} needs at least "
                           f"{data_start + CHECKSUM_NBYTES} bytes, the file has {len(blob)}")
    header = _parse_header(blob[PREAMBLE.size:PREAMBLE.size + header_nbytes], where)
    if header["version"] != version or not _is_int(header["version"]):
        raise _fail(where, f"header version {header['version']!r} does not match the file's version {version}")
    data_end = data_start + header["data_nbytes"]
    if data_end + CHECKSUM_NBYTES > len(blob):
        raise _fail(where, f"file is truncated: the header declares {data_end + CHECKSUM_NBYTES} bytes, "
                           f"the file has {len(blob)}")
    digest = hashlib.sha256(memoryview(blob)[:data_end]).digest()
    if digest != blob[data_end:data_end + CHECKSUM_NBYTES]:
        raise _fail(where, f"sha256 checksum mismatch over bytes [0, {data_end}): the file is corrupted")
    entries = header["tensors"]
    _check_entries(entries, header["data_nbytes"], where)
    if len(blob) > data_end + CHECKSUM_NBYTES:
        raise _fail(where, f"{len(blob) - data_end - CHECKSUM_NBYTES} bytes of trailing garbage after the checksum")
    if expect is not None:
        _check_schema(entries, header["meta"], expect, where)
    tensors = {}
    for e in entries:
        start = data_start + e["offset"]
        disk = np.frombuffer(blob, dtype=DTYPES[e["dtype"]], count=math.prod(e["shape"]), offset=start)
        arr = disk.astype(np.dtype(e["dtype"]), copy=True).reshape(e["shape"])  # native byte order, owned
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise _fail(where, f"tensor {e['name']!r} holds {int((~np.isfinite(arr)).sum())} NaN/inf values")
        arr.flags.writeable = False
        tensors[e["name"]] = arr
    return ModelFile(meta=header["meta"], tensors=tensors, sha256=hashlib.sha256(blob).hexdigest(),
                     version=version, path=where)


def read_model_bytes(path: str | os.PathLike) -> bytes:
    """The raw bytes of a model file; an unreadable file is a ModelFileError naming it."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise _fail(path, f"cannot read the model file ({e.strerror or e})") from e


def read_model_file(path: str | os.PathLike, expect: Schema | None = None) -> ModelFile:
    """Read and validate a model file; any problem (unreadable included) is one ModelFileError."""
    return decode_model_bytes(read_model_bytes(path), where=os.fspath(path), expect=expect)


# ---------------------------------------------------------------- fuzzing

FUZZ_KINDS = ("truncate", "flip", "random", "splice", "version", "header", "resealed")
_FUZZ_VALUES = (-1, 0, 1, 3, 63, 64, 65, 2**31, 2**64, 1.5, "int8", "float64", "", "x", None, True, [], [1],
                [-1, 2], [2**40, 2**40], {}, {"a": 1})


def _fuzz_reference() -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    rng = np.random.default_rng(1234)
    tensors = {
        "w_ih": rng.integers(-127, 128, size=(8, 4)).astype(np.int8),  # (4 * hidden, in)
        "w_scale": rng.uniform(0.001, 0.1, size=8).astype(np.float32),  # (4 * hidden,)
        "bias_q": rng.integers(-1000, 1000, size=8).astype(np.int32),
        "emb": rng.normal(size=(2, 3)).astype(np.float16),
        "lut": np.arange(5, dtype=np.uint8),
        "zero_point": np.array(3, dtype=np.int16),  # 0-d
        "empty": np.zeros((0, 3), np.float32),
    }
    meta = {"arch": "sg-lstm", "hidden": 2, "obs_len": 8, "pred_len": 12, "dt_s": 0.4, "quant": {"scheme": "int8"}}
    return tensors, meta


def _mutate(original: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, bool]:
    """One corrupted copy of `original`; the flag says it was resealed (checksum recomputed)."""
    n = len(original)
    header_nbytes = PREAMBLE.unpack_from(original)[2]
    header_end = PREAMBLE.size + header_nbytes
    data_start = _align(header_end)
    if kind == "truncate":  # one length class at a time: preamble, header, data, checksum
        bounds = [(0, PREAMBLE.size), (PREAMBLE.size, header_end), (header_end, n - CHECKSUM_NBYTES),
                  (n - CHECKSUM_NBYTES, n)][rng.integers(4)]
        return original[:rng.integers(*bounds)], False
    if kind == "flip":
        out = bytearray(original)
        for pos in rng.integers(0, n, size=rng.integers(1, 5)):
            out[pos] ^= int(rng.integers(1, 256))
        return bytes(out), False
    if kind == "random":
        junk = rng.integers(0, 256, size=rng.integers(0, 2 * n)).astype(np.uint8).tobytes()
        return (original[:PREAMBLE.size] + junk if rng.integers(2) else junk), False
    if kind == "splice":
        a, b = sorted(rng.integers(0, n, size=2))
        insert = rng.integers(0, 256, size=rng.integers(0, 70)).astype(np.uint8).tobytes()
        return original[:a] + insert + original[b:], False
    if kind == "version":
        version = int(rng.choice([0, 2, 3, 255, 2**31, 2**32 - 1]))
        return original[:8] + struct.pack("<I", version) + original[12:], False
    header = json.loads(original[PREAMBLE.size:header_end])
    data = original[data_start:n - CHECKSUM_NBYTES]
    if rng.integers(2):  # edit the JSON text
        text = bytearray(original[PREAMBLE.size:header_end])
        for pos in rng.integers(0, len(text), size=rng.integers(1, 4)):
            text[pos] = ord(rng.choice(list('{}[]",:-.e0123456789 aZ')))
        header_bytes = bytes(text)
    else:  # edit one field of the parsed header
        target = header if rng.integers(3) == 0 else header["tensors"][rng.integers(len(header["tensors"]))]
        key = str(rng.choice(sorted(target) + ["extra"]))
        if rng.integers(5) == 0:
            target.pop(key, None)
        else:
            target[key] = _FUZZ_VALUES[rng.integers(len(_FUZZ_VALUES))]
        header_bytes = _dumps(header)
    if kind == "header":  # checksum left as it was: must always be refused
        return original[:12] + struct.pack("<I", len(header_bytes)) + header_bytes + original[header_end:], False
    return _seal(header_bytes, data), True


def _same_model(a: ModelFile, b: ModelFile) -> bool:
    return a.meta == b.meta and list(a.tensors) == list(b.tensors) and all(
        x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
        for x, y in zip(a.tensors.values(), b.tensors.values(), strict=True))


def fuzz_model_file(n: int, seed: int = 0) -> dict[str, Any]:
    """Decode `n` corrupted copies of a small reference file; count what the reader does.

    tried: inputs decoded; refused: ModelFileError (the only correct outcome for a corrupted
    file); accepted_invalid: loaded although not resealed and not the reference model (a silently
    wrong model; must be 0); accepted_resealed: header edits with a recomputed checksum that form a
    valid file; errors: any other exception (must be 0), the first few in error_examples.
    """
    rng = np.random.default_rng(seed)
    original = encode_model_bytes(*_fuzz_reference())
    reference = decode_model_bytes(original)
    out: dict[str, Any] = {"tried": 0, "refused": 0, "accepted_invalid": 0, "accepted_resealed": 0,
                           "errors": 0, "error_examples": []}
    for i in range(n):
        kind = FUZZ_KINDS[i % len(FUZZ_KINDS)]
        blob, resealed = _mutate(original, kind, rng)
        out["tried"] += 1
        try:
            got = decode_model_bytes(blob, where=f"<fuzz {i} {kind}>")
        except ModelFileError:
            out["refused"] += 1
        except Exception as e:  # counting these is the point: there must be none
            out["errors"] += 1
            if len(out["error_examples"]) < 5:
                out["error_examples"].append(f"{kind}: {type(e).__name__}: {str(e)[:200]}")
        else:
            if resealed:
                out["accepted_resealed"] += 1
            elif not _same_model(got, reference):
                out["accepted_invalid"] += 1
    return out
