"""The planner server's wire format (openpi's convention): msgpack, with numpy arrays as
`{"__ndarray__": True, "data": bytes, "dtype": str, "shape": list}`."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

ALLOWED_KINDS = "biuf"
"""Array dtypes accepted from the wire: bool, integers and floats (never objects)."""


class WireError(ValueError):
    """A message that does not decode to what the protocol expects."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in ALLOWED_KINDS:
            raise TypeError(f"cannot send an array of dtype {obj.dtype}")
        arr = np.ascontiguousarray(obj)
        return {"__ndarray__": True, "data": arr.tobytes(), "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send a {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    if obj.get("__ndarray__") is not True:
        return obj
    try:
        dtype, shape = np.dtype(obj["dtype"]), tuple(int(n) for n in obj["shape"])
        if dtype.kind not in ALLOWED_KINDS:
            raise WireError(f"arrays of dtype {dtype} are not accepted")
        data = obj["data"]
        if len(data) != dtype.itemsize * int(np.prod(shape)):
            raise WireError(f"array data of {len(data)} bytes does not fit shape {shape} of {dtype}")
        return np.frombuffer(data, dtype).reshape(shape)
    except (KeyError, TypeError) as exc:
        raise WireError(f"malformed array ({exc})") from exc


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """Decode a message; anything that is not valid msgpack of the protocol is a WireError."""
    if not isinstance(data, bytes | bytearray):
        raise WireError("expected a binary message")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False)
    except WireError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise WireError(f"not a msgpack message ({exc})") from exc
