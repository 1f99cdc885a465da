"""Decoder plugin for the `zenoh` command-line client (PyPI `zenoh-cli`).

    zenoh --connect tcp/127.0.0.1:7447 --listen tcp/127.0.0.1:0 \\
          --cfg scouting/multicast/enabled:false \\
          subscribe -k 'sbu/**' --decoder omnizen --line '{key} {value}'

zenoh-cli finds decoders through the entry-point group `zenoh_cli.codecs.decoders`
(omnizen registers `omnizen = "omnizen.stack.cli.zenoh_cli_codec:decode"`) and calls
`decode(key, payload_bytes) -> str` for every sample, printing the string through its
`--line` template. Each sample becomes one JSON line: the message's fields, with arrays of
more than `MAX_INLINE` values summarised (shape, dtype, min, max, non-finite count) and
NaN/inf as strings, so the output stays readable and `jq`-friendly. A payload that is not
an omnizen message becomes an `{"error": ...}` line; this function never raises, because
zenoh-cli drops a sample whose decoder raises with a traceback on stderr.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from typing import Any

import numpy as np

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError

MAX_INLINE = 16  # arrays up to this many values are printed in full


def summarise_array(arr: np.ndarray) -> Any:
    """A short array as (nested) lists; a long one as a one-line description."""
    if arr.size <= MAX_INLINE:
        return plain(arr.tolist())
    shape = "x".join(str(d) for d in arr.shape)
    text = f"<{shape} {arr.dtype}"
    if arr.dtype.kind in "fiub":
        values = arr.astype(np.float64, copy=False)
        finite = np.isfinite(values)
        if finite.any():
            text += f": min {values[finite].min():.6g} max {values[finite].max():.6g}"
        if not finite.all():
            text += f", {int((~finite).sum())} non-finite"
    return text + ">"


def plain(value: Any) -> Any:
    """JSON-safe: NaN/inf as strings, numpy scalars and arrays as Python values."""
    if isinstance(value, np.ndarray):
        return summarise_array(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def message_dict(msg: msgs.Message) -> dict[str, Any]:
    """type, header, then the fields in schema order, JSON-safe and abbreviated."""
    out: dict[str, Any] = {"type": msg.TYPE, "header": plain(vars(msg.header).copy())}
    for f in fields(msg):
        if f.name != "header":
            out[f.name] = plain(getattr(msg, f.name))
    return out


def decode(key: Any, value: bytes) -> str:
    """zenoh-cli decoder: one JSON line per sample, an error line for anything else."""
    try:
        msg = msgs.decode(value)
        return json.dumps(message_dict(msg), ensure_ascii=False, allow_nan=False)
    except DecodeError as exc:
        reason = str(exc)
    except Exception as exc:  # a bug here must not cost the user the rest of the stream
        reason = f"decoder failed: {exc.__class__.__name__}: {exc}"
    return json.dumps({"error": f"not an omnizen message: {reason}", "bytes": len(value)})
