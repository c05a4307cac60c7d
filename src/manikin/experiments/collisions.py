"""Double collision and self collision (paper §IV.D, Fig. 18): no pair penetrates.

manikin_m50 stands in free space (no scene obstacle); both feet are held on their placements and
a weak posture spring regularises the redundant joints.  Joint limits and every self-collision
pair of the model (coal distances) are the constraint stage's rows.

* **double collision** — position ports on both palms, palms turned to face each other; the
  targets come together in front of the chest and then *swap through each other*: the left
  palm's target ends ``SWAP`` to the right of the right palm's and vice versa.  The arms meet
  (the forearm capsules, thicker than the hands', touch first) and push on each other; the
  contact forces hold them apart.
* **self collision** — a position port on the right palm whose target moves in front of the
  belly and then to ``INSIDE``, deep in the torso, palm turned to the belly; the arm stops on
  the abdomen (with the capsule geometry it is the forearm that touches it first).

Per case the JSON holds the bounds (``max_penetration_m`` over any pair,
``max_joint_limit_violation_rad``, ``max_complementarity``), the minimum distance of the
*driven* pairs (hand, forearm or upper arm against the other arm's, resp. the right arm's
against the trunk: pelvis, abdomen, thorax),
``mean_contact_force_n`` (the sum of the driven pairs' λ while the targets are held) and the
energy balance residual.

Usage::

    .venv/bin/python analyses/collisions.py --json
    .venv/bin/python analyses/collisions.py --out out/collisions --json
    .venv/bin/manikin view out/collisions/double_collision.npz --html double.html
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from manikin.constraints.stage import ConstraintStage, Contacts
from manikin.experiments.common import (
    MinJerkPath,
    OrientationPath,
    check_outputs,
    constraint_metrics,
    experiment_cli,
    frame_placement,
    joint_gains,
    pair_force,
    phase_force_stats,
    pyplot,
    simulate_recorded,
    standing_ports,
)
from manikin.model.loading import Model, load_model
from manikin.ports.frame_ports import Orientation, Port, Position
from manikin.scene.collision import CollisionChecker

CASES = ("double_collision", "self_collision")
T_MEET = 0.8  # s, targets in front of the body
T_PUSH = 1.6  # s, targets at their final points (then held)
T_SETTLE = 0.3  # s, the "pushing" phase is t ≥ T_PUSH + T_SETTLE
MEET_POINT = np.array([0.32, 0.0, 1.15])  # m, where the two palms' targets cross
SWAP = 0.10  # m, each palm's final target lies this far past the other hand's side
INSIDE = np.array([0.0, -0.02, 1.10])  # m, self-collision target: inside the abdomen
HAND_K, HAND_BC = 300.0, 60.0  # N/m, N·s/m
PALM_K, PALM_BC = 10.0, 2.0  # N·m/rad, N·m·s/rad
SPINE_K = 40.0  # N·m/rad, posture stiffness of the lumbar and thoracic joints
ACTIVATION = 0.03  # m
#: palms facing each other, fingers forward (palm frame: x to the fingers, z out of the palm)
R_RIGHT_FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
R_LEFT_FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: right palm facing the belly (−x), fingers to the left (+y)
R_PALM_TO_BODY = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

#: driven pairs of each case (regular expressions on "geomA|geomB")
DRIVEN = {
    "double_collision": (
        r"^(left_(hand|forearm|upper_arm)\w*\|right_(hand|forearm|upper_arm)\w*"
        r"|right_(hand|forearm|upper_arm)\w*\|left_(hand|forearm|upper_arm)\w*)$"
    ),
    "self_collision": (
        r"^((abdomen|thorax|pelvis)\w*\|right_(hand|forearm|upper_arm)\w*"
        r"|right_(hand|forearm|upper_arm)\w*\|(abdomen|thorax|pelvis)\w*)$"
    ),
}


def _palm_ports(model: Model, q0: np.ndarray, side: str, points, R_final) -> list[Port]:
    frame = f"{side}_palm"
    X0 = frame_placement(model, q0, frame)
    path = MinJerkPath([X0.translation, *points], [0.0, T_MEET, T_PUSH][: len(points) + 1])
    ports: list[Port] = [
        Position(
            model, frame, path, velocity=path.velocity, K=HAND_K, B_c=HAND_BC, name=f"{side}_hand"
        )
    ]
    if R_final is not None:
        rot = OrientationPath(X0.rotation, R_final, 0.0, T_MEET)
        ports.append(
            Orientation(
                model,
                frame,
                rot,
                velocity=rot.velocity,
                K=PALM_K,
                B_c=PALM_BC,
                name=f"{side}_palm",
            )
        )
    return ports


def setup(case: str, model: Model | None = None, seed: int = 0):
    """(model, ports, constraint stage, q0, info) of one case; ``seed`` ≠ 0 moves each final
    target by up to ±5 mm per axis (np.random.default_rng(seed))."""
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; choose one of {CASES}.")
    model = load_model("manikin_m50") if model is None else model
    q0 = model.neutral().copy()
    rng = np.random.default_rng(seed)

    def jitter() -> np.ndarray:
        return rng.uniform(-0.005, 0.005, size=3) if seed else np.zeros(3)

    if case == "double_collision":
        off = np.array([0.0, SWAP, 0.0])
        left = _palm_ports(
            model, q0, "left", [MEET_POINT + 1.5 * off, MEET_POINT - off + jitter()], R_LEFT_FACING
        )
        right = _palm_ports(
            model,
            q0,
            "right",
            [MEET_POINT - 1.5 * off, MEET_POINT + off + jitter()],
            R_RIGHT_FACING,
        )
        hands = left + right
        info = {
            "final_targets_m": {
                "left": (MEET_POINT - off).tolist(),
                "right": (MEET_POINT + off).tolist(),
            },
        }
    else:
        front = INSIDE + np.array([0.30, 0.0, 0.0])
        hands = _palm_ports(model, q0, "right", [front, INSIDE + jitter()], R_PALM_TO_BODY)
        info = {"final_targets_m": {"right": INSIDE.tolist()}}
    # a stiffer spine and neck than for leaning: the trunk holds still while the arms collide
    k = joint_gains(model, 2.0, lumbar=SPINE_K, thoracic=SPINE_K, head=SPINE_K / 4)
    ports = [*hands, *standing_ports(model, q0, posture_k=k, posture_bc=0.25 * k)]
    contacts = Contacts.from_scene(model, None, self_collision=True, activation_distance=ACTIVATION)
    stage = ConstraintStage(model, contacts=contacts)
    info["driven"] = DRIVEN[case]
    return model, ports, stage, q0, info


def driven_distances(model: Model, q_rows: np.ndarray, pattern: str) -> tuple[np.ndarray, list]:
    """Signed distances [m] of the driven pairs (names matching ``pattern``) per sample:
    (N+1, n_pairs) and the pair names (coal, every pair computed at every sample)."""
    full = CollisionChecker(model, None, self_collision=True)
    rx = re.compile(pattern)
    names = [n for n in full.pair_names if rx.match(n)]
    pats = [tuple(n.split("|")) for n in names]
    checker = CollisionChecker(model, None, self_collision=True, pairs=pats)
    D = np.array([checker.distances(q, all_pairs=True).distance for q in q_rows])
    return D, checker.pair_names


def run_case(
    case: str,
    *,
    dt: float = 1e-3,
    duration: float = 2.5,
    seed: int = 0,
    progress: bool = False,
    record_qp: int = 0,
    record_every: int = 1,
) -> dict[str, Any]:
    """Simulate one case; {"json", "traj", "series", "records"}.  ``seed`` ≠ 0 perturbs the
    final targets by up to ±5 mm (np.random.default_rng(seed))."""
    model, ports, stage, q0, info = setup(case, seed=seed)
    traj, wall, records = simulate_recorded(
        model,
        ports,
        stage,
        q0,
        dt=dt,
        duration=duration,
        progress=progress,
        record_qp=record_qp,
        record_every=record_every,
    )
    m = constraint_metrics(model, traj)
    rx = re.compile(info["driven"])
    force = pair_force(traj, lambda s: s.startswith("contact:") and bool(rx.match(s[8:])))
    D, pair_names = driven_distances(model, traj.q, info["driven"])
    dmin = D.min(axis=1)
    push = traj.t >= T_PUSH + T_SETTLE
    out = {
        "case": case,
        **m,
        "min_driven_pair_distance_m": float(dmin.min()),
        "driven_pair_closest": pair_names[int(np.argmin(D.min(axis=0)))],
        "driven_pairs": len(pair_names),
        "pushing_phase_s": [round(T_PUSH + T_SETTLE, 9), duration],
        **phase_force_stats(force, push, "pushing"),
        "final_hand_target_error_m": {
            p.name: float(np.linalg.norm(traj.e[p.name][-1]))
            for p in ports
            if isinstance(p, Position)
        },
        "wall_time_s": wall,
    }
    series = {"t": traj.t, "driven_min_distance": dmin, "force": force}
    return {"json": out, "traj": traj, "series": series, "records": records}


def run(*, dt: float = 1e-3, duration: float = 2.5, seed: int = 0, progress: bool = False):
    """Both cases: {"json": {...}, "runs": {case: run_case(...)}}."""
    runs = {c: run_case(c, dt=dt, duration=duration, seed=seed, progress=progress) for c in CASES}
    doc = {
        "figure": "Fig. 18 (paper §IV.D): double collision and self collision",
        "model": "manikin_m50",
        "dt": dt,
        "duration": duration,
        "seed": seed,
        **{c: r["json"] for c, r in runs.items()},
    }
    return {"json": doc, "runs": runs}


def plot(runs: dict[str, Any], path: Path) -> None:
    """Fig. 18: driven-pair minimum distance (and contact force) over time, both cases."""
    plt = pyplot()
    fig, axes = plt.subplots(
        2, 2, figsize=(10, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]}
    )
    titles = {
        "double_collision": "(a) double collision: left arm vs right arm",
        "self_collision": "(b) self collision: right arm vs trunk",
    }
    for j, case in enumerate(CASES):
        s = runs[case]["series"]
        ax, ax2 = axes[0, j], axes[1, j]
        ax.plot(
            s["t"],
            1e3 * s["driven_min_distance"],
            color="tab:green",
            lw=2,
            label="min distance of the driven pairs",
        )
        ax.axhline(0.0, color="tab:orange", lw=2, label="contact (0)")
        ax.axhline(-1.0, color="tab:red", lw=1, ls=":", label="−1 mm tolerance")
        ax.axvline(T_PUSH, color="0.5", lw=1, ls="--", label="targets at their final points")
        ax.set_title(titles[case], fontsize=10)
        ax.set_ylabel("distance [mm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        ax2.plot(s["t"], s["force"], color="tab:blue", lw=1.5)
        ax2.set_ylabel("Σλ driven\npairs [N]")
        ax2.set_xlabel("time [s]")
        ax2.grid(alpha=0.3)
    fig.suptitle("Fig. 18 — double and self collision: no penetration", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def result(*, dt: float = 1e-3, duration: float = 2.5, seed: int = 0) -> dict[str, Any]:
    """The JSON document of :func:`run` for both cases (what ``analyses/collisions.py --json``
    prints).  dt, duration in s."""
    return run(dt=dt, duration=duration, seed=seed)["json"]


def main(argv: list[str] | None = None) -> int:
    return experiment_cli(
        argv,
        __doc__.split("\n\n")[0],
        _main,
        out_help="directory for collisions.png/.json and <case>.npz",
        duration=2.5,
        duration_help="simulated time per case [s]",
        seed_help="0: nominal targets; else ±5 mm",
    )


def _main(a: argparse.Namespace) -> int:
    targets: list[Path] = []
    if a.out is not None:
        targets = [a.out / "collisions.png", a.out / "collisions.json"]
        targets += [a.out / f"{c}.npz" for c in CASES]
        check_outputs(targets, a.overwrite)
    res = run(dt=a.dt, duration=a.duration, seed=a.seed, progress=not a.no_progress)
    doc = json.dumps(res["json"], indent=2)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        plot(res["runs"], targets[0])
        targets[1].write_text(doc + "\n")
        for c in CASES:
            res["runs"][c]["traj"].save(a.out / f"{c}.npz", overwrite=a.overwrite)
        print(f"wrote {', '.join(map(str, targets))}", file=sys.stderr)
    if a.json or a.out is None:
        print(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
