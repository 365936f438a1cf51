"""The unfamiliar-motion gate: a window must look like what the model was trained on before it
may count toward an action.

A softmax is confidently wrong on motion it never saw (waving read as stab at 0.95), so the
FSM's confidence floor cannot tell "this is a cut" from "this is nothing I know". The gate scores
each window by the energy of its logits (Liu et al., "Energy-based Out-of-distribution
Detection", NeurIPS 2020): familiarity = T * logsumexp(logits / T), the negative free energy,
which is high where the model's logits are large overall -- on the motions it was trained on --
and low on motions that push no class up. The threshold is fitted when a checkpoint is made, on
that run's action windows: the familiarity that `tpr` of the correctly recognised action windows
reach (95 % by default), so the gate costs at most 5 % of familiar action windows, which the FSM's
K-in-a-row absorbs. A window that fails is *unsure*: it holds the FSM like low confidence does
(it never starts or switches an action) and shows as "unsure" in `Recognition`.

Measured against the maximum softmax probability on the same windows (docs/model.md, *Gate*),
and stored in the checkpoint as a small table, so a checkpoint without it still loads and runs
with the gate off (the recognizer says so at start).

    gate = FamiliarityGate.from_dict(ck.gate)     # None: no gate fitted
    score = gate.score(logits); gate.passes(score)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

SCORES = ("energy", "msp")


@dataclass(frozen=True)
class FamiliarityGate:
    """Score and threshold: a window passes when score(logits) >= threshold."""

    threshold: float
    score_name: str = "energy"
    temperature: float = 1.0
    tpr: float = 0.95  # share of familiar action windows the threshold was fitted to pass
    fitted_windows: int = 0

    def __post_init__(self) -> None:
        if self.score_name not in SCORES:
            raise ValueError(f"gate score must be one of {SCORES}, got {self.score_name!r}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"gate threshold must be finite, got {self.threshold!r}")
        if not self.temperature > 0:
            raise ValueError(f"gate temperature must be > 0, got {self.temperature!r}")
        if not 0.0 < self.tpr <= 1.0:
            raise ValueError(f"gate tpr must be in (0, 1], got {self.tpr!r}")

    def score(self, logits: np.ndarray) -> np.ndarray | float:
        """Familiarity of logits [..., C]: higher = more like the training windows."""
        return familiarity(np.asarray(logits, dtype=np.float64), self.score_name, self.temperature)

    def passes(self, score: float) -> bool:
        return bool(score >= self.threshold)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None) -> FamiliarityGate | None:
        if not table:
            return None
        return cls(**table)


def familiarity(logits: np.ndarray, score_name: str = "energy", temperature: float = 1.0) -> Any:
    """The named score over the last axis: 'energy' = T logsumexp(z / T), 'msp' = max softmax."""
    z = np.asarray(logits, dtype=np.float64)
    m = z.max(axis=-1, keepdims=True)
    if score_name == "energy":
        lse = m[..., 0] / temperature + np.log(np.exp((z - m) / temperature).sum(axis=-1))
        out = temperature * lse
    elif score_name == "msp":
        e = np.exp(z - m)
        out = (e / e.sum(axis=-1, keepdims=True)).max(axis=-1)
    else:
        raise ValueError(f"unknown score {score_name!r}; valid: {', '.join(SCORES)}")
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
