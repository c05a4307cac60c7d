"""REBA — Rapid Entire Body Assessment (Hignett & McAtamney 2000), every worksheet step, per
side and per frame, vectorised over frames.

Group A (shared): trunk 1–5, neck 1–3, legs 1–4 → Table A; + load/force (0–3) = score A.
Group B (per side): upper arm 1–6, lower arm 1–2, wrist 1–3 → Table B; + coupling (0–3) =
score B. Table C[score A, score B] (1–12) + activity (0–3) = REBA score (1–15).
Action (risk) levels: 1 → 0 negligible; 2–3 → 1 low; 4–7 → 2 medium; 8–10 → 3 high;
11–15 → 4 very high.

Posture bands (degrees; angle definitions in :mod:`.angles`):

* trunk: upright → 1; 0–20 flexion or 0–20 extension → 2; 20–60 flexion or > 20 extension →
  3; > 60 flexion → 4; +1 twisted or side bent;
* neck: 0–20 flexion → 1; > 20 flexion or in extension → 2; +1 twisted or side bent;
* legs: bilateral weight bearing, walking or sitting → 1; unilateral weight bearing or
  unstable → 2; +1 knee flexion 30–60, +2 knee flexion > 60 (not when sitting);
* upper arm: as RULA (20° extension to 20° flexion → 1 … > 90 → 4); +1 abducted or rotated,
  +1 shoulder raised, −1 supported, leaning or gravity assisted (≥ 1);
* lower arm: 60–100 flexion → 1, else 2;
* wrist: 0–15 flexion/extension → 1, > 15 → 2; +1 deviated or twisted;
* load/force: < 5 kg → 0, 5–10 kg → 1, > 10 kg → 2; +1 shock or rapid build-up;
* coupling: good 0, fair 1, poor 2, unacceptable 3;
* activity: +1 a body part static (held > 1 min), +1 repeated small-range actions (more than
  4 a minute), +1 rapid large-range changes of posture or an unstable base.
"""

from __future__ import annotations

import numpy as np

from manikin.analysis.ergonomics._common import (
    EPS_DEG,
    as_score_list,
    beyond,
    worse_side_result,
    wrist_twist_near_end,
)
from manikin.analysis.ergonomics.angles import SIDES, ErgonomicAngles
from manikin.analysis.ergonomics.rula import _bands, _feet_supported, side_upper_arm
from manikin.analysis.ergonomics.tables import REBA_A, REBA_B, REBA_C
from manikin.analysis.ergonomics.task import COUPLINGS, Task, Thresholds

__all__ = [
    "score_reba",
    "reba_from_parts",
    "reba_action_level",
    "reba_load_score",
    "reba_activity_score",
    "reba_coupling_score",
    "trunk_score",
    "neck_score",
    "legs_score",
    "lower_arm_score",
    "wrist_score",
]


def trunk_score(flexion, twisted_or_side, upright_deg: float = 0.0) -> np.ndarray:
    f = np.asarray(flexion, dtype=float)
    flex = _bands(f, [upright_deg, 20, 60], [1, 2, 3, 4])
    ext = _bands(-f, [upright_deg, 20], [1, 2, 3])
    base = np.where(f < 0, ext, flex)
    return (base + np.asarray(twisted_or_side, dtype=np.int16)).astype(np.int16)


def neck_score(flexion, twisted_or_side, extension_deg: float = 0.0) -> np.ndarray:
    f = np.asarray(flexion, dtype=float)
    base = np.where((f < -extension_deg - EPS_DEG) | (f > 20 + EPS_DEG), 2, 1)
    return (base + np.asarray(twisted_or_side, dtype=np.int16)).astype(np.int16)


def legs_score(bilateral, knee_flexion, seated: bool = False) -> np.ndarray:
    k = np.asarray(knee_flexion, dtype=float)
    base = np.where(np.asarray(bilateral, dtype=bool) | seated, 1, 2)
    adj = np.where(k > 60 + EPS_DEG, 2, np.where(k >= 30 - EPS_DEG, 1, 0))
    if seated:
        adj = np.zeros_like(adj)
    return (base + adj).astype(np.int16)


