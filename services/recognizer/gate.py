"""The unfamiliar-motion gate: a window must look like what the model was trained on before it
may count toward an action.

A softmax is confidently wrong on motion it never saw (waving read as stab at 0.95), so the
FSM's confidence floor cannot tell "this is a cut" from "this is nothing I know". The gate scores
each window and a window below the checkpoint's threshold is *unsure*: it holds the FSM like low
confidence does (it never starts or switches an action) and shows as "unsure" in `Recognition`.

Scores (chosen by measurement, docs/model.md *Unfamiliar-motion gate*):
- **mahalanobis** (the default; Lee et al., NeurIPS 2018): the negative squared Mahalanobis
  distance of the window's pooled features (what the head reads) to the nearest action's mean,
  with one covariance shared by the four actions, fitted on the checkpoint's correctly
  recognised training windows. Waving or drinking pushes the features far from every action.
- **energy** (Liu et al., NeurIPS 2020): T logsumexp(logits / T). Measured here it ranks
  non-actions *above* actions (AUROC 0.32-0.37): their large motions make large logits.
- **msp**: the top softmax probability (the confidence floor's own measure), for comparison.

The threshold passes `tpr` of the fitting windows (95 % by default), so the gate costs at most 5 %
of familiar action windows, which the FSM's K-in-a-row absorbs. Everything is stored in the
checkpoint as a small table, so a checkpoint without it still loads and runs with the gate off
(the recognizer says so at start).

    gate = FamiliarityGate.from_dict(ck.gate)     # None: no gate fitted
    score = gate.score(logits, features); gate.passes(score)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

SCORES = ("mahalanobis", "energy", "msp")


@dataclass(frozen=True)
class FamiliarityGate:
    """Score and threshold: a window passes when its score >= threshold."""

    threshold: float
    score_name: str = "mahalanobis"
    temperature: float = 1.0
    tpr: float = 0.95  # share of familiar action windows the threshold was fitted to pass
    fitted_windows: int = 0
    means: list[list[float]] = field(default_factory=list)  # mahalanobis: per action [K][C]
    precision: list[list[float]] = field(default_factory=list)  # mahalanobis: shared [C][C]

    def __post_init__(self) -> None:
        if self.score_name not in SCORES:
            raise ValueError(f"gate score must be one of {SCORES}, got {self.score_name!r}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"gate threshold must be finite, got {self.threshold!r}")
        if not self.temperature > 0:
            raise ValueError(f"gate temperature must be > 0, got {self.temperature!r}")
        if not 0.0 < self.tpr <= 1.0:
            raise ValueError(f"gate tpr must be in (0, 1], got {self.tpr!r}")
        if self.score_name == "mahalanobis":
            mu, prec = np.asarray(self.means, dtype=np.float64), np.asarray(self.precision, dtype=np.float64)
            if mu.ndim != 2 or prec.shape != (mu.shape[1], mu.shape[1]) or not np.isfinite(prec).all():
                raise ValueError(
                    f"mahalanobis gate needs means [K][C] and a finite precision [C][C], got "
                    f"{mu.shape} and {prec.shape}"
                )
            # P = L L^T: the distance to each mean is |f L - mu L|^2, one [C] x [C, C] product a
            # frame (the live recognizer's budget for the gate is 0.1 ms)
            try:
                chol = np.linalg.cholesky(prec)
            except np.linalg.LinAlgError:
                raise ValueError("mahalanobis gate's precision is not positive definite") from None
            # torch, not numpy, for the per-frame product: numpy's BLAS took 1.5 ms for this [C] x
            # [C, C] product on the loaded 2-core machine (its threads), torch's one thread 0.13 ms
            object.__setattr__(self, "_chol", torch.from_numpy(chol.astype(np.float32)))
            object.__setattr__(self, "_mu_chol", torch.from_numpy((mu @ chol).astype(np.float32)))
            # One window (the live recognizer, every frame): |f L - mu_k L|^2 = f P f - 2 f P mu_k +
            # mu_k P mu_k, so one [C + K, C] mat-vec gives f L (whose square is f P f) and the K
            # products f P mu_k at once; the rest is arithmetic on C + K numbers. The batch form
            # above took ~10 torch calls a window (~50 us of call overhead), this one 1.
            stacked = np.concatenate([chol.T, mu @ prec], axis=0)  # [C + K, C]
            object.__setattr__(self, "_stacked", torch.from_numpy(np.ascontiguousarray(stacked)))
            object.__setattr__(self, "_mu_p_mu", np.einsum("kc,cd,kd->k", mu, prec, mu))

    @property
    def needs_features(self) -> bool:
        return self.score_name == "mahalanobis"

    @property
    def n_features(self) -> int:
        return int(np.asarray(self.means).shape[1]) if self.needs_features else 0

    def score(self, logits: np.ndarray, features: np.ndarray | None = None) -> Any:
        """Familiarity of logits [..., K'] / pooled features [..., C]: higher = more familiar."""
        if self.needs_features:
            if features is None:
                raise ValueError("the mahalanobis gate needs the pooled features")
            if isinstance(features, torch.Tensor) and features.ndim == 1:
                return self._score_one(features)
            f = torch.as_tensor(np.asarray(features, dtype=np.float32))
            z = f @ self._chol  # type: ignore[attr-defined]
            dist = (z.unsqueeze(-2) - self._mu_chol).square_().sum(-1)  # type: ignore[attr-defined]
            out = -dist.min(dim=-1).values
            return float(out) if out.ndim == 0 else out.double().numpy()
        return familiarity(np.asarray(logits, dtype=np.float64), self.score_name, self.temperature)

    def _score_one(self, features: torch.Tensor) -> float:
        """The Mahalanobis score of one pooled-feature vector [C] (float64: the expanded square
        subtracts large terms, which float32 would leave a few units off)."""
        c = self._stacked.shape[1]  # type: ignore[attr-defined]
        y = torch.mv(self._stacked, features.double()).numpy()  # type: ignore[attr-defined]
        z, fpm = y[:c], y[c:]
        dist = float(z @ z) + (self._mu_p_mu - 2.0 * fpm)  # type: ignore[attr-defined]
        return -float(dist.min())

    def passes(self, score: float) -> bool:
        return bool(score >= self.threshold)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> FamiliarityGate | None:
        if not table:
            return None
        return cls(**table)


def fit_mahalanobis(
    features: np.ndarray, labels: np.ndarray, n_classes: int, ridge: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Class means [K, C] and the shared precision [C, C] (ridge-regularised covariance)."""
    present = [k for k in range(n_classes) if (labels == k).any()]
    if not present:
        raise ValueError("no windows to fit the gate on")
    means = np.stack([features[labels == k].mean(0) for k in present])
    centred = np.concatenate([features[labels == k] - means[i] for i, k in enumerate(present)])
    cov = np.cov(centred.T) if len(centred) > 1 else np.zeros((features.shape[1],) * 2)
    cov = np.atleast_2d(cov) + ridge * (np.trace(np.atleast_2d(cov)) / features.shape[1] + 1e-6) * np.eye(
        features.shape[1]
    )
    return means, np.linalg.inv(cov)


def familiarity(logits: np.ndarray, score_name: str = "energy", temperature: float = 1.0) -> Any:
    """A logits-only score over the last axis: 'energy' = T logsumexp(z / T), 'msp' = max softmax."""
    z = np.asarray(logits, dtype=np.float64)
    m = z.max(axis=-1, keepdims=True)
    if score_name == "energy":
        lse = m[..., 0] / temperature + np.log(np.exp((z - m) / temperature).sum(axis=-1))
        out = temperature * lse
    elif score_name == "msp":
        e = np.exp(z - m)
        out = (e / e.sum(axis=-1, keepdims=True)).max(axis=-1)
    else:
        raise ValueError(f"unknown score {score_name!r}; valid: energy, msp")
    return float(out) if np.ndim(out) == 0 else out


def threshold_at_tpr(scores: np.ndarray, tpr: float) -> float:
    """The score that `tpr` of `scores` reach (their (1 - tpr) quantile)."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.size == 0:
        raise ValueError("no windows to fit the gate on")
    return float(np.quantile(scores, 1.0 - tpr))


def auroc(inliers: np.ndarray, outliers: np.ndarray) -> float:
    """Probability that an inlier scores above an outlier (ties count half): the ROC's area."""
    a = np.asarray(inliers, dtype=np.float64)
    b = np.asarray(outliers, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        return float("nan")
    from scipy.stats import rankdata

    ranks = rankdata(np.concatenate([a, b]), method="average")  # ties count half
    r_in = ranks[: len(a)].sum()
    return float((r_in - len(a) * (len(a) + 1) / 2.0) / (len(a) * len(b)))


def fpr_at_tpr(inliers: np.ndarray, outliers: np.ndarray, tpr: float = 0.95) -> float:
    """Share of outliers passing the threshold that passes `tpr` of the inliers."""
    if len(inliers) == 0 or len(outliers) == 0:
        return float("nan")
    t = threshold_at_tpr(inliers, tpr)
    return float((np.asarray(outliers) >= t).mean())
