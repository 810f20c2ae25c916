"""Independent float64 NumPy references shared by the tests (imported as a module
from tests/, which pytest puts on the path)."""

from __future__ import annotations

import numpy as np


def kabsch_svd_reference(p: np.ndarray, q: np.ndarray, w: np.ndarray | None = None):
    """Weighted Kabsch by SVD in float64 (Eq. 14-15): R, t minimising
    sum_i w_i |R p_i + t - q_i|^2 for p, q (N, D); w (N,) (None: equal weights)."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    w = np.ones(len(p)) if w is None else np.asarray(w, np.float64)
    w = w / w.sum()
    cp, cq = w @ p, w @ q
    H = (p - cp).T @ np.diag(w) @ (q - cq)
    U, _, Vt = np.linalg.svd(H)
    S = np.eye(p.shape[1])
    S[-1, -1] = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ S @ U.T
    return R, cq - R @ cp
