"""A tiny deterministic safetensors writer/reader.

The writer emits a byte-stable file: header keys sorted ("__metadata__" first, then
tensor names in sorted order), tensors laid out in that order, header padded with spaces
to a multiple of 8 bytes. Files load with the `safetensors` package as usual (the tests
check that); we write our own so that regenerated fixtures are identical byte for byte
whatever the map ordering of a library version.
"""
from __future__ import annotations

import json
import struct
from typing import Dict, Optional

import numpy as np
import torch

_DT = {
    torch.float32: ("F32", np.float32),
    torch.int32: ("I32", np.int32),
    torch.uint8: ("U8", np.uint8),
    torch.int64: ("I64", np.int64),
    torch.float16: ("F16", np.float16),
}
_DT_BACK = {v[0]: v[1] for v in _DT.values()}


def save(tensors: Dict[str, torch.Tensor], path: str, metadata: Optional[Dict[str, str]] = None):
    header = {}
    if metadata:
        header["__metadata__"] = {k: metadata[k] for k in sorted(metadata)}
    blobs = []
    off = 0
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        code, npdt = _DT[t.dtype]
        b = t.numpy().astype(npdt, copy=False).tobytes(order="C")
        header[name] = {"dtype": code, "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def load(path: str):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {})
    base = 8 + n
    out = {}
    for name, info in header.items():
        b, e = info["data_offsets"]
        arr = np.frombuffer(data[base + b:base + e], dtype=_DT_BACK[info["dtype"]]).reshape(info["shape"])
        out[name] = torch.from_numpy(arr.copy())
    return out, meta
