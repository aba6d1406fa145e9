"""Data files that hold only data: a JSON header and numeric arrays in one ``.npz``, with a
sha256 of both (no pickle anywhere: reading never runs code).

Used where a folder shared between users or runs holds solves (the gallery's run store) and
where a child process is sent work (the renderer): :func:`pack` gives the bytes, :func:`unpack`
reads them back or raises :class:`DataFileError` (not an npz, pickled or object arrays, a
missing or wrong checksum, a header that is not JSON) -- never anything else.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from typing import Any

import numpy as np

__all__ = ["DataFileError", "pack", "unpack", "FORMAT"]

FORMAT = "loopgel.data/1"
_HEADER, _SUM = "__header__", "__sha256__"
_KINDS = "biufc"  # bool, int, unsigned, float, complex: the array kinds stored


class DataFileError(ValueError):
    """A data file that is unreadable, not loopgel's, or fails its checksum."""


def _digest(header: bytes, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(FORMAT.encode())
    h.update(len(header).to_bytes(8, "little"))
    h.update(header)
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not stored as data")


def pack(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """``header`` (JSON: numbers, strings, lists, dicts; non-finite floats allowed) and numeric
    ``arrays`` as the bytes of one npz with a checksum over both."""
    arrays = {str(k): np.asarray(v) for k, v in (arrays or {}).items()}
    for k, a in arrays.items():
        if k in (_HEADER, _SUM) or a.dtype.kind not in _KINDS:
            raise TypeError(f"array {k!r}: only numeric arrays are stored as data (dtype {a.dtype})")
    text = json.dumps({"format": FORMAT, **header}, sort_keys=True, default=_default).encode("utf-8")
    members = {**arrays, _HEADER: np.frombuffer(text, dtype=np.uint8),
               _SUM: np.frombuffer(_digest(text, arrays).encode("ascii"), dtype=np.uint8)}
    buf = io.BytesIO()
    np.savez(buf, **members)
    return buf.getvalue()


def unpack(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of bytes written by :func:`pack`; :class:`DataFileError` otherwise."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, RuntimeError) as e:
        raise DataFileError(f"not a readable data file ({type(e).__name__}: {e})") from None
    except Exception as e:  # noqa: BLE001 - zlib and zipfile raise a variety of errors on damage
        raise DataFileError(f"not a readable data file ({type(e).__name__}: {e})") from None
    head, check = arrays.pop(_HEADER, None), arrays.pop(_SUM, None)
    if head is None or check is None or head.dtype != np.uint8 or check.dtype != np.uint8:
        raise DataFileError("not a loopgel data file (no header or checksum)")
    for k, a in arrays.items():
        if a.dtype.kind not in _KINDS:
            raise DataFileError(f"array {k!r} is not numeric ({a.dtype})")
    text = head.tobytes()
    if _digest(text, arrays) != check.tobytes().decode("ascii", errors="replace"):
        raise DataFileError("checksum mismatch (the file was changed or damaged)")
    try:
        header = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise DataFileError(f"header is not JSON ({type(e).__name__})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise DataFileError(f"not a {FORMAT} file")
    return header, arrays
