"""BVH joint channels drive the manikin: a skeleton map, FK positions as Position-like ports.

Choice: the recording's joint *positions* (forward kinematics of the BVH, in metres, z up)
become targets of Position-like springs (the marker-cluster ports of :mod:`.tracking`) on the
manikin's joint centres, rather than its joint *angles* becoming Posture targets.  A BVH joint
is a 3-DOF ball with its own rest pose (CMU: a T-pose) and its own local axes, while the
manikin has anatomical chains (1-DOF knee and elbow, 2-DOF wrist and ankle, a pronation joint)
with other axes and offsets; mapping Euler angles onto them needs a per-joint alignment and a
lossy projection that depends on the rotation order.  Joint centres are frame-free: the
passive step itself projects them onto the manikin's joints (least squares weighted by B_c),
with the joint limits and contacts, exactly as for markers.  The joint angles are then
*compared* with the recording's, as inter-segment angles (the angle at a joint between its two
bones, the same number in both skeletons whatever their axes), with and without the frames
where the manikin's own limits stop it.

Scaling: the BVH rest bone lengths × ``unit_scale`` give the stature (least squares on the
long bones, de Leva proportions, as :func:`~.calibration.calibrate`) and then each segment's
length (the same joint-placement scaling).  The recording is shifted vertically so that the
lower ankle of frame 0 is at the manikin's ankle height (the floor is z = 0).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.inputs.mocap.bvh import bvh_fk
from manikin.inputs.mocap.calibration import (
    REFERENCE_STATURE_M,
    Calibration,
    _frame_distance,
    _scale_joint,
)
from manikin.inputs.mocap.errors import SkeletonMapError
from manikin.inputs.mocap.markerset import MarkerSet, Segment, data_dir
from manikin.inputs.mocap.recording import Recording
from manikin.model.anthropometry import ManikinParameters, reference_bmi
from manikin.model.humanoid import build_manikin
from manikin.sim.trajectory import Trajectory

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SkeletonMap", "load_skeleton_map", "retarget", "RetargetResult", "AXES_TO_Z_UP"]

#: BVH y-up (z forward, x left) → manikin z-up (x forward, y left): (x, y, z) → (z, x, y).
AXES_TO_Z_UP = {"y": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "z": np.eye(3)}


@dataclass
class SkeletonMap:
    name: str
    source: str
    unit_scale: float
    up: str
    points: list[dict[str, Any]]
    lengths: list[dict[str, Any]]
    angles: list[dict[str, Any]]


def load_skeleton_map(name_or_path: str | os.PathLike) -> SkeletonMap:
    """A bundled skeleton map by name (``"cmu"``) or a TOML file by path."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = data_dir() / f"{name_or_path}.toml"
    if not p.is_file():
        raise SkeletonMapError(
            f"skeleton map {str(name_or_path)!r} is neither bundled (cmu) nor a file."
        )
    try:
        d = tomllib.loads(p.read_text("utf-8"))
        head = d["skeleton_map"]
        sm = SkeletonMap(
            name=str(head["name"]),
            source=str(p),
            unit_scale=float(head["unit_scale"]),
            up=str(head.get("up", "y")),
            points=list(d["point"]),
            lengths=list(d.get("length", [])),
            angles=list(d.get("angle", [])),
        )
    except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as exc:
        raise SkeletonMapError(
            f"skeleton map {str(p)!r} is malformed ({type(exc).__name__}: {exc}); it needs "
            "[skeleton_map] name, unit_scale, up and [[point]] bvh, body, frame|direction."
        ) from exc
    if sm.up not in AXES_TO_Z_UP or not sm.unit_scale > 0:
        raise SkeletonMapError(f"{str(p)!r}: up must be 'y' or 'z' and unit_scale > 0.")
    for pt in sm.points:
        if "bvh" not in pt or "body" not in pt or ("frame" not in pt) == ("direction" not in pt):
            raise SkeletonMapError(
                f"{str(p)!r}: every [[point]] needs bvh, body and one of frame / direction; "
                f"got {pt}."
            )
    return sm


@dataclass
class RetargetResult:
    trajectory: Trajectory
    model: Any
    scene: Any
    joint_positions: np.ndarray  # (N, n_points, 3) recorded targets [m]
    calibration: Calibration
    skeleton_map: SkeletonMap

    def summary(self) -> dict[str, Any]:
        return {
            "skeleton_map": self.skeleton_map.name,
            "unit_scale_m": self.skeleton_map.unit_scale,
            **self.calibration.summary(),
        }


def _angle(a: np.ndarray, v: np.ndarray, b: np.ndarray) -> np.ndarray:
    u, w = a - v, b - v
    c = np.sum(u * w, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(w, axis=-1))
    return np.arccos(np.clip(c, -1.0, 1.0))


