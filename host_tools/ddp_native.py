"""The DDP's sequential sweeps in C: ddp_native.c built once with the system compiler, cached.

The backward pass and the step model are loops over nodes of small matrix products; in numpy
each node costs tens of microseconds of call overhead, in C the arithmetic (~1 ms for N = 200,
ndx = 16). `kernels()` builds the library on first use into the model cache
(host_tools.model_compile, the same hash-and-lock scheme; ~0.5 s) and loads it with ctypes.
Without a compiler, or with TAILRIGHT_NATIVE_DDP=0, it returns None and the caller uses the
numpy path, which computes the same thing (tests/test_ddp_native.py compares them).
"""
from __future__ import annotations

import ctypes
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from host_tools.model_compile import Compiler, cached_build

SOURCE = Path(__file__).with_name("ddp_native.c")
FLAGS = ("-O3", "-fPIC", "-shared")
MAX_NU = 3  # the C box-QP enumerates the faces of boxes up to this many inputs

_dbl = ctypes.POINTER(ctypes.c_double)


@dataclass
class Kernels:
    lib: ctypes.CDLL
    path: Path

    def backward(self, N: int, ndx: int, nu: int, arrays: tuple[np.ndarray, ...], reg: float,
                 lo: np.ndarray | None, hi: np.ndarray | None) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(status, kff, K, Qu); status 0 ok, -1-k not PD at node k, <= -1000000 box-QP fallback."""
        kff = np.empty((N, nu))
        K = np.empty((N, nu, ndx))
        qu = np.empty((N, nu))
        ws = np.empty(4 * ndx * ndx + 4 * ndx + 2 * nu * ndx)
        bounds = (None, None) if lo is None else (_c(lo), _c(hi))
        status = self.lib.ddp_backward(
            N, ndx, nu, *(_ptr(a) for a in arrays), ctypes.c_double(reg),
            *(None if b is None else _ptr(b) for b in bounds), _ptr(kff), _ptr(K), _ptr(qu), _ptr(ws),
        )
        return int(status), kff, K, qu

    def step_model(self, N: int, ndx: int, nu: int, arrays: tuple[np.ndarray, ...]) -> tuple[float, float]:
        out = np.empty(2)
        ws = np.empty(2 * ndx + nu)
        self.lib.ddp_step_model(N, ndx, nu, *(_ptr(a) for a in arrays), _ptr(out), _ptr(ws))
        return float(out[0]), float(out[1])


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def _ptr(a: np.ndarray):
    if not (a.flags.c_contiguous and a.dtype == np.float64):
        raise ValueError("ddp_native: arrays must be C-contiguous float64")
    return a.ctypes.data_as(_dbl)


_STATE: dict[str, object] = {}


def kernels() -> Kernels | None:
    """The loaded kernels, or None (reason in `unavailable_reason()`); built once per process."""
    if "kernels" not in _STATE:
        _STATE["kernels"], _STATE["reason"] = _load()
    return _STATE["kernels"]  # type: ignore[return-value]


def unavailable_reason() -> str:
    kernels()
    return str(_STATE.get("reason") or "")


def _load() -> tuple[Kernels | None, str]:
    if os.environ.get("TAILRIGHT_NATIVE_DDP", "1") == "0":
        return None, "disabled by TAILRIGHT_NATIVE_DDP=0"
    compiler = Compiler()
    cc = compiler.compiler_path()
    if cc is None:
        return None, "no C compiler found (CC, gcc, cc): DDP sweeps run in numpy"
    try:
        so, _ = cached_build(SOURCE, "ddp_native", cc, FLAGS, compiler.cache_dir)
        lib = ctypes.CDLL(str(so))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        return None, f"ddp_native.c did not build ({exc}): DDP sweeps run in numpy"
    lib.ddp_backward.restype = ctypes.c_int
    lib.ddp_backward.argtypes = [ctypes.c_int] * 3 + [_dbl] * 8 + [ctypes.c_double] + [_dbl] * 6
    lib.ddp_step_model.restype = None
    lib.ddp_step_model.argtypes = [ctypes.c_int] * 3 + [_dbl] * 12
    return Kernels(lib, so), ""
