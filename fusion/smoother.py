"""Offline smoothing of the EKF: a Rauch–Tung–Striebel pass backwards over a whole take.

The causal filter at sample k has seen samples up to k; a take that is over has all of them.
The RTS smoother (after Särkkä, "Bayesian Filtering and Smoothing", 2013, for an error-state
filter as in Solà, arXiv:1711.02508) runs backwards from the last estimate, correcting each
filtered estimate by what the next smoothed one says about it:

    C_k = P_k|k Φ_k+1ᵀ P_k+1|k⁻¹
    δ   = x^s_k+1 ⊟ x̂_k+1|k        (attitude 2·vec(q̂_k+1|k⁻¹ ⊗ q^s_k+1), bias difference)
    x^s_k = x̂_k|k ⊞ C_k δ          (q ⊗ [1, δθ/2], normalised; bias added)

vectorised over the sensors, a loop over the samples. Where a sensor's filter started again
(its first sample, or a re-acquisition after a saturated gyro) the chain is cut: the estimate
before the cut is smoothed from its own side only.

:class:`EkfRecord` is set on :attr:`Ekf.record <.ekf.Ekf.record>` before a take to keep, per
step, the predicted and the updated state and covariance and the transition (in float32: about
8 KB a step for 17 sensors, so a 10-minute take at 100 Hz needs some 500 MB).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .ekf import _mul_increment, _normalize4
from .quaternion import conj, mul

__all__ = ["EkfRecord", "rts_smooth"]

Array = npt.NDArray[np.float64]


class EkfRecord:
    """What the filter was at every step: set it on the filter, then run the take."""

    def __init__(self) -> None:
        self.q_pred: list[Array] = []
        self.b_pred: list[Array] = []
        self.p_pred: list[npt.NDArray[np.float32]] = []
        self.phi: list[npt.NDArray[np.float32]] = []
        self.cut: list[npt.NDArray[np.bool_]] = []
        self.q_post: list[Array] = []
        self.b_post: list[Array] = []
        self.p_post: list[npt.NDArray[np.float32]] = []

    def __len__(self) -> int:
        return len(self.q_post)

    def predicted(self, q: Array, bias: Array, p: Array, phi: Array,
                  started: npt.NDArray[np.intp] | None, idle: npt.NDArray[np.bool_]) -> None:
        cut = idle.copy()
        if started is not None:
            cut[started] = True
        self.q_pred.append(q.copy())
        self.b_pred.append(bias.copy())
        self.p_pred.append(p.astype(np.float32))
        self.phi.append(phi.astype(np.float32))
        self.cut.append(cut)

    def updated(self, q: Array, bias: Array, p: Array) -> None:
        self.q_post.append(q.copy())
        self.b_post.append(bias.copy())
        self.p_post.append(p.astype(np.float32))


def rts_smooth(rec: EkfRecord) -> Array:
    """The smoothed orientations (T, N, 4), w first, of every step the record holds."""
    t = len(rec)
    if t == 0:
        raise ValueError("the record is empty: set Ekf.record before running the take")
    out = np.empty((t, *rec.q_post[0].shape))
    qs, bs = rec.q_post[-1].copy(), rec.b_post[-1].copy()
    out[-1] = qs
    for k in range(t - 2, -1, -1):
        pk = rec.p_post[k].astype(np.float64)
        pp = rec.p_pred[k + 1].astype(np.float64)
        f = rec.phi[k + 1].astype(np.float64)
        # C = P_k Fᵀ P_pred⁻¹, so Cᵀ = P_pred⁻¹ F P_k (P_pred symmetric): one batched solve
        c = np.linalg.solve(pp, f @ pk).transpose(0, 2, 1)
        e = mul(conj(rec.q_pred[k + 1]), qs)
        e = np.where(e[:, :1] < 0, -e, e)
        d = np.concatenate([2.0 * e[:, 1:], bs - rec.b_pred[k + 1]], axis=1)
        corr = np.einsum("nij,nj->ni", c, d)
        q_new = _normalize4(_mul_increment(rec.q_post[k], 0.5 * corr[:, :3]))
        b_new = rec.b_post[k] + corr[:, 3:]
        cut = rec.cut[k + 1][:, None]  # the filter started again after k: nothing flows back
        qs = np.where(cut, rec.q_post[k], q_new)
        bs = np.where(cut, rec.b_post[k], b_new)
        out[k] = qs
    return out
