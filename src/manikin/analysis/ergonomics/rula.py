"""RULA — Rapid Upper Limb Assessment (McAtamney & Corlett 1993), every worksheet step, per
side and per frame, vectorised over frames.

Group A (per side): upper arm 1–6, lower arm 1–3, wrist 1–4, wrist twist 1–2 → Table A →
posture score A; + muscle use (0/1) + force/load (0–3) = score C ("wrist and arm score").
Group B (shared): neck 1–6, trunk 1–6, legs 1–2 → Table B → posture score B; + muscle use +
force = score D ("neck, trunk and leg score"). Grand score = Table C[min(C, 8), min(D, 7)]
(1–7). Action levels: 1–2 → 1 (acceptable), 3–4 → 2 (investigate further), 5–6 → 3
(investigate further and change soon), 7 → 4 (investigate and change immediately).

Posture bands (degrees; angle definitions in :mod:`.angles`):

* upper arm: |flexion| ≤ 20 → 1; extension > 20 or 20 < flexion ≤ 45 → 2; 45 < flexion ≤ 90
  → 3; flexion > 90 → 4; +1 shoulder raised, +1 abducted, −1 supported/leaning (≥ 1);
* lower arm: 60 ≤ elbow flexion ≤ 100 → 1, else 2; +1 working across the midline or out
  to the side;
* wrist: neutral → 1; 0–15 flexion/extension → 2; > 15 → 3; +1 bent from the midline
  (radial/ulnar deviation); wrist twist: mid-range → 1, at or near the end of range → 2;
* neck: 0–10 flexion → 1; 10–20 → 2; > 20 → 3; in extension → 4; +1 twisted, +1 side bending;
* trunk: upright, or seated and well supported → 1; 0–20 flexion → 2; 20–60 → 3; > 60 → 4
  (extension, for which the method gives no band, → 2); +1 twisted, +1 side bending;
* legs: supported and balanced (seated, or both feet bearing weight) → 1, else 2;
* muscle use: +1 if the posture is mainly static (> 1 min) or repeated ≥ 4 times a minute;
* force/load: < 2 kg intermittent → 0; 2–10 kg intermittent → 1; 2–10 kg static or repeated,
  or > 10 kg intermittent → 2; > 10 kg static or repeated, or shocks / rapid build-up → 3.
"""

from __future__ import annotations

import numpy as np

from manikin.analysis.ergonomics._common import (
    EPS_DEG,
    as_score_list,
    as_scores,
    beyond,
    worse_side_result,
    wrist_twist_near_end,
)
from manikin.analysis.ergonomics.angles import SIDES, ErgonomicAngles
from manikin.analysis.ergonomics.tables import RULA_A, RULA_B, RULA_C
from manikin.analysis.ergonomics.task import Task, Thresholds

__all__ = [
    "score_rula",
    "rula_from_parts",
    "rula_action_level",
    "rula_force_score",
    "rula_muscle_score",
    "upper_arm_score",
    "lower_arm_score",
    "wrist_score",
    "wrist_twist_score",
    "neck_score",
    "trunk_score",
    "legs_score",
]


def _bands(x: np.ndarray, edges: list[float], scores: list[int]) -> np.ndarray:
    """scores[i] for edges[i-1] < x ≤ edges[i] (edges increasing, len(scores) = len(edges)+1)."""
    idx = np.searchsorted(np.asarray(edges) + EPS_DEG, x, side="left")
    return np.asarray(scores, dtype=np.int16)[idx]


def upper_arm_score(flexion, abducted, shoulder_raised, supported) -> np.ndarray:
    """RULA (and REBA) upper-arm position score with the adjustments, ≥ 1."""
    f = np.asarray(flexion, dtype=float)
    base = np.where(f < -20 - EPS_DEG, 2, _bands(f, [20, 45, 90], [1, 2, 3, 4]))
    s = base + np.asarray(abducted, dtype=np.int16) + np.asarray(shoulder_raised, dtype=np.int16)
    s = s - np.asarray(supported, dtype=np.int16)
    return np.maximum(s, 1).astype(np.int16)


