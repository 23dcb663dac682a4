"""How a plan's arrays are stored in a `.tlib` file: compressed, and the gains in fixed point.

Two codecs, each a zlib stream (the Pi's zlib inflates the README's library in well under a
second) of byte-shuffled little-endian data (the k-th byte of every element together: smooth
trajectories then share their high bytes, which is what makes them compress):

  * "f8z": float64 values, lossless. For t, xs, us and length: the tracker differences the
    measured state against xs, so any rounding there would reach the torque through the gains.
  * "q32z": the feedback gains K (N, nu, ndx) as int32 multiples of one power-of-two step per
    gain entry (i, j): step = 2**ceil(log2(max_t |K[t, i, j]| / (2**31 - 1))), so every |q| <=
    2**31 - 1, stored as differences along the time axis (int32, modulo 2**32: exact) after the
    ndx * nu float64 steps. A gain is off by at most step / 2 = max_t |K[t, i, j]| * 2**-31, so
    the law's output moves by at most sum_j max|K[., i, j]| * 2**-31 * |dx_j|: below 2e-7 N m
    for the README library at the largest deviations its 360-drop sweep saw (README, "Plan
    libraries"). Powers of two make the rounding idempotent: a decoded library re-encodes to
    the same gains (a plan made with its gains on the grid round-trips exactly).

Decoding refuses a stream that does not inflate to exactly the bytes its shape needs, and never
inflates more than that (a small file cannot expand into a Pi's whole memory).
"""
from __future__ import annotations

import math
import zlib
import numpy as np

from onboard.plans.records import LibraryError, gain_steps

F8Z, Q32Z = "f8z", "q32z"
CODECS = (F8Z, Q32Z)
_LEVEL = 6


def _shuffle(raw: bytes, width: int) -> bytes:
    return np.frombuffer(raw, np.uint8).reshape(-1, width).T.tobytes()


def _unshuffle(raw: bytes, width: int) -> bytes:
    return np.frombuffer(raw, np.uint8).reshape(width, -1).T.tobytes()


def encode(codec: str, values: np.ndarray) -> bytes:
    """The compressed bytes of `values` (finite, checked by the caller) in `codec`."""
    a = np.ascontiguousarray(values, dtype="<f8")
    if codec == F8Z:
        return zlib.compress(_shuffle(a.tobytes(), 8), _LEVEL)
    if codec == Q32Z:
        steps = gain_steps(a)
        q = np.rint(a / steps).astype("<i4")
        deltas = np.diff(q, axis=0, prepend=np.zeros((1, *q.shape[1:]), "<i4"))
        return zlib.compress(steps.astype("<f8").tobytes() + _shuffle(deltas.tobytes(), 4), _LEVEL)
    raise ValueError(f"unknown array codec {codec!r} (known: {', '.join(CODECS)})")


def decoded_bytes(codec: str, shape: tuple[int, ...]) -> int:
    """How many bytes `codec`'s stream for an array of `shape` inflates to."""
    count = math.prod(shape)
    if codec == F8Z:
        return 8 * count
    steps = math.prod(shape[1:]) if shape else 0
    return 8 * steps + 4 * count


def decode(codec: str, blob: bytes, shape: tuple[int, ...], where: str) -> np.ndarray:
    """The read-only float64 array of `shape` stored in `blob`; LibraryError naming `where`."""
    if codec not in CODECS:
        raise LibraryError(f"{where}: codec {codec!r} is not allowed (only {', '.join(map(repr, CODECS))})")
    if codec == Q32Z and len(shape) < 2:
        raise LibraryError(f"{where}: codec {Q32Z!r} needs an array of 2 or more dimensions, shape is {list(shape)}")
    raw = _inflate(blob, decoded_bytes(codec, shape), where)
    if codec == F8Z:
        out = np.frombuffer(_unshuffle(raw, 8), "<f8").reshape(shape)
    else:
        out = _dequantize(raw, shape, where)
    out.setflags(write=False)
    return out


def _inflate(blob: bytes, expected: int, where: str) -> bytes:
    d = zlib.decompressobj()
    try:
        raw = d.decompress(blob, expected + 1)
    except zlib.error as exc:
        raise LibraryError(f"{where}: compressed data is damaged ({exc})") from exc
    if len(raw) != expected or not d.eof or d.unused_data:
        got = "more than" if len(raw) > expected else f"{len(raw)} bytes, not"
        raise LibraryError(f"{where}: compressed data inflates to {got} the {expected} bytes its shape needs"
                           + ("" if d.eof else " (stream incomplete)"))
    return raw


def _dequantize(raw: bytes, shape: tuple[int, ...], where: str) -> np.ndarray:
    n_steps = math.prod(shape[1:])
    steps = np.frombuffer(raw[:8 * n_steps], "<f8").reshape(shape[1:])
    if not (np.all(np.isfinite(steps)) and np.all(steps > 0.0)):
        raise LibraryError(f"{where}: gain steps must be finite and > 0")
    deltas = np.frombuffer(_unshuffle(raw[8 * n_steps:], 4), "<i4").reshape(shape)
    q = np.cumsum(deltas, axis=0, dtype="<i4")
    return q * steps
