"""Penalty terms that turn state inequalities g(x) <= 0 into extra state cost for the DDP.

Two forms, used one after the other by `host_tools.ddp` (the HM-DDP idea):

- `AugmentedLagrangian`: the Powell-Hestenes-Rockafellar term
  psi(g) = (max(0, lam + mu g)^2 - lam^2) / (2 mu). It reaches feasibility from any start
  without needing an interior point, and its multiplier update converges to the KKT multipliers.
- `RelaxedBarrier`: t * beta(-g), with beta(z) = -log z for z > delta and the quadratic
  extension 1/2 ((z - 2 delta)/delta)^2 - 1/2 - log delta below (Hauser; Feller-Ebenbauer). It is
  defined everywhere, so a slightly violated start is fine, and it pulls the solution strictly
  inside the feasible set, which the AL solution only touches.

Both work element-wise on g of shape (M, nc) and give the value plus the first and second
derivative with respect to g; the solver chains them with the constraint Jacobian
(Gauss-Newton: the constraint's own curvature is dropped).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentedLagrangian:
    """PHR augmented-Lagrangian term for g <= 0 with multipliers `lam` (>= 0) and penalty `mu`."""

    lam: np.ndarray
    mu: float

    def value(self, g: np.ndarray) -> float:
        s = np.maximum(self.lam + self.mu * g, 0.0)
        return float(np.sum(s * s - self.lam * self.lam) / (2.0 * self.mu))

    def grad_hess(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.lam + self.mu * g
        active = s > 0.0
        return np.where(active, s, 0.0), np.where(active, self.mu, 0.0)

    def multipliers(self, g: np.ndarray) -> np.ndarray:
        """First-order multiplier update lam <- max(0, lam + mu g)."""
        return np.maximum(self.lam + self.mu * g, 0.0)


@dataclass(frozen=True)
class RelaxedBarrier:
    """Relaxed log barrier t * beta(-g; delta) for g <= 0."""

    weight: float
    delta: float

    def value(self, g: np.ndarray) -> float:
        z = -g
        d = self.delta
        inner = z > d
        log_part = -np.log(np.where(inner, z, 1.0))
        quad_part = 0.5 * (((z - 2.0 * d) / d) ** 2 - 1.0) - np.log(d)
        return float(self.weight * np.sum(np.where(inner, log_part, quad_part)))

    def grad_hess(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = -g
        d = self.delta
        inner = z > d
        zs = np.where(inner, z, 1.0)
        t = self.weight
        grad = np.where(inner, t / zs, t * (2.0 * d - z) / (d * d))
        hess = np.where(inner, t / (zs * zs), t / (d * d))
        return grad, hess

    def multipliers(self, g: np.ndarray) -> np.ndarray:
        """Multiplier estimate d(t beta)/dg (>= 0 on the log branch, the KKT analogue)."""
        return np.maximum(self.grad_hess(g)[0], 0.0)
