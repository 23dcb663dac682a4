"""Batched evaluation of a CasADi Function straight from and into numpy memory.

A node's inputs are rows of C-contiguous (N, n) arrays, which is exactly CasADi's column-major
(n, N) layout, so the mapped Function reads and writes numpy buffers without conversion
(`Function.buffer`). Converting the sparse DM outputs of a horizon's Jacobians to numpy cost
more than evaluating them; this path costs nothing but the evaluation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np


@dataclass
class BatchEvaluator:
    """fn evaluated over N nodes at once; one mapped Function and buffer per N (not thread-safe)."""

    fn: ca.Function
    parallel: str = "serial"
    _dense: ca.Function | None = None
    _maps: dict[int, tuple[ca.Function, object, object]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ins = [ca.MX.sym(self.fn.name_in(i), self.fn.sparsity_in(i)) for i in range(self.fn.n_in())]
        outs = self.fn.call(ins)
        self._dense = ca.Function(self.fn.name() + "_dense", ins, [ca.densify(o) for o in outs])
        self._in_size = [self.fn.numel_in(i) for i in range(self.fn.n_in())]
        self._out_shape = [self.fn.size_out(i) for i in range(self.fn.n_out())]

    def _mapped(self, n: int):
        if n not in self._maps:
            f = self._dense if n == 1 else self._dense.map(n, self.parallel, 2)
            buf, run = f.buffer()
            self._maps[n] = (f, buf, run)
        return self._maps[n]

    def __call__(self, *args: np.ndarray) -> tuple[list[np.ndarray], bool]:
        """Inputs (n_i,) or (N, n_i) (broadcast); outputs (N, r) or (N, r, c), and whether all
        inputs were single nodes (callers then drop the leading axis)."""
        arrs = [np.asarray(a, dtype=float) for a in args]
        single = all(a.ndim <= 1 for a in arrs)
        n = max((a.shape[0] for a in arrs if a.ndim == 2), default=1)
        cols = []
        for a, size in zip(arrs, self._in_size):
            if a.shape != (n, size) or not a.flags.c_contiguous:  # rows as they are need no copy
                a = np.ascontiguousarray(np.broadcast_to(a.reshape(-1, size) if a.ndim == 2 else a.reshape(1, size),
                                                         (n, size)))
            cols.append(a)
        _, buf, run = self._mapped(n)
        outs = [np.empty((n, c, r)) for r, c in self._out_shape]
        for i, a in enumerate(cols):
            buf.set_arg(i, memoryview(a))
        for i, o in enumerate(outs):
            buf.set_res(i, memoryview(o))
        run()
        res = [o[:, 0, :] if c == 1 else o.transpose(0, 2, 1) for o, (r, c) in zip(outs, self._out_shape)]
        return res, single