def lower_arm_score(elbow_flexion) -> np.ndarray:
    e = np.asarray(elbow_flexion, dtype=float)
    return np.where((e >= 60 - EPS_DEG) & (e <= 100 + EPS_DEG), 1, 2).astype(np.int16)


def wrist_score(flexion, deviated_or_twisted) -> np.ndarray:
    a = np.abs(np.asarray(flexion, dtype=float))
    base = np.where(a > 15 + EPS_DEG, 2, 1)
    return (base + np.asarray(deviated_or_twisted, dtype=np.int16)).astype(np.int16)


def reba_load_score(task: Task) -> int:
    """< 5 kg 0, 5–10 kg 1, > 10 kg 2; +1 shock or rapid build-up of force."""
    base = 0 if task.load_kg < 5.0 else (1 if task.load_kg <= 10.0 else 2)
    return base + int(task.shock)


def reba_coupling_score(task: Task) -> int:
    return COUPLINGS[task.coupling]


def reba_activity_score(task: Task) -> int:
    """+1 static (> 1 min), +1 repeated (> 4 per minute), +1 rapid large changes / unstable."""
    return int(task.static) + int(task.repetitions_per_min > 4.0) + int(task.rapid_changes)


def reba_action_level(score) -> np.ndarray:
    """0 (1), 1 (2–3), 2 (4–7), 3 (8–10), 4 (11–15)."""
    s = np.asarray(score)
    return np.searchsorted(np.array([1, 3, 7, 10]), s, side="left").astype(np.int16)


#: The range of each part score of the REBA worksheet: (name, lowest, highest).
REBA_SCORE_RANGES = (
    ("trunk", 1, 5),
    ("neck", 1, 3),
    ("legs", 1, 4),
    ("upper arm", 1, 6),
    ("lower arm", 1, 2),
    ("wrist", 1, 3),
    ("load/force", 0, 3),
    ("coupling", 0, 3),
    ("activity", 0, 3),
)


def reba_from_parts(
    trunk, neck, legs, upper_arm, lower_arm, wrist, load=0, coupling=0, activity=0
) -> dict[str, np.ndarray]:
    """The table steps of one side from its part scores (arrays or ints, broadcast).

    Returns table_a, score_a = table_a + load, table_b, score_b = table_b + coupling,
    table_c, reba = table_c + activity, action_level.
    """
    t, n, lg, ua, la, w, ld, cp, ac = as_score_list(
        REBA_SCORE_RANGES,
        (trunk, neck, legs, upper_arm, lower_arm, wrist, load, coupling, activity),
    )
    ta = REBA_A[t - 1, n - 1, lg - 1].astype(np.int16)
    tb = REBA_B[ua - 1, la - 1, w - 1].astype(np.int16)
    sa = ta + ld
    sb = tb + cp
    tc = REBA_C[sa - 1, sb - 1].astype(np.int16)
    score = tc + ac
    return {
        "table_a": ta,
        "score_a": sa,
        "table_b": tb,
        "score_b": sb,
        "table_c": tc,
        "reba": score,
        "action_level": reba_action_level(score),
    }


