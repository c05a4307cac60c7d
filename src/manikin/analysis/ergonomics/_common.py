"""Shared pieces of the RULA and REBA scorers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from manikin.analysis.ergonomics.errors import ErgonomicsInputError

if TYPE_CHECKING:
    from manikin.analysis.ergonomics.angles import SideAngles
    from manikin.analysis.ergonomics.task import Thresholds

__all__ = ["MethodResult", "EPS_DEG", "as_scores"]

#: Numerical tolerance [deg] on the band edges (angles computed from frames carry ~1e-13).
EPS_DEG = 1e-6


def as_scores(name: str, x, lo: int, hi: int) -> np.ndarray:
    """An integer score array in [lo, hi] (raises :class:`ErgonomicsInputError` otherwise)."""
    a = np.asarray(x)
    if a.dtype.kind not in "iub" and not (a.dtype.kind == "f" and np.all(a == np.round(a))):
        raise ErgonomicsInputError(f"{name} must be integer scores, got {x!r}.")
    a = a.astype(np.int16)
    if a.size and (a.min() < lo or a.max() > hi):
        raise ErgonomicsInputError(
            f"{name} scores must lie in {lo}..{hi}; got {int(a.min())}..{int(a.max())}."
        )
    return a


def as_score_list(ranges: Sequence[tuple[str, int, int]], values: Sequence) -> list[np.ndarray]:
    """:func:`as_scores` of each of ``values`` with its ``(name, lo, hi)`` in ``ranges``, in
    order (the first value out of its range raises)."""
    return [as_scores(name, x, lo, hi) for (name, lo, hi), x in zip(ranges, values, strict=True)]


@dataclass
class MethodResult:
    """Every step of one method, per frame.

    ``steps``: name → (N,) int array; shared steps by name (``neck``), per-side steps
    prefixed (``left.upper_arm``). ``score`` (N,) is the worse side's final score,
    ``worst_side`` (N,) 0 = left, 1 = right (a tie goes to the side with the higher score C
    (RULA) or score B (REBA), then to the left), ``action_level`` (N,).
    ``parts``: the body-part score names, for stacked plots and colouring.
    """

    method: str
    steps: dict[str, np.ndarray]
    score: np.ndarray
    worst_side: np.ndarray
    action_level: np.ndarray
    parts: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.score)

    def channels(self) -> dict[str, np.ndarray]:
        """Trajectory channel name → array (``rula.left.upper_arm``, ``rula.score`` …)."""
        out = {f"{self.method}.{k}": v for k, v in self.steps.items()}
        out[f"{self.method}.score"] = self.score
        out[f"{self.method}.worst_side"] = self.worst_side
        out[f"{self.method}.action_level"] = self.action_level
        return out


def beyond(x, limit_deg: float) -> np.ndarray:
    """|x| > ``limit_deg`` [deg], past the band-edge tolerance :data:`EPS_DEG`: a twist, a
    side bend or a deviation that the methods count."""
    return np.abs(x) > limit_deg + EPS_DEG


def wrist_twist_near_end(a: SideAngles, thr: Thresholds) -> np.ndarray:
    """(N,) bool: the forearm twist of side ``a`` at or near the end of its range, i.e.
    θ ≥ f·upper (upper > 0) or θ ≤ f·lower (lower < 0), f = ``thr.wrist_twist_end_fraction``
    and (lower, upper) = ``a.twist_range`` [deg] (RULA wrist twist 2, REBA wrist +1)."""
    lo, hi = a.twist_range
    fr = thr.wrist_twist_end_fraction
    return ((a.wrist_twist >= fr * hi - EPS_DEG) & (hi > 0)) | (
        (a.wrist_twist <= fr * lo + EPS_DEG) & (lo < 0)
    )


def worse_side_result(
    method: str,
    steps: dict[str, np.ndarray],
    finals: Sequence[np.ndarray],
    tiebreaks: Sequence[np.ndarray],
    action_level: Callable[[np.ndarray], np.ndarray],
    side_parts: Sequence[str],
    shared_parts: Sequence[str],
) -> MethodResult:
    """The :class:`MethodResult` of a two-sided method: per frame the score of the worse side
    (``finals``: left, right), the worse side (higher final score; on a tie the higher
    ``tiebreaks`` score, then the left) and the action level of the score; ``parts`` lists the
    per-side ``side_parts`` (``left.upper_arm`` …) and the ``shared_parts``."""
    keys = [f.astype(np.int32) * 100 + t for f, t in zip(finals, tiebreaks, strict=True)]
    score = np.stack(finals).max(axis=0).astype(np.int16)
    return MethodResult(
        method=method,
        steps=steps,
        score=score,
        worst_side=np.argmax(np.stack(keys), axis=0).astype(np.int16),
        action_level=action_level(score),
        parts={
            "left": [f"left.{p}" for p in side_parts],
            "right": [f"right.{p}" for p in side_parts],
            "shared": list(shared_parts),
        },
    )
