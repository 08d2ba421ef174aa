"""The planner server's wire format: openpi's msgpack-numpy, exactly (`openpi_client.msgpack_numpy`).

An array travels as the map {b"__ndarray__": True, b"data": bytes, b"dtype": str, b"shape": list}, a
numpy scalar as {b"__npgeneric__": True, b"data": value, b"dtype": str}, with *bytes* keys (msgpack
binary), which is what openpi writes and reads; the same maps with str keys (what dsdyn wrote before)
are read too. Only bool, integer and float dtypes are accepted (never objects, which would need pickle).
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

ALLOWED_KINDS = "biuf"
"""Array dtypes accepted from the wire: bool, integers and floats (never objects)."""
ARRAY, SCALAR = "__ndarray__", "__npgeneric__"


class WireError(ValueError):
    """A message that does not decode to what the protocol expects."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind not in ALLOWED_KINDS:
        raise TypeError(f"cannot send an array of dtype {obj.dtype}")
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {
            b"__ndarray__": True,
            b"data": arr.tobytes(),
            b"dtype": arr.dtype.str,
            b"shape": list(arr.shape),
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__}")


def _field(obj: dict, name: str) -> Any:
    """A field of an encoded array, under its bytes key (openpi) or its str key."""
    key = name.encode()
    return obj[key] if key in obj else obj[name]


def _decode(obj: dict) -> Any:
    is_array = obj.get(ARRAY.encode(), obj.get(ARRAY)) is True
    if not is_array and obj.get(SCALAR.encode(), obj.get(SCALAR)) is not True:
        return obj
    try:
        dtype = np.dtype(_field(obj, "dtype"))
        if dtype.kind not in ALLOWED_KINDS:
            raise WireError(f"arrays of dtype {dtype} are not accepted")
        if not is_array:
            return dtype.type(_field(obj, "data"))
        shape = tuple(int(n) for n in _field(obj, "shape"))
        data = _field(obj, "data")
        if len(data) != dtype.itemsize * int(np.prod(shape)):
            raise WireError(f"array data of {len(data)} bytes does not fit shape {shape} of {dtype}")
        return np.frombuffer(data, dtype).reshape(shape)
    except WireError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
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
