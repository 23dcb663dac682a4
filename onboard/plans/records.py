"""The plan records: what a plan and a library are, once read from or before written to a file.

Plan holds one optimised flight (reference states, feed-forward inputs, feedback gains) in the
state layout below; Library holds the plans made for one robot. The file format is in tlib.py,
the checks a plan must pass before it may be flown in validation.py.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

_Q_MAX = 2**31 - 1

# State layout (host_tools.model's): p(3), quat xyzw(4), q_t, dp(3), omega(3), dq_t.
QUAT_SLICE = slice(3, 7)
PITCH_INDEX = 7
YAW_INDEX = 8
LENGTH_INDEX = 9  # 3-DoF only


class LibraryError(ValueError):
    """A plan library that must not be flown; the message says what is wrong and what is allowed."""


@dataclass(frozen=True)
class TailDims:
    nx: int
    ndx: int
    nu: int


TAIL_DIMS = {"2dof": TailDims(nx=17, ndx=16, nu=2), "3dof": TailDims(nx=19, ndx=18, nu=3)}


def gain_steps(K: np.ndarray) -> np.ndarray:
    """The power-of-two step of each gain entry (i, j) on which a plan's gains lie:
    2**ceil(log2(max_t |K[t, i, j]| / (2**31 - 1))), so each gain is an int32 multiple of it
    (how a .tlib file stores them, plans.arrays)."""
    peak = np.max(np.abs(K), axis=0) if K.shape[0] else np.zeros(K.shape[1:])
    steps = np.ones_like(peak)
    nz = peak > 0.0
    steps[nz] = np.exp2(np.ceil(np.log2(peak[nz] / _Q_MAX)))
    return steps


def quantize_gains(K: Any) -> Any:
    """Finite float gains (N, nu, ndx) rounded onto their steps: off by at most max_t |K| * 2**-31
    per entry, and returned as given when already on them. Anything else is returned as given
    (the plan checks refuse it with a message)."""
    if not (isinstance(K, np.ndarray) and K.ndim == 3 and K.dtype.kind == "f" and np.all(np.isfinite(K))):
        return K
    steps = gain_steps(K)
    q = np.rint(K / steps) * steps
    return K if np.array_equal(q, K) else q


@dataclass(frozen=True)
class Plan:
    """One optimised flight: reference states, feed-forward inputs and feedback gains.

    A file stores the gains on their grid (quantize_gains): the host makes its plans with gains
    already on it, so the plan it holds is the plan the robot loads and a round trip is exact.
    """

    name: str
    tail: str
    init_quat: np.ndarray
    height: float
    t: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    K: np.ndarray
    length: np.ndarray
    retract_start: float
    touchdown_time: float
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.us)[0])

    def __eq__(self, other: object) -> bool:
        # Arrays compare exactly, element by element: what a round trip must preserve.
        if not isinstance(other, Plan):
            return NotImplemented
        arrays = ("init_quat", "t", "xs", "us", "K", "length")
        scalars = ("name", "tail", "height", "retract_start", "touchdown_time", "figures")
        return all(getattr(self, s) == getattr(other, s) for s in scalars) and all(
            np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays
        )


@dataclass(frozen=True)
class Library:
    """Plans for one robot, as written by the host and validated on load."""

    plans: tuple[Plan, ...]
    robot_name: str
    robot_hash: str
    created_utc: str
    tool_version: str
    meta: dict[str, Any] = field(default_factory=dict)
