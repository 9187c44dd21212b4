"""A nomj checkpoint's weights as numpy arrays, read without torch.

A sweep worker whose controller plans through a compiled twin of its operator
(:class:`nomj.fastcost.CompiledDeliveryPlan`, :class:`nomj.fastcost.CompiledUnicyclePlan`) never runs
torch; importing it costs each worker seconds (docs/results.md, Checkpoints read without torch). A
checkpoint is torch's zip format (``torch.save``): a pickle whose only globals are
``collections.OrderedDict``, ``torch._utils._rebuild_tensor_v2`` and the storage types, and one
raw little-endian file per storage. :func:`read_checkpoint` unpickles it with exactly those (any
other global is refused, as ``torch.load(weights_only=True)`` refuses it) and checks what
:func:`nomj.training.load_checkpoint` checks — the format version, the family, the weights' hash,
the file's hash beside it — with the same messages. Tested equal to ``torch.load`` on every shipped
checkpoint, array for array and bit for bit.
"""

from __future__ import annotations

import collections
import hashlib
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

#: torch's storage types and their numpy dtypes (the names ``weights_hash`` writes)
_STORAGES = {
    "FloatStorage": (np.float32, "torch.float32"),
    "DoubleStorage": (np.float64, "torch.float64"),
    "HalfStorage": (np.float16, "torch.float16"),
    "LongStorage": (np.int64, "torch.int64"),
    "IntStorage": (np.int32, "torch.int32"),
    "ShortStorage": (np.int16, "torch.int16"),
    "CharStorage": (np.int8, "torch.int8"),
    "ByteStorage": (np.uint8, "torch.uint8"),
    "BoolStorage": (np.bool_, "torch.bool"),
}


class Tensor(np.ndarray):
    """A weight array that remembers torch's dtype name (for :func:`weights_hash`)."""

    torch_dtype = "torch.float32"


def _rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None):
    data, torch_dtype = storage
    item = data.itemsize
    n = int(np.prod(size)) if len(size) else 1
    if n == 0:
        out = np.zeros(size, data.dtype)
    else:
        out = np.lib.stride_tricks.as_strided(
            data[offset:], shape=tuple(size), strides=tuple(s * item for s in stride)
        ).copy()
    out = out.view(Tensor)
    out.torch_dtype = torch_dtype
    return out


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, archive: zipfile.ZipFile, prefix: str):
        super().__init__(file)
        self.archive, self.prefix = archive, prefix

    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in _STORAGES:
            return name
        raise pickle.UnpicklingError(f"global {module}.{name} is not a weight (refused)")

    def persistent_load(self, pid):
        kind, storage, key, _location, _numel = pid
        if kind != "storage" or storage not in _STORAGES:
            raise pickle.UnpicklingError(f"storage {pid!r} is not a weight storage (refused)")
        dtype, torch_dtype = _STORAGES[storage]
        raw = self.archive.read(f"{self.prefix}/data/{key}")
        return np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")), torch_dtype


def _load(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        pkl = next(n for n in archive.namelist() if n.endswith("/data.pkl"))
        prefix = pkl[: -len("/data.pkl")]
        order = f"{prefix}/byteorder"
        if order in archive.namelist() and archive.read(order).strip() != b"little":
            raise ValueError("a big-endian checkpoint")
        with archive.open(pkl) as fh:
            return _Unpickler(fh, archive, prefix).load()


#: the checkpoint format nomj reads and writes (``meta["format_version"]``)
FORMAT_VERSION = 1

#: the operators nomj ships, one ``<family>.pt`` (and its ``.json`` sidecar) per family
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


def shipped_checkpoint(family: str) -> Path:
    """The shipped checkpoint of ``family`` (an id or alias); a clear error naming those shipped."""
    from .problems import resolve

    fid = resolve(family)
    path = CHECKPOINT_DIR / f"{fid}.pt"
    if not path.is_file():
        available = sorted(p.stem for p in CHECKPOINT_DIR.glob("*.pt"))
        raise ValueError(f"checkpoint: no shipped checkpoint for {fid}; shipped: {available}")
    return path


def file_hash(path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_file(path, meta: dict, digest: str) -> None:
    """Refuse a checkpoint whose weights or file are not the ones written: ``digest`` (the hash of the
    weights read) against ``weights_sha256`` inside it and, when its ``.json`` is beside it, the file's
    ``sha256``."""
    path = Path(path)
    stored = meta.get("weights_sha256")
    if not stored:
        raise ValueError(
            f"checkpoint {str(path)!r}: carries no content hash (written by an older nomj); "
            f"if you trust it, stamp it: nomj checkpoint --stamp {path}"
        )
    if digest != stored:
        raise ValueError(f"checkpoint {str(path)!r}: its weights do not match their hash: the file is corrupted")
    side = path.with_suffix(path.suffix + ".json")
    if side.is_file():
        try:
            expected = json.loads(side.read_text()).get("sha256")
        except ValueError:
            raise ValueError(f"checkpoint {str(path)!r}: its {side.name} is not JSON") from None
        if expected and expected != file_hash(path):
            raise ValueError(
                f"checkpoint {str(path)!r}: the file does not match the sha256 in {side.name}: the file is corrupted "
                "or was replaced"
            )


def check_meta(path, meta: dict, family: str | None) -> None:
    """The format version, and the family when the caller expects one (naming both)."""
    path = Path(path)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"checkpoint {path.name}: format version {version} is not the supported version {FORMAT_VERSION}"
        )
    if family is not None:
        from .problems import resolve

        expected = resolve(family)
        if meta["family"] != expected:
            raise ValueError(f"checkpoint {path.name}: trained for family {meta['family']!r}, not {expected!r}")


def weights_hash(state: dict) -> str:
    """:func:`nomj.training.weights_hash` of a state dict of arrays read here (the same string)."""
    h = hashlib.sha256()
    for name in sorted(state):
        a = np.ascontiguousarray(state[name])
        h.update(f"{name}|{getattr(state[name], 'torch_dtype', 'torch.float32')}|{tuple(a.shape)}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_payload(path, load) -> tuple[dict, dict]:
    """``(payload, meta)`` of a checkpoint file read by ``load(path)`` (torch's loader or
    :func:`read_checkpoint`'s), or a ``ValueError`` naming the file: missing, unreadable (truncated,
    empty, text, foreign), or not a nomj checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: no such file {str(path)!r}")
    try:
        payload = load(path)
        meta = json.loads(payload["meta_json"])
    except Exception as exc:  # noqa: BLE001 - truncated, empty, text or foreign files
        raise ValueError(
            f"checkpoint {str(path)!r}: not a readable nomj checkpoint (truncated, empty or another "
            f"format: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from exc
    if not isinstance(meta, dict) or "state_dict" not in payload:
        raise ValueError(f"checkpoint {str(path)!r}: not a nomj checkpoint (no meta/state_dict)")
    return payload, meta


def read_checkpoint(path, family: str | None = None) -> tuple[dict, dict]:
    """``(meta, state_dict)`` of a nomj checkpoint, the weights as float32 numpy arrays, checked as
    :func:`nomj.training.load_checkpoint` checks them (``ValueError`` naming the file and what is wrong)."""
    payload, meta = read_payload(path, _load)
    state = dict(payload["state_dict"])
    verify_file(path, meta, weights_hash(state))
    check_meta(path, meta, family)
    return meta, state
