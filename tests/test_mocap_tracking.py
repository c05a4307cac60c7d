"""Calibration and tracking on a synthetic recording made by the manikin itself.

Plug-in Gait markers are attached to a generated manikin (stature 1.80 m) at offsets chosen to
be consistent with the marker set's own rules (Harrington hip, Rab shoulder, medial offsets),
the manikin is moved through a known motion and the markers are written as a Recording.  The
pipeline must then recover the stature (≤ 1 %), the marker offsets, and track the motion to
≤ 1 mm; gaps, impossible motions and bad inputs are made from it by code.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from manikin.inputs.mocap import (
    EmptyMarkerError,
    MarkerSetError,
    MissingMarkerError,
    Recording,
    StaticTrialError,
)
from manikin.inputs.mocap.calibration import calibrate
from manikin.inputs.mocap.markerset import load_markerset
from manikin.inputs.mocap.run import summarize
from manikin.inputs.mocap.tracking import TrackingOptions, mocap_energy_balance, track
from manikin.model.anthropometry import ManikinParameters
from manikin.model.humanoid import build_manikin

H_TRUE = 1.80
RATE = 100.0


def _pos(model, data, name):
    return data.oMf[model.frame_id(name)].translation.copy()


def pig_offsets(model) -> dict[str, tuple[str, np.ndarray]]:
    """Marker → (body frame, offset in that frame) on ``model`` at its neutral pose, placed so
    that the marker set's rules give back the model's joint centres exactly."""
    data = model.create_data()
    pin.framesForwardKinematics(model.model, data, model.neutral())
    P = {
        n: _pos(model, data, n)
        for n in [
            "pelvis",
            "thorax",
            "head",
            "left_thigh",
            "left_shank",
            "left_foot_segment",
            "left_upper_arm",
            "left_forearm",
            "left_hand",
        ]
    }
    L_th = P["left_thigh"][2] - P["left_shank"][2]
    L_sh = P["left_shank"][2] - P["left_foot_segment"][2]
    L_ua = P["left_upper_arm"][2] - P["left_forearm"][2]
    L_fa = P["left_forearm"][2] - P["left_hand"][2]
    hip_y = P["left_thigh"][1] - P["pelvis"][1]
    sh_y = P["left_upper_arm"][1] - P["thorax"][1]
    d_neck = P["head"][2] - P["thorax"][2]
    PW = (hip_y * 1e3 - 7.3) / 0.33  # Harrington 2007 inverted [mm]
    PD = 0.55 * PW
    xh, yh = -0.24 * PD - 9.9, -0.30 * PW - 10.9
    mid_asis = -np.array([xh, 0.0, yh]) * 1e-3
    mid_psis = mid_asis - np.array([PD * 1e-3, 0.0, 0.0])
    off: dict[str, tuple[str, np.ndarray]] = {
        "LASI": ("pelvis", mid_asis + [0, PW * 5e-4, 0]),
        "RASI": ("pelvis", mid_asis - [0, PW * 5e-4, 0]),
        "LPSI": ("pelvis", mid_psis + [0, 0.045, 0]),
        "RPSI": ("pelvis", mid_psis - [0, 0.045, 0]),
        "STRN": ("thorax", np.array([0.09, 0, 0])),
        "T10": ("thorax", np.array([-0.09, 0, 0])),
        "CLAV": ("thorax", np.array([0.08, 0, d_neck])),
        "C7": ("thorax", np.array([-0.08, 0, d_neck])),
        "RBAK": ("thorax", np.array([-0.1, -0.09, 0.12])),
        "LFHD": ("head", np.array([0.08, 0.075, 0.19])),
        "RFHD": ("head", np.array([0.08, -0.075, 0.19])),
        "LBHD": ("head", np.array([-0.09, 0.07, 0.19])),
        "RBHD": ("head", np.array([-0.09, -0.07, 0.19])),
    }
    for side, s, L in (("left", 1.0, "L"), ("right", -1.0, "R")):
        m = np.array([1.0, s, 1.0])
        off.update(
            {
                L + "SHO": (f"{side}_upper_arm", np.array([0, 0, 0.17 * 2 * sh_y])),
                L + "UPA": (f"{side}_upper_arm", m * [-0.02, 0.055, -0.12]),
                L + "ELB": (f"{side}_upper_arm", m * [0, 0.042, -L_ua]),
                L + "WRA": (f"{side}_forearm", np.array([0.03, 0, -L_fa])),
                L + "WRB": (f"{side}_forearm", np.array([-0.03, 0, -L_fa])),
                L + "FRM": (f"{side}_forearm", m * [0.0, 0.04, -0.12]),
                L + "FIN": (f"{side}_hand", np.array([0, 0, -0.07])),
                L + "THI": (f"{side}_thigh", m * [0.03, 0.07, -0.2]),
                L + "KNE": (f"{side}_thigh", m * [0, 0.057, -L_th]),
                L + "TIB": (f"{side}_shank", m * [0.04, 0.05, -0.2]),
                L + "ANK": (f"{side}_shank", m * [0, 0.042, -L_sh]),
                L + "HEE": (f"{side}_foot_segment", np.array([-0.05, 0, -0.04])),
                L + "TOE": (f"{side}_foot_segment", np.array([0.13, 0, -0.02])),
            }
        )
    return off


MOTION = {  # joint: amplitude [rad] of (1 − cos)/2 profiles after a 0.2 s static start
    "left_shoulder_flexion": 0.9,
    "right_elbow_flexion": 1.0,
    "lumbar_rotation": 0.12,
    "left_hip_flexion": 0.5,
    "left_knee_flexion": 0.5,
    "head_theta": 0.4,
    "right_forearm_pronation": 0.8,
    "right_shoulder_abduction": 0.5,
}


def synthetic(
    model, duration=1.5, motion=MOTION, base_xy=(0.3, -0.2), yaw=0.4, gaps=None
) -> tuple[Recording, np.ndarray]:
    off = pig_offsets(model)
    t = np.arange(int(round(duration * RATE)) + 1) / RATE
    prof = np.where(t < 0.2, 0.0, 0.5 * (1 - np.cos(2 * np.pi * 0.8 * np.clip(t - 0.2, 0, None))))
    Q = np.tile(model.neutral(), (t.size, 1))
    base = pin.SE3(pin.rpy.rpyToMatrix(0, 0, yaw), np.array([base_xy[0], base_xy[1], 0.0]))
    Q[:, :7] = pin.SE3ToXYZQUAT(base)
    for j, a in motion.items():
        Q[:, model.model.joints[model.joint_id(j)].idx_q] = a * prof
    data = model.create_data()
    tracks = {k: np.zeros((t.size, 3)) for k in off}
    for i, q in enumerate(Q):
        pin.framesForwardKinematics(model.model, data, q)
        for k, (body, o) in off.items():
            tracks[k][i] = data.oMf[model.frame_id(body)].act(o)
    for name, (a, b) in (gaps or {}).items():
        tracks[name][a:b] = np.nan
    rec = Recording(
        source="synthetic",
        kind="markers",
        rate=RATE,
        n_frames=t.size,
        markers=tracks,
        subject="synthetic",
    )
    return rec, Q


@pytest.fixture(scope="module")
def truth():
    return build_manikin(ManikinParameters(H_TRUE, 80.0, "male"), base="free")


@pytest.fixture(scope="module")
def ms():
    return load_markerset("plug_in_gait")


def test_calibration_recovers_stature_lengths_and_offsets(truth, ms):
    rec, Q = synthetic(truth)
    cal = calibrate(rec, ms)
    assert abs(cal.stature_m - H_TRUE) / H_TRUE < 0.01
    for k, v in cal.lengths_final.items():
        assert abs(v - cal.lengths_measured[k]) < 1e-9, k
    # the calibrated model with its offsets reproduces every marker at frame 0 and later
    d = cal.model.create_data()
    for i in (0, 60, 120):
        pin.forwardKinematics(cal.model.model, d, Q[i])
        for m, (_body, jid, o) in cal.offsets.items():
            np.testing.assert_allclose(d.oMi[jid].act(o), rec.marker(m)[i], atol=1e-6)


def test_tracking_synthetic_motion_to_a_millimetre_with_exact_energy_balance(truth, ms):
    rec, Q = synthetic(truth)
    cal = calibrate(rec, ms)
    # h = 5 ms (2 sub-steps at 100 Hz); the default h = 10 ms gives max 1.02 mm (docs/mocap.md §8)
    tr = track(rec, cal, options=TrackingOptions(substeps=2))
    err = tr.channels["marker_error"]
    assert np.nanmax(err) <= 1e-3, np.nanmax(err)
    assert tr.channels["joint_limit_violation"].max() <= 1e-6
    assert np.nanmin(tr.min_distance) >= -1e-3
    eb = mocap_energy_balance(tr)
    assert eb.relative_residual <= 1e-3, eb
    assert eb.supplied > 0 and eb.dissipated_Bc > 0
    s = summarize(tr)
    assert s["joint_limits"]["frames_violating_1e-6_rad"] == 0
    assert s["infeasible_stretches"] == []
    # joint angles are named and close to the truth
    names = tr.metadata["mocap"]["joint_names"]
    iq = tr.metadata["mocap"]["joint_q_index"]
    j = names.index("right_elbow_flexion")
    np.testing.assert_allclose(tr.channels["joint_angles"][:, j], Q[:, iq[j]], atol=0.02)


def test_gaps_switch_ports_off_and_the_switch_energy_closes_the_balance(truth, ms):
    rec, Q = synthetic(truth, gaps={"RFIN": (60, 90), "LWRA": (70, 75), "LTOE": (40, 140)})
    cal = calibrate(rec, ms)
    tr = track(rec, cal)
    assert np.all(np.isfinite(tr.q))
    names = tr.metadata["mocap"]["markers"]
    err = tr.channels["marker_error"]
    assert np.all(np.isnan(err[60:90, names.index("RFIN")]))
    assert not tr.channels["marker_visible"][65, names.index("RFIN")]
    assert np.nanmax(err) <= 2e-3
    eb = mocap_energy_balance(tr)
    assert eb.relative_residual <= 1e-3
    # the switch term, independently: RFIN (alone on the right hand) is switched off at
    # frame 59 (interval 59→60 has a missing end) and on again at frame 90; the springs
    # release ½K|p_59 − x_59|² and store ½K|p_90 − x_90|²
    i = list(tr.port_names).index("seg:right_hand")
    j = names.index("RFIN")
    K = tr.metadata["parameters"]["K"]
    expect = 0.5 * K * (err[59, j] ** 2 - err[90, j] ** 2)
    sw = tr.channels["E_switch"][:, i]
    assert sw[58] == 0.0 and sw[-1] != 0.0
    assert abs(sw[-1] - expect) <= 1e-12 + 1e-9 * abs(expect)
    assert eb.switched == pytest.approx(float(tr.channels["E_switch"][-1].sum()))


def test_motion_beyond_the_elbow_range_is_followed_as_far_as_physics_allows(truth, ms):
    motion = {"right_elbow_flexion": -0.7, "left_shoulder_flexion": 0.6}  # hyperextension
    rec, _ = synthetic(truth, motion=motion)
    cal = calibrate(rec, ms)
    tr = track(rec, cal)
    assert tr.channels["joint_limit_violation"].max() <= 1e-6
    s = summarize(tr, threshold=0.02)
    st = s["infeasible_stretches"]
    assert st, "the impossible elbow motion must be reported"
    allports = {p for x in st for p in x["ports"]}
    assert allports & {"seg:right_forearm", "seg:right_hand"}
    rows = {r for x in st for r in x["constraints_active"]}
    assert "joint_limit:right_elbow_flexion:lower" in rows
    assert st[0]["t_start_s"] > 0.2
    # the left arm, within its range, is still tracked
    i = list(tr.port_names).index("seg:left_hand")
    assert np.nanmedian(tr.channels["segment_error"][:, i]) < 2e-3


def test_a_marker_path_through_the_table_is_stopped_on_the_table(truth, ms):
    motion = {"right_shoulder_flexion": 1.2, "lumbar_flexion": 0.95, "thoracic_flexion": 0.5}
    rec, Q = synthetic(truth, motion=motion, base_xy=(0.25, 0.0), yaw=0.0, duration=1.0)
    fin = rec.marker("RFIN")
    inside = (fin[:, 0] > 0.35) & (fin[:, 0] < 1.15) & (np.abs(fin[:, 1]) < 0.6)
    assert np.any(inside & (fin[:, 2] < 0.73)), "the recorded hand must pass through the top"
    cal = calibrate(rec, ms)
    tr = track(rec, cal, scene="table")
    assert np.nanmin(tr.min_distance) >= -1e-3
    s = summarize(tr, threshold=0.02)
    rows = {r for x in s["infeasible_stretches"] for r in x["constraints_active"]}
    assert any("table_top" in r for r in rows), rows


def test_bad_marker_inputs_name_the_markers(truth, ms, tmp_path):
    rec, _ = synthetic(truth, duration=0.3)
    lost = Recording(
        **{
            **rec.__dict__,
            "markers": {k: v for k, v in rec.markers.items() if k not in ("LFIN", "RTOE")},
        }
    )
    with pytest.raises(MissingMarkerError, match="LFIN") as ei:
        calibrate(lost, ms)
    assert "RTOE" in str(ei.value)
    empty = Recording(
        **{
            **rec.__dict__,
            "markers": {**rec.markers, "C7": np.full_like(rec.markers["C7"], np.nan)},
        }
    )
    with pytest.raises(EmptyMarkerError, match="C7"):
        calibrate(empty, ms)
    other = Recording(
        **{
            **rec.__dict__,
            "source": "static_other.c3d",
            "markers": {f"X{i}": v for i, v in enumerate(rec.markers.values())},
        }
    )
    with pytest.raises(StaticTrialError, match="static_other"):
        calibrate(rec, ms, static=other)
    bad = tmp_path / "bad.toml"
    bad.write_text('[markerset]\nname="x"\n[[point]]\nname="A"\nmethod="nope"\n')
    with pytest.raises(MarkerSetError, match="nope"):
        load_markerset(bad)
    with pytest.raises(MarkerSetError, match="bundled"):
        load_markerset("no_such_set")


def test_static_trial_and_fixed_model_options(truth, ms):
    rec, Q = synthetic(truth, duration=0.6)
    static, _ = synthetic(truth, duration=0.1, motion={})
    static.source = "static.c3d"
    cal = calibrate(rec, ms, static=static)
    assert cal.static_source == "static.c3d"
    assert abs(cal.stature_m - H_TRUE) / H_TRUE < 0.01
    # a fixed stature without per-segment scaling: the generated proportions are kept
    fixed = calibrate(rec, ms, stature_m=1.75, scale_segments=False)
    assert fixed.stature_m == 1.75
    assert fixed.lengths_final == fixed.lengths_generated
    assert fixed.lengths_final["left_thigh"] < cal.lengths_final["left_thigh"]


def test_balance_stops_a_recording_that_leans_out_of_the_feet_and_reports_it(truth, ms):
    """Issue 17 with motion capture: the markers above the shanks are pushed 0.35 m forward
    over 1 s while the feet and shanks stay.  Without Balance the tracked CoM projection leaves
    the support polygon (the two soles) by more than 5 cm; with Balance it stays inside to
    −1 mm, the balance rows push, and the summary reports when, which rows and the shortfall."""
    from manikin.constraints.balance import Balance
    from manikin.inputs.mocap.tracking import _com_margin

    rec, _ = synthetic(truth, motion={}, yaw=0.0, base_xy=(0.0, 0.0), duration=1.5)
    cal = calibrate(rec, ms)
    stay = {m for s in ms.segments if "foot" in s.name or "shank" in s.name for m in s.markers}
    t = np.arange(rec.n_frames) / RATE
    d = 0.35 * np.clip((t - 0.2) / 1.0, 0.0, 1.0)
    push = np.c_[d, np.zeros_like(d), np.zeros_like(d)]
    lean = Recording(
        **{
            **rec.__dict__,
            "markers": {k: v if k in stay else v + push for k, v in rec.markers.items()},
        }
    )
    free = track(lean, cal)
    held = track(lean, cal, options=TrackingOptions(balance=True))
    judge = Balance(cal.model, support="feet", margin=0.0)  # an independent evaluation
    m_free = np.array([_com_margin(judge, q) for q in free.q])
    m_held = np.array([_com_margin(judge, q) for q in held.q])
    assert m_free.min() < -0.05, m_free.min()
    assert m_held.min() >= -1e-3, m_held.min()
    np.testing.assert_allclose(held.channels["com_margin"], m_held, atol=1e-9)
    s = summarize(held, threshold=0.02)
    b = s["balance"]
    assert b["frames_outside_by_1mm"] == 0 and not b["feasible"]
    assert b["rows"] and all(r.startswith("balance:edge") for r in b["rows"])
    # balance holds back only after the free run's CoM has reached the polygon's edge
    t_out = free.t[np.argmax(m_free < 0.0)]
    assert t_out - 0.1 <= b["held_t_first_s"] <= t_out + 0.1, (b["held_t_first_s"], t_out)
    # the shortfall: the pelvis (and thorax) fall behind their recorded markers
    assert b["shortfall_m"]["seg:pelvis"] > 0.02
    e_free = np.nanmax(free.channels["segment_error"][:, free.port_names.index("seg:pelvis")])
    assert b["shortfall_m"]["seg:pelvis"] > e_free
    rows = {r for x in s["infeasible_stretches"] for r in x["constraints_active"]}
    assert any(r.startswith("balance:") for r in rows), rows
    assert mocap_energy_balance(held).relative_residual <= 1e-3


def test_floor_plane_rows_are_the_derivative_of_the_gaps_and_keep_a_rocking_foot_out(truth):
    """FloorPlane: J v equals the finite-difference rate of the end-sphere gaps; and a foot
    capsule lying on the floor and rocking heel–toe stays above it (to 0.1 mm), where the rows
    of the capsule–box distance let the other end sink."""
    from manikin.constraints.stage import ConstraintStage
    from manikin.control.plant import FirstOrderPlant
    from manikin.control.step import ControlStep
    from manikin.inputs.mocap.floor import FloorPlane
    from manikin.ports.frame_ports import Posture

    fp = FloorPlane(truth, activation_distance=10.0)
    rng = np.random.default_rng(7)
    q = pin.randomConfiguration(truth.model, -np.ones(truth.nq), np.ones(truth.nq))
    q[:7] = pin.SE3ToXYZQUAT(pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.2, 0.3), np.array([0, 0, 1.0])))
    v = rng.standard_normal(truth.nv)
    rows = fp.rows(q, v, 0.0)
    assert rows.m == len(fp.names)
    eps = 1e-7
    fd = (fp.gaps(pin.integrate(truth.model, q, eps * v)) - fp.gaps(q)) / eps
    np.testing.assert_allclose(rows.J @ v, fd, atol=1e-5)
    np.testing.assert_allclose(rows.phi, fp.gaps(q), atol=1e-12)
    # rocking: the ankle driven ±0.3 rad around the pose where the left foot lies on the floor
    q0 = truth.neutral()
    q0[2] -= float(fp.gaps(q0)[fp.names.index("floor:left_foot_segment_capsule_9:a")])
    iq = truth.model.joints[truth.joint_id("left_ankle_flexion")].idx_q
    pen = {}
    for kind in ("plane", "box"):
        if kind == "plane":
            stage = ConstraintStage(truth, joint_limits=False, extra=[FloorPlane(truth)])
        else:
            from manikin.constraints.stage import Contacts
            from manikin.inputs.mocap.tracking import tracking_scene

            contacts = Contacts.from_scene(truth, tracking_scene(None), activation_distance=0.03)
            stage = ConstraintStage(truth, joint_limits=False, contacts=contacts)

        def qd(t, q0=q0, iq=iq):
            x = q0.copy()
            x[iq] = 0.3 * np.sin(2 * np.pi * 1.5 * t)
            return x

        port = Posture(truth, qd, K=50.0, B_c=2.0, name="posture")
        step = ControlStep(truth, [port], dt=0.01, constraints=stage, plant=FirstOrderPlant(0.01))
        q = q0.copy()
        worst = 0.0
        for k in range(200):
            q, _ = step.step(q, k * 0.01)
            worst = max(worst, -float(FloorPlane(truth).gaps(q).min()))
        pen[kind] = worst
    assert pen["plane"] <= 1e-4, pen
    assert pen["box"] > pen["plane"], pen