def score_reba(ang: ErgonomicAngles, task: Task | None = None, thr: Thresholds | None = None):
    """Score every frame with REBA, both sides; returns a :class:`~._common.MethodResult`.

    Steps: shared ``neck_position``, ``neck_twisted_or_side_bent`` → ``neck``;
    ``trunk_position``, ``trunk_twisted_or_side_bent`` → ``trunk``; ``legs_position``,
    ``knee_flexion_deg`` → ``legs``; ``table_a``, ``score_a``, ``load``, ``coupling``,
    ``activity``. Per side: ``s.upper_arm_position``, ``s.upper_arm_abducted_or_rotated``,
    ``s.shoulder_raised``, ``s.arm_supported`` → ``s.upper_arm``; ``s.lower_arm``;
    ``s.wrist_position``, ``s.wrist_deviated_or_twisted`` → ``s.wrist``; ``s.table_b``,
    ``s.score_b``, ``s.table_c``, ``s.reba``, ``s.action_level``.
    The knee adjustment uses the more flexed knee of the weight-bearing legs (of both when
    neither bears weight).
    """
    task = task or Task()
    thr = thr or Thresholds()
    n = len(ang)
    trunk_adj = beyond(ang.trunk_twist, thr.twist_deg) | beyond(
        ang.trunk_side_bend, thr.side_bend_deg
    )
    neck_adj = beyond(ang.neck_twist, thr.twist_deg) | beyond(ang.neck_side_bend, thr.side_bend_deg)
    tr = trunk_score(ang.trunk_flexion, trunk_adj, thr.upright_deg)
    nk = neck_score(ang.neck_flexion, neck_adj, thr.extension_deg)
    bl = ang.left.foot_height_m <= thr.foot_lift_m
    br = ang.right.foot_height_m <= thr.foot_lift_m
    kl, kr = ang.left.knee_flexion, ang.right.knee_flexion
    knee = np.where(
        bl & br, np.maximum(kl, kr), np.where(bl, kl, np.where(br, kr, np.maximum(kl, kr)))
    )
    bilateral = _feet_supported(ang, task, thr)
    lg = legs_score(bilateral, knee, task.seated)
    ld = np.full(n, reba_load_score(task), dtype=np.int16)
    cp = np.full(n, reba_coupling_score(task), dtype=np.int16)
    ac = np.full(n, reba_activity_score(task), dtype=np.int16)
    i8 = np.int16
    steps: dict[str, np.ndarray] = {
        # steps 1 / 1a, 2 / 2a, 3 (+ knee adjustment)
        "neck_position": neck_score(ang.neck_flexion, False, thr.extension_deg),
        "neck_twisted_or_side_bent": neck_adj.astype(i8),
        "neck": nk,
        "trunk_position": trunk_score(ang.trunk_flexion, False, thr.upright_deg),
        "trunk_twisted_or_side_bent": trunk_adj.astype(i8),
        "trunk": tr,
        "legs_position": legs_score(bilateral, np.zeros(n), task.seated),
        "knee_flexion_deg": np.round(knee).astype(i8),
        "legs": lg,
        # steps 5, 11, 13: load/force, coupling, activity
        "load": ld,
        "coupling": cp,
        "activity": ac,
    }
    finals, score_bs = [], []
    for s in SIDES:
        a = ang.side(s)
        supported, raised = task.side(s)
        abd_rot = (a.upper_arm_abduction > thr.abduction_deg + EPS_DEG) | beyond(
            a.upper_arm_rotation, thr.arm_rotation_deg
        )
        ua_position, ua = side_upper_arm(a.upper_arm_flexion, abd_rot, raised, supported, n)
        la = lower_arm_score(a.elbow_flexion)
        twisted = wrist_twist_near_end(a, thr)
        dev_tw = beyond(a.wrist_deviation, thr.wrist_deviation_deg) | twisted
        w = wrist_score(a.wrist_flexion, dev_tw)
        r = reba_from_parts(tr, nk, lg, ua, la, w, ld, cp, ac)
        steps.update(
            {
                # step 7 / 7a
                f"{s}.upper_arm_position": ua_position,
                f"{s}.upper_arm_abducted_or_rotated": abd_rot.astype(i8),
                f"{s}.shoulder_raised": np.full(n, raised, dtype=i8),
                f"{s}.arm_supported": np.full(n, supported, dtype=i8),
                f"{s}.upper_arm": ua,
                # step 8
                f"{s}.lower_arm": la,
                # step 9 / 9a
                f"{s}.wrist_position": wrist_score(a.wrist_flexion, False),
                f"{s}.wrist_deviated_or_twisted": dev_tw.astype(i8),
                f"{s}.wrist": w,
                # steps 10-12, Table C, + activity
                **{
                    f"{s}.{k}": r[k]
                    for k in ("table_b", "score_b", "table_c", "reba", "action_level")
                },
            }
        )
        steps["table_a"] = r["table_a"]
        steps["score_a"] = r["score_a"]
        finals.append(r["reba"])
        score_bs.append(r["score_b"])
    # worse side: higher REBA score; on a tie the higher score B (arm and wrist), then left
    return worse_side_result(
        "reba",
        steps,
        finals,
        score_bs,
        reba_action_level,
        ["upper_arm", "lower_arm", "wrist"],
        ["trunk", "neck", "legs"],
    )
