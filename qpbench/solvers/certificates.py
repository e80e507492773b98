"""Infeasibility certificates shared by the neural solvers (QP ``Ax = b, Gx ≤ h``)."""

from __future__ import annotations

import logging

import numpy as np

from ._dense import DenseQP

logger = logging.getLogger(__name__)

EPS_CERT = 1e-7


def primal_infeasible(qp: DenseQP, lam: np.ndarray, mu: np.ndarray) -> bool:
    """Farkas test: ``Aᵀλ + Gᵀμ₊ ≈ 0`` and ``bᵀλ + hᵀμ₊ < 0`` (scaled)."""
    mu = np.maximum(mu, 0.0)
    scale = max(float(np.max(np.abs(lam), initial=0.0)), float(np.max(mu, initial=0.0)))
    if not np.isfinite(scale) or scale == 0.0:
        return False
    lam, mu = lam / scale, mu / scale
    r = float(np.max(np.abs(qp.A.T @ lam + qp.G.T @ mu), initial=0.0))
    c = float(qp.b @ lam + qp.h @ mu)
    return r <= EPS_CERT * max(1.0, abs(c)) * 10 and c < -EPS_CERT


def dual_infeasible(qp: DenseQP, d: np.ndarray) -> bool:
    """Unboundedness test: ``Pd ≈ 0, Ad ≈ 0, Gd ≤ 0, qᵀd < 0`` (scaled)."""
    scale = float(np.max(np.abs(d), initial=0.0))
    if not np.isfinite(scale) or scale == 0.0:
        return False
    d = d / scale
    tol = EPS_CERT * 10
    return (
        float(np.max(np.abs(qp.P @ d), initial=0.0)) <= tol
        and float(np.max(np.abs(qp.A @ d), initial=0.0)) <= tol
        and float(np.max(qp.G @ d, initial=0.0)) <= tol
        and float(qp.q @ d) < -EPS_CERT
    )


def infeasibility_status(
    qp: DenseQP, x: np.ndarray, lam: np.ndarray, mu: np.ndarray, direction: np.ndarray
) -> str | None:
    """``"primal_infeasible"``, ``"dual_infeasible"`` or None (no certificate).

    Tries the iterate and the last step direction (iterates of an infeasible
    problem diverge along a certificate).
    """
    n, me = qp.n, qp.b.shape[0]
    dx, dl, dm = direction[:n], direction[n : n + me], direction[n + me :]
    with np.errstate(all="ignore"):
        if primal_infeasible(qp, lam, mu) or primal_infeasible(qp, dl, dm):
            return "primal_infeasible"
        if dual_infeasible(qp, x) or dual_infeasible(qp, dx):
            return "dual_infeasible"
    return None