def side_upper_arm(
    flexion, abducted, shoulder_raised: bool, supported: bool, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """One side's upper arm over ``n`` frames (RULA and REBA): the position score alone and
    the score with the adjustments (``abducted`` per frame; ``shoulder_raised`` and arm
    ``supported`` for the whole task), capped at 6, the worksheets' top score."""
    position = upper_arm_score(flexion, False, False, False)
    adjusted = upper_arm_score(
        flexion, abducted, np.full(n, shoulder_raised), np.full(n, supported)
    )
    return position, np.minimum(adjusted, 6)


def lower_arm_score(elbow_flexion, across_or_out) -> np.ndarray:
    """RULA lower arm: 1 for 60–100° flexion, else 2; +1 across the midline or out to the side."""
    e = np.asarray(elbow_flexion, dtype=float)
    base = np.where((e >= 60 - EPS_DEG) & (e <= 100 + EPS_DEG), 1, 2)
    return (base + np.asarray(across_or_out, dtype=np.int16)).astype(np.int16)


def wrist_score(flexion, deviated, neutral_deg: float = 0.0) -> np.ndarray:
    """RULA wrist: neutral 1, 0–15° flexion/extension 2, > 15° 3; +1 deviated."""
    a = np.abs(np.asarray(flexion, dtype=float))
    base = _bands(a, [neutral_deg, 15], [1, 2, 3])
    return (base + np.asarray(deviated, dtype=np.int16)).astype(np.int16)


def wrist_twist_score(near_end) -> np.ndarray:
    """RULA wrist twist: 1 mainly in mid-range, 2 at or near the end of the range."""
    return (1 + np.asarray(near_end, dtype=np.int16)).astype(np.int16)


def neck_score(flexion, twisted, side_bent, extension_deg: float = 0.0) -> np.ndarray:
    """RULA neck: 0–10° flexion 1, 10–20° 2, > 20° 3, in extension 4; +1 twisted, +1 side bent."""
    f = np.asarray(flexion, dtype=float)
    base = np.where(f < -extension_deg - EPS_DEG, 4, _bands(f, [10, 20], [1, 2, 3]))
    s = base + np.asarray(twisted, dtype=np.int16) + np.asarray(side_bent, dtype=np.int16)
    return s.astype(np.int16)


def trunk_score(flexion, twisted, side_bent, supported_seated=False, upright_deg=0.0):
    """RULA trunk: upright or well supported seated 1, 0–20° 2, 20–60° 3, > 60° 4 (extension
    2); +1 twisted, +1 side bending."""
    f = np.asarray(flexion, dtype=float)
    base = _bands(f, [upright_deg, 20, 60], [1, 2, 3, 4])
    base = np.where(f < -upright_deg - EPS_DEG, 2, base)
    base = np.where(np.asarray(supported_seated, dtype=bool), 1, base)
    s = base + np.asarray(twisted, dtype=np.int16) + np.asarray(side_bent, dtype=np.int16)
    return s.astype(np.int16)


def legs_score(supported_balanced) -> np.ndarray:
    """RULA legs: 1 if the legs and feet are supported and the weight balanced, else 2."""
    return np.where(np.asarray(supported_balanced, dtype=bool), 1, 2).astype(np.int16)


def rula_muscle_score(task: Task) -> int:
    """+1 if the posture is mainly static (held > 1 min) or repeated ≥ 4 times per minute."""
    return int(task.static or task.repeated)


def rula_force_score(task: Task) -> int:
    """RULA force/load score 0–3 from the load [kg], static/repeated and shock."""
    sr = task.static or task.repeated
    if task.shock:
        return 3
    if task.load_kg < 2.0:
        return 0
    if task.load_kg <= 10.0:
        return 2 if sr else 1
    return 3 if sr else 2


def rula_action_level(grand) -> np.ndarray:
    """1 (grand 1–2), 2 (3–4), 3 (5–6), 4 (7)."""
    g = np.asarray(grand)
    return ((np.minimum(g, 7) + 1) // 2).astype(np.int16)


#: The range of each part score of the RULA worksheet: (name, lowest, highest).
RULA_SCORE_RANGES = (
    ("upper arm", 1, 6),
    ("lower arm", 1, 3),
    ("wrist", 1, 4),
    ("wrist twist", 1, 2),
    ("neck", 1, 6),
    ("trunk", 1, 6),
    ("legs", 1, 2),
    ("muscle use", 0, 1),
    ("force/load", 0, 3),
)


def rula_from_parts(
    upper_arm,
    lower_arm,
    wrist,
    wrist_twist,
    neck,
    trunk,
    legs,
    muscle_use_a=0,
    force_a=0,
    muscle_use_b=None,
    force_b=None,
) -> dict[str, np.ndarray]:
    """The table steps of one side from its part scores (arrays or ints, broadcast).

    Returns posture_a (Table A), score_c = posture_a + muscle_use_a + force_a, posture_b
    (Table B), score_d = posture_b + muscle_use_b + force_b (default: group A's), grand
    (Table C) and action_level. Scores outside the worksheet ranges raise
    :class:`~.errors.ErgonomicsInputError`.
    """
    ua, la, w, wt, nk, tr, lg, mua, fa = as_score_list(
        RULA_SCORE_RANGES,
        (upper_arm, lower_arm, wrist, wrist_twist, neck, trunk, legs, muscle_use_a, force_a),
    )
    mub = mua if muscle_use_b is None else as_scores("muscle use", muscle_use_b, 0, 1)
    fb = fa if force_b is None else as_scores("force/load", force_b, 0, 3)
    pa = RULA_A[ua - 1, la - 1, w - 1, wt - 1].astype(np.int16)
    pb = RULA_B[nk - 1, tr - 1, lg - 1].astype(np.int16)
    sc = pa + mua + fa
    sd = pb + mub + fb
    grand = RULA_C[np.minimum(sc, 8) - 1, np.minimum(sd, 7) - 1].astype(np.int16)
    return {
        "posture_a": pa,
        "score_c": sc,
        "posture_b": pb,
        "score_d": sd,
        "grand": grand,
        "action_level": rula_action_level(grand),
    }


def _feet_supported(ang: ErgonomicAngles, task: Task, thr: Thresholds) -> np.ndarray:
    if task.seated:
        return np.ones(len(ang), dtype=bool)
    lift = thr.foot_lift_m
    return (ang.left.foot_height_m <= lift) & (ang.right.foot_height_m <= lift)


def score_rula(ang: ErgonomicAngles, task: Task | None = None, thr: Thresholds | None = None):
    """Score every frame of ``ang`` with RULA, both sides; returns a :class:`MethodResult`.

    Steps (per side ``s``): ``s.upper_arm_position`` and its adjustments (0/1)
    ``s.shoulder_raised``, ``s.upper_arm_abducted``, ``s.arm_supported`` → ``s.upper_arm``;
    ``s.lower_arm_position``, ``s.across_midline``, ``s.out_to_side`` → ``s.lower_arm``;
    ``s.wrist_position``, ``s.wrist_deviated`` → ``s.wrist``; ``s.wrist_twist``;
    ``s.posture_a``, ``s.score_c``, ``s.grand``, ``s.action_level``. Shared:
    ``neck_position``, ``neck_twisted``, ``neck_side_bending`` → ``neck``;
    ``trunk_position``, ``trunk_twisted``, ``trunk_side_bending`` → ``trunk``;
    ``legs_supported`` → ``legs``; ``posture_b``, ``score_d``, ``muscle_use``, ``force``.
    """
    task = task or Task()
    thr = thr or Thresholds()
    n = len(ang)
    mu = np.full(n, rula_muscle_score(task), dtype=np.int16)
    fo = np.full(n, rula_force_score(task), dtype=np.int16)
    neck_tw = beyond(ang.neck_twist, thr.twist_deg)
    neck_sb = beyond(ang.neck_side_bend, thr.side_bend_deg)
    trunk_tw = beyond(ang.trunk_twist, thr.twist_deg)
    trunk_sb = beyond(ang.trunk_side_bend, thr.side_bend_deg)
    seated_supported = task.seated and task.trunk_supported
    nk = neck_score(ang.neck_flexion, neck_tw, neck_sb, thr.extension_deg)
    tr = trunk_score(ang.trunk_flexion, trunk_tw, trunk_sb, seated_supported, thr.upright_deg)
    feet = _feet_supported(ang, task, thr)
    lg = legs_score(feet)
    i8 = np.int16
    steps: dict[str, np.ndarray] = {
        # step 9 / 9a: neck position, adjustments, score
        "neck_position": neck_score(ang.neck_flexion, False, False, thr.extension_deg),
        "neck_twisted": neck_tw.astype(i8),
        "neck_side_bending": neck_sb.astype(i8),
        "neck": nk,
        # step 10 / 10a: trunk
        "trunk_position": trunk_score(
            ang.trunk_flexion, False, False, seated_supported, thr.upright_deg
        ),
        "trunk_twisted": trunk_tw.astype(i8),
        "trunk_side_bending": trunk_sb.astype(i8),
        "trunk": tr,
        # step 11: legs
        "legs_supported": feet.astype(i8),
        "legs": lg,
        # steps 6-7 and 13-14 (the same task facts for both groups)
        "muscle_use": mu,
        "force": fo,
    }
    grands, score_cs = [], []
    for s in SIDES:
        a = ang.side(s)
        supported, raised = task.side(s)
        abducted = a.upper_arm_abduction > thr.abduction_deg + EPS_DEG
        ua_position, ua = side_upper_arm(a.upper_arm_flexion, abducted, raised, supported, n)
        across = a.hand_lateral_m < 0
        out = a.hand_out_m > thr.out_to_side_m
        la = lower_arm_score(a.elbow_flexion, across | out)
        deviated = beyond(a.wrist_deviation, thr.wrist_deviation_deg)
        w = wrist_score(a.wrist_flexion, deviated, thr.wrist_neutral_deg)
        wt = wrist_twist_score(wrist_twist_near_end(a, thr))
        r = rula_from_parts(ua, la, w, wt, nk, tr, lg, mu, fo)
        steps.update(
            {
                # step 1 / 1a
                f"{s}.upper_arm_position": ua_position,
                f"{s}.shoulder_raised": np.full(n, raised, dtype=i8),
                f"{s}.upper_arm_abducted": abducted.astype(i8),
                f"{s}.arm_supported": np.full(n, supported, dtype=i8),
                f"{s}.upper_arm": ua,
                # step 2 / 2a
                f"{s}.lower_arm_position": lower_arm_score(a.elbow_flexion, False),
                f"{s}.across_midline": across.astype(i8),
                f"{s}.out_to_side": out.astype(i8),
                f"{s}.lower_arm": la,
                # step 3 / 3a, step 4
                f"{s}.wrist_position": wrist_score(a.wrist_flexion, False, thr.wrist_neutral_deg),
                f"{s}.wrist_deviated": deviated.astype(i8),
                f"{s}.wrist": w,
                f"{s}.wrist_twist": wt,
                # steps 5-8: Table A, + muscle use + force = score C; Table C
                **{f"{s}.{k}": r[k] for k in ("posture_a", "score_c", "grand", "action_level")},
            }
        )
        steps["posture_b"] = r["posture_b"]
        steps["score_d"] = r["score_d"]
        grands.append(r["grand"])
        score_cs.append(r["score_c"])
    # worse side: higher grand score; on a tie the higher score C (wrist and arm), then left
    return worse_side_result(
        "rula",
        steps,
        grands,
        score_cs,
        rula_action_level,
        ["upper_arm", "lower_arm", "wrist", "wrist_twist"],
        ["neck", "trunk", "legs"],
    )