def retarget(
    recording: Recording,
    *,
    skeleton_map: str | os.PathLike | SkeletonMap = "cmu",
    scene: Any = None,
    sex: str = "male",
    options: Any = None,
    progress: bool = False,
) -> RetargetResult:
    """Drive the manikin with a BVH recording (module docstring)."""
    from manikin.inputs.mocap.tracking import TrackingOptions, track, tracking_scene

    if recording.kind != "joints" or recording.skeleton is None:
        raise SkeletonMapError(f"{recording.source}: retarget() needs a BVH (joint channels).")
    sm = skeleton_map if isinstance(skeleton_map, SkeletonMap) else load_skeleton_map(skeleton_map)
    sk = recording.skeleton
    need = {pt["bvh"] for pt in sm.points} | {ln["bvh"] for ln in sm.lengths}
    need |= {n for a in sm.angles for n in a["points"]}
    missing = sorted(need - set(sk.names))
    if missing:
        raise SkeletonMapError(
            f"{recording.source}: the skeleton map {sm.name!r} ({sm.source}) names joints "
            f"{missing} that the BVH does not have (it has {sk.names}); use a map for this "
            "skeleton."
        )
    C = AXES_TO_Z_UP[sm.up]
    s = sm.unit_scale
    _, P = bvh_fk(sk, recording.motion)
    P = np.einsum("ij,nkj->nki", C, P) * s  # (N, J, 3) metres, z up
    rest = {n: float(np.linalg.norm(sk.offsets[sk.index(n)])) * s for n in sk.names}
    # -- stature and model ---------------------------------------------------------------------
    H0 = REFERENCE_STATURE_M
    ref = build_manikin(
        ManikinParameters(H0, round(reference_bmi(sex) * H0**2, 2), sex), base="free"
    )
    st = [ln for ln in sm.lengths if ln.get("stature")]
    a = np.array([rest[ln["bvh"]] for ln in st])
    b = np.array([_frame_distance(ref, *ln["model"]) for ln in st])
    stature = float(H0 * (a @ b) / (b @ b)) if st else H0
    mass = round(reference_bmi(sex) * stature**2, 2)
    model = build_manikin(ManikinParameters(stature, mass, sex), base="free", name="manikin_bvh")
    generated, final = {}, {}
    for ln in sm.lengths:
        cur = _frame_distance(model, *ln["model"])
        generated[ln["name"]] = cur
        for j in ln["scale"]:
            _scale_joint(model, j, rest[ln["bvh"]] / cur, "xyz", ln["model"][0])
        final[ln["name"]] = _frame_distance(model, *ln["model"])
    # -- points on bodies ---------------------------------------------------------------------
    pm = model.model
    data = model.create_data()
    pin.framesForwardKinematics(pm, data, model.neutral())
    offsets: dict[str, tuple[str, int, np.ndarray]] = {}
    by_body: dict[str, list[str]] = {}
    for pt in sm.points:
        fb = model.frame_id(pt["body"])
        fr = pm.frames[fb]
        if "frame" in pt:
            local = data.oMf[model.frame_id(pt["frame"])].translation - data.oMf[fb].translation
        else:
            d = np.asarray(pt["direction"], dtype=float)
            if rest[pt["bvh"]] < 1e-6:
                raise SkeletonMapError(
                    f"{sm.source}: point {pt['bvh']!r} has a zero rest offset in "
                    f"{recording.source}, so a direction cannot place it; map it to a frame or "
                    "use a joint further down the chain."
                )
            local = d / np.linalg.norm(d) * rest[pt["bvh"]]
        offsets[pt["bvh"]] = (pt["body"], int(fr.parentJoint), fr.placement.act(local))
        by_body.setdefault(pt["body"], []).append(pt["bvh"])
    names = [pt["bvh"] for pt in sm.points]
    idx = [sk.index(n) for n in names]
    tracks = P[:, idx, :].copy()
    ankle = -float(pm.frames[model.frame_id("left_foot")].placement.translation[2])
    feet = [n for n in ("LeftFoot", "RightFoot") if n in names]
    dz = ankle - min(tracks[0, names.index(f), 2] for f in feet) if feet else 0.0
    tracks[..., 2] += dz
    P[..., 2] += dz
    virt = Recording(
        source=recording.source,
        kind="markers",
        rate=recording.rate,
        n_frames=recording.n_frames,
        first_time=recording.first_time,
        markers={n: tracks[:, i] for i, n in enumerate(names)},
        units="m",
        subject="bvh",
        metadata={**recording.metadata, "virtual_markers": "BVH joint centres"},
    )
    segs = [
        Segment(
            name=b_,
            body=b_,
            origin=[m[0]],
            primary=("z", [m[0]], [m[0]]),
            secondary=("x", [m[0]], [m[0]]),
            markers=m,
        )
        for b_, m in by_body.items()
    ]
    ms = MarkerSet(name=f"bvh:{sm.name}", source=sm.source, points=[], segments=segs, lengths=[])
    # base: pelvis frame from the hips and the upper spine at frame 0
    hl, hr = tracks[0, names.index("LeftUpLeg")], tracks[0, names.index("RightUpLeg")]
    up = tracks[0, names.index("Spine1")] - 0.5 * (hl + hr)
    y = (hl - hr) / np.linalg.norm(hl - hr)
    z = up - (up @ y) * y
    z /= np.linalg.norm(z)
    R = np.column_stack([np.cross(y, z), y, z])
    base = pin.SE3(R, 0.5 * (hl + hr)) * data.oMf[model.frame_id("pelvis")].inverse()
    cal = Calibration(
        model=model,
        markerset=ms,
        stature_m=stature,
        mass_kg=mass,
        sex=sex,
        lengths_measured={ln["name"]: rest[ln["bvh"]] for ln in sm.lengths},
        lengths_generated=generated,
        lengths_final=final,
        placements={},
        offsets=offsets,
        static_points={},
        base_placement=base,
        static_source="BVH rest offsets",
        notes=[
            f"stature {stature:.4f} m by least squares on the BVH rest bone lengths × {s} m/unit",
            f"vertical shift {dz:+.4f} m: frame-0 ankle at the manikin's",
        ],
    )
    # B_a = 0.1: some manikin joints (forearm pronation, head rotation) are barely seen by the
    # joint centres; the plant's damping keeps them well posed (0.01 lets them spin)
    opt = options or TrackingOptions(B_a=0.1, max_step_s=0.0025)  # h ≤ 2.5 ms: see docs §7
    opt.progress = progress
    traj = track(virt, cal, scene=scene, options=opt)
    # -- inter-segment angles: recording vs manikin --------------------------------------------
    Q = traj.q
    Pm = np.zeros((len(Q), len(names), 3))
    d2 = model.create_data()
    for k, q in enumerate(Q):
        pin.forwardKinematics(pm, d2, q)
        for i, n in enumerate(names):
            _b, jid, o = offsets[n]
            Pm[k, i] = d2.oMi[jid].act(o)
    allpos = {n: P[:, sk.index(n)] for n in sk.names}
    err = np.zeros((len(Q), len(sm.angles)))
    outside = np.zeros((len(Q), len(sm.angles)), dtype=bool)
    rec_ang = np.zeros_like(err)
    for j, an in enumerate(sm.angles):
        pa, pv, pb = an["points"]
        th_rec = _angle(allpos[pa], allpos[pv], allpos[pb])
        gi = [names.index(x) if x in names else None for x in (pa, pv, pb)]
        if None in gi:
            raise SkeletonMapError(
                f"{sm.source}: angle {an['name']!r} uses joints {an['points']} that are not all "
                "tracked [[point]]s; add them or drop the angle."
            )
        th_man = _angle(Pm[:, gi[0]], Pm[:, gi[1]], Pm[:, gi[2]])
        err[:, j] = np.abs(th_man - th_rec)
        rec_ang[:, j] = th_rec
        lims = tuple(f"joint_limit:{jn}:" for jn in an.get("joints", []))
        for k in range(len(Q)):
            outside[k, j] = any(
                str(nm).startswith(lims) and lam > 1e-9
                for nm, lam in zip(traj.lam_names[k], traj.lam[k], strict=True)
            )
    traj.add_channel("joint_angle_error", err)
    traj.add_channel("recorded_joint_angle", rec_ang)
    traj.add_channel("angle_outside_range", outside)
    within = {}
    for j, an in enumerate(sm.angles):
        e = err[~outside[:, j], j]
        within[an["name"]] = {
            "median": float(np.degrees(np.median(e))) if e.size else None,
            "p95": float(np.degrees(np.percentile(e, 95))) if e.size else None,
            "frames_at_limit": int(outside[:, j].sum()),
        }
    traj.metadata["mocap"]["kind"] = "joints"
    traj.metadata["mocap"]["retargeted_joints"] = [an["name"] for an in sm.angles]
    traj.metadata["mocap"]["joint_angle_error_within_range_deg"] = within
    return RetargetResult(
        trajectory=traj,
        model=model,
        scene=tracking_scene(scene, opt.floor),
        joint_positions=tracks,
        calibration=cal,
        skeleton_map=sm,
    )
