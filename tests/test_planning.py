"""The blackboard multi-agent planner (paper §II–III): agents on analytic cases, the master's
live changes, determinism, local minima, bad input, and the three scenarios from their bundled
starts."""

from __future__ import annotations

import json
import math
import threading

import coal
import numpy as np
import pinocchio as pin
import pytest

from manikin.errors import ManikinError
from manikin.planning import (
    Attraction,
    Blackboard,
    Change,
    HeadOrientation,
    ObjectAttraction,
    Operator,
    Repulsion,
    Visibility,
    build,
    normalise,
)
from manikin.planning.agents import check_rate, vision_errors
from manikin.planning.blackboard import VARIABLE_KINDS
from manikin.planning.criteria import (
    Shape,
    ShapeSet,
    fd_gradient,
    halfspaces,
    intersection_volume_area,
    min_distance_between,
    planar_displace,
)
from manikin.planning.criteria import segment_box_length as seg_len
from manikin.planning.errors import (
    AgentRateError,
    MissingMarkerError,
    NormalisationError,
    OperatorFileError,
    OutputExistsError,
    PlanningError,
    TargetOutsideSceneError,
    UnknownAgentError,
    UnknownScenarioError,
)
from manikin.planning.master import local_minimum_report
from manikin.planning.operator_io import read_operator_file
from manikin.planning.run import run_scenario, summarise
from manikin.planning.scenarios import check_target_in_scene
from manikin.scene.description import load_scene, scene_from_dict


def _bb(**kw) -> Blackboard:
    variables = kw.pop("variables", {"base": np.zeros(3)})
    kinds = {k: VARIABLE_KINDS[k] for k in variables}
    return Blackboard(kw.pop("scene", None), None, np.zeros(3), variables, kinds, **kw)


def _box(name: str, size, xyz) -> Shape:
    half = 0.5 * np.asarray(size, float)
    return Shape(
        name,
        coal.Box(*size),
        pin.SE3(np.eye(3), np.asarray(xyz, float)),
        kind="box",
        half=half,
        bound=float(np.linalg.norm(half)),
    )


def _capsule(name: str, r: float, L: float, M: pin.SE3) -> Shape:
    return Shape(
        name, coal.Capsule(r, L), M, kind="capsule", radius=r, half_length=L / 2, bound=r + L / 2
    )


# ------------------------------------------------------------------ normalisation, attraction
def test_normalise_saturates_each_block_separately():
    d = normalise(np.array([3.0, 4.0, 0.5]), ("pos", "pos", "or"), 0.01, 0.02)
    assert np.allclose(d[:2], [0.006, 0.008]) and math.isclose(d[2], 0.02)
    small = normalise(np.array([1e-3, 0.0, -1e-3]), ("pos", "pos", "or"), 0.01, 0.02)
    assert np.allclose(small, [1e-3, 0.0, -1e-3])  # inside the bounds: unchanged


def test_attraction_on_an_empty_floor_walks_straight_at_delta_pos():
    bb = _bb(targets={"place": np.array([1.0, 1.0, 0.0])}, delta_pos=0.05, delta_or=0.1)
    ag = Attraction(target="place", standoff=0.0)
    c = ag.act(bb)
    d = c.moves["base"]
    assert np.allclose(d[:2], 0.05 * np.array([1.0, 1.0]) / math.sqrt(2))  # |δ| = Δ_pos
    assert math.isclose(d[2], 0.1)  # heading π/4 away: Δ_or
    dist = []
    for _ in range(60):
        bb.apply("base", ag.act(bb).moves["base"])
        dist.append(float(np.linalg.norm(bb.variables["base"][:2] - 1.0)))
    # straight line at Δ_pos per action until the target, then still
    assert math.isclose(dist[0], math.sqrt(2) - 0.05, rel_tol=1e-9)
    assert dist[-1] < 1e-9
    assert math.isclose(bb.variables["base"][2], math.pi / 4, rel_tol=1e-9)


def test_object_attraction_steps_along_the_geodesic():
    goal = pin.SE3(pin.rpy.rpyToMatrix(0.0, math.pi / 2, 0.0), np.array([1.0, 0.0, 1.0]))
    bb = _bb(variables={"base": np.zeros(3)}, targets={"g": goal}, delta_pos=0.1, delta_or=0.1)
    bb.kinds["object"] = VARIABLE_KINDS["object"]
    bb.object_pose = pin.SE3.Identity()
    ag = ObjectAttraction(target="g")
    for _ in range(40):
        bb.apply("object", ag.act(bb).moves["object"])
    assert np.allclose(bb.object_pose.translation, goal.translation, atol=1e-12)
    assert np.linalg.norm(pin.log3(goal.rotation @ bb.object_pose.rotation.T)) < 1e-9


# ------------------------------------------------------------------ criteria and repulsion
def test_segment_box_length_matches_dense_sampling():
    rng = np.random.default_rng(0)
    M = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.7), np.array([0.1, -0.2, 0.3]))
    half = np.array([0.3, 0.2, 0.1])
    for _ in range(20):
        a, b = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        t = (np.arange(200000) + 0.5) / 200000
        P = a + t[:, None] * (b - a)
        loc = (P - M.translation) @ M.rotation
        inside = np.all(np.abs(loc) <= half, axis=1)
        ref = inside.mean() * np.linalg.norm(b - a)
        assert abs(seg_len(a, b, M, half) - ref) < 2e-5


@pytest.mark.parametrize("criterion", ["depth", "length"])
def test_repulsion_pushes_a_capsule_out_of_a_box(criterion):
    # vertical capsule (r 0.05) 3 cm into a box whose face is x = 0.5: the push is along −x
    box = _box("wall", [0.2, 2.0, 2.0], [0.6, 0.0, 1.0])
    cap = _capsule("body", 0.05, 0.6, pin.SE3(np.eye(3), np.array([0.48, 0.0, 1.0])))
    bb = _bb(delta_pos=0.01, delta_or=0.02)
    bb.notes.update(obstacles=[box], body=[cap])
    d = Repulsion(criterion=criterion).act(bb).moves["base"]
    # (the length criterion is flat for a capsule parallel to the face: the depth gives the
    # direction there)
    assert d[0] < 0 and abs(d[1]) < 1e-9 and math.isclose(np.linalg.norm(d[:2]), 0.01)


@pytest.mark.parametrize("depth", [-0.02, 0.0, 0.02])
@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 50.0])
def test_depth_and_length_gradients_point_the_same_way(depth, tilt_deg):
    # a capsule crossing the face x = 0.2 of a box, its axis tilted from the face normal in the
    # x-z plane, its centre `depth` inside: both criteria grow toward −x (deeper)
    box = _box("b", [0.4, 0.4, 0.4], [0.0, 0.0, 0.0])
    b = math.radians(tilt_deg)
    R = pin.rpy.rpyToMatrix(0.0, math.pi / 2 - b, 0.0)  # local z → (cos b, 0, −sin b)
    # (short enough that pulling it out along x is the smallest escape: a clear EPA direction;
    # the axis crosses the face grown by the radius, else the length would be flat)
    cap = _capsule("c", 0.03, 0.2, pin.SE3(R, np.array([0.2 - depth, 0.0, 0.0])))
    g = []
    for ss in (ShapeSet([box], criterion="depth", margin=0.0), ShapeSet([box], criterion="length")):
        assert ss.value([cap]) > 0
        g.append(
            fd_gradient(
                lambda d, ss=ss: ss.value([cap], lambda M: planar_displace(M, np.zeros(3), *d)),
                3,
                np.full(3, 1e-4),
            )[:2]
        )
    gd, gl = g
    assert gd[0] < 0 and gl[0] < 0
    assert gd @ gl / (np.linalg.norm(gd) * np.linalg.norm(gl)) > 0.9


def test_volume_and_surface_of_box_box_overlaps_are_analytic():
    # axis-aligned: overlap box 0.1 x 0.2 x 0.3 → V = 0.006, S = 2(0.02 + 0.03 + 0.06)
    a = _box("a", [0.4, 0.4, 0.4], [0.0, 0.0, 0.0])
    b = _box("b", [0.4, 0.2, 0.3], [0.3, 0.1, 0.05])
    va, sa = intersection_volume_area(halfspaces(a, a.placement), halfspaces(b, b.placement))
    assert math.isclose(va, 0.1 * 0.2 * 0.3, rel_tol=1e-9)
    assert math.isclose(sa, 2 * (0.1 * 0.2 + 0.1 * 0.3 + 0.2 * 0.3), rel_tol=1e-9)
    assert ShapeSet([a], criterion="volume").value([b]) == pytest.approx(0.006, rel=1e-9)
    # a unit cube and the same cube turned 45° about z: a regular octagon prism of inradius
    # 0.5, area 8 (0.5)² tan(π/8) = 2 tan(π/8), height 1
    c = _box("c", [1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    t = _box("t", [1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    t.placement = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.pi / 4), np.zeros(3))
    v, ar = intersection_volume_area(halfspaces(c, c.placement), halfspaces(t, t.placement))
    oct_area, oct_side = 2 * math.tan(math.pi / 8), math.tan(math.pi / 8)  # side = 2·0.5·tan
    assert math.isclose(v, oct_area, rel_tol=1e-9)
    assert math.isclose(ar, 2 * oct_area + 8 * oct_side * 1.0, rel_tol=1e-9)
    # apart: nothing; touching faces (no interior): nothing
    far = _box("f", [0.4, 0.4, 0.4], [1.0, 0.0, 0.0])
    touch = _box("g", [0.4, 0.4, 0.4], [0.4, 0.0, 0.0])
    for o in (far, touch):
        assert intersection_volume_area(halfspaces(a, a.placement), halfspaces(o, o.placement)) == (
            0.0,
            0.0,
        )


def test_volume_of_a_capsule_inside_a_box_is_the_capsule_volume():
    # wholly inside: V = π r² L + 4/3 π r³, less the inscribed polytope's deficit (≈ 3 % at 16
    # sides, → 0 with more); half out through the face x = 0.5 (axis along x, centre on the
    # face): half of it
    r, L = 0.05, 0.3
    box = _box("w", [1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    inside = _capsule("c", r, L, pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.0])))
    V = math.pi * r**2 * L + 4.0 / 3.0 * math.pi * r**3
    v = ShapeSet([box], criterion="volume").value([inside])
    assert 0.96 * V <= v <= V
    hb = halfspaces(box, box.placement)
    v64 = intersection_volume_area(halfspaces(inside, inside.placement, n=64), hb)[0]
    assert 0.995 * V <= v64 <= V
    Ry = pin.rpy.rpyToMatrix(0.0, math.pi / 2, 0.0)
    half = _capsule("h", r, L, pin.SE3(Ry, np.array([0.5, 0.0, 0.0])))
    assert math.isclose(ShapeSet([box], criterion="volume").value([half]), v / 2, rel_tol=1e-6)


@pytest.mark.parametrize("criterion", ["volume", "surface"])
def test_volume_and_surface_gradients_point_like_the_depth_gradient(criterion):
    # a capsule crossing the face x = 0.2 of a box, tilted 30° from the face normal
    box = _box("b", [0.4, 0.4, 0.4], [0.0, 0.0, 0.0])
    R = pin.rpy.rpyToMatrix(0.0, math.pi / 2 - math.radians(30.0), 0.0)
    cap = _capsule("c", 0.03, 0.2, pin.SE3(R, np.array([0.2, 0.0, 0.0])))
    g = []
    for ss in (
        ShapeSet([box], criterion="depth", margin=0.0),
        ShapeSet([box], criterion=criterion),
    ):
        assert ss.value([cap]) > 0
        g.append(
            fd_gradient(
                lambda d, ss=ss: ss.value([cap], lambda M: planar_displace(M, np.zeros(3), *d)),
                3,
                np.full(3, 1e-4),
            )[:2]
        )
    gd, gv = g
    assert gd[0] < 0 and gv[0] < 0
    assert gd @ gv / (np.linalg.norm(gd) * np.linalg.norm(gv)) > 0.9
    # and the repulsion agent with this criterion pushes the capsule out (+x)
    bb = _bb(delta_pos=0.01, delta_or=0.02)
    bb.notes.update(obstacles=[box], body=[cap])
    d = Repulsion(criterion=criterion).act(bb).moves["base"]
    assert d[0] > 0 and math.isclose(np.linalg.norm(d[:2]), 0.01)


def test_depth_gradient_against_a_box_is_the_face_normal():
    # capsule tip 2 cm inside the face x = 0.5: C = m − φ, dC/dx = +1 (deeper), 0 in y
    box = _box("w", [0.2, 2.0, 2.0], [0.6, 0.0, 1.0])
    cap = _capsule("c", 0.05, 0.4, pin.SE3(np.eye(3), np.array([0.47, 0.1, 1.0])))
    ss = ShapeSet([box], criterion="depth", margin=0.01)
    g = fd_gradient(
        lambda d: ss.value([cap], lambda M: planar_displace(M, np.zeros(3), *d)),
        3,
        np.full(3, 1e-4),
    )
    assert np.allclose(g[:2], [1.0, 0.0], atol=1e-6)
    assert math.isclose(ss.value([cap]), 0.01 + 0.02, rel_tol=1e-6)


# ------------------------------------------------------------------ head, visibility, cone
def _eyes_looking(pitch: float, yaw: float = 0.0, at=(0.0, 0.0, 1.6)) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(0.0, pitch, yaw), np.array(at, float))


def test_head_orientation_turns_the_head_then_passes_the_surplus_to_the_trunk():
    lim = {"alpha": (-0.8, 0.8), "beta": (-0.8, 0.8), "theta": (-1.4, 1.4)}
    tgt = np.array([1.0, 0.0, 1.6 - math.tan(0.3)])  # 0.3 rad below the horizon
    bb = _bb(
        variables={"base": np.zeros(3), "head": np.zeros(3), "bend": np.zeros(1)},
        targets={"gaze": tgt},
        delta_or=1.0,
    )
    bb.frames["eyes"] = _eyes_looking(0.0)
    bb.notes["head_limits"] = lim
    c = HeadOrientation(comfort=0.8).act(bb)
    assert np.allclose(c.moves["head"], [0.3, 0.0, 0.0]) and np.allclose(c.moves["bend"], 0.0)
    # 1.0 rad below: the head takes its comfort limit 0.8 · 0.8, the trunk the rest
    bb.targets["gaze"] = np.array([1.0, 0.0, 1.6 - math.tan(1.0)])
    c = HeadOrientation(comfort=0.8).act(bb)
    assert math.isclose(c.moves["head"][0], 0.64) and math.isclose(c.moves["bend"][0], 0.36)
    p, y, a = vision_errors(_eyes_looking(1.0), bb.targets["gaze"])
    assert abs(p) < 1e-12 and abs(y) < 1e-12 and a < 1e-7


def test_cone_widens_while_the_axis_is_inside_and_narrows_otherwise():
    empty = load_scene_empty()
    bb = _bb(
        targets={"gaze": np.array([2.0, 0.0, 1.6])},
        cone_angle=math.radians(5),
        cone_min=math.radians(5),
        cone_max=math.radians(8),
    )
    bb.notes["obstacles"] = []
    bb.scene = empty
    vis = Visibility(cone_step=math.radians(1))
    bb.frames["eyes"] = _eyes_looking(0.0)  # on axis
    seen = []
    for _ in range(5):
        bb.cone_angle = vis.act(bb).writes["cone_angle"]
        seen.append(round(math.degrees(bb.cone_angle), 9))
    assert seen == [6, 7, 8, 8, 8]  # widened up to the maximum
    bb.frames["eyes"] = _eyes_looking(0.0, yaw=math.radians(30))  # target 30° off the axis
    for _ in range(5):
        bb.cone_angle = vis.act(bb).writes["cone_angle"]
    assert math.isclose(math.degrees(bb.cone_angle), 5.0)  # narrowed down to the initial angle


def load_scene_empty():
    return scene_from_dict({"scene": {"name": "empty"}})


def test_visibility_moves_the_trunk_to_clear_the_sight_segment():
    # a thin plate between the eyes and a target on the floor; moving sideways clears it
    plate = _box("plate", [0.02, 0.4, 0.4], [1.0, 0.1, 1.0])
    bb = _bb(targets={"gaze": np.array([2.0, 0.0, 0.5])}, delta_pos=0.01)
    bb.notes["obstacles"] = [plate]
    bb.frames["eyes"] = _eyes_looking(0.0)
    c = Visibility().act(bb)
    assert c.info["sight_length"] > 0.0
    d = c.moves["base"]
    # the length through a slab does not change sideways; the segment's depth says −y
    # (the plate's nearer edge) is the way out
    assert d[1] < 0 and math.isclose(np.linalg.norm(d[:2]), 0.01)
    vis = Visibility()
    for _ in range(40):
        bb.apply("base", vis.act(bb).moves["base"])
        bb.frames["eyes"] = pin.SE3(np.eye(3), np.array([*bb.variables["base"][:2], 1.6]))
    assert vis.act(bb).info["sight_length"] == 0.0


# ------------------------------------------------------------------ operator
def test_operator_stream_and_intermediate_targets(tmp_path):
    f = tmp_path / "mouse.csv"
    f.write_text("tick,dx,dy,dz,droll,dpitch,dyaw\n0,0.004,0,0,0,0,0\n0,0.001,0,0,0,0,0.01\n")
    rows = read_operator_file(f)
    assert list(rows) == [0] and np.allclose(rows[0], [0.005, 0, 0, 0, 0, 0.01])
    bb = _bb(targets={"place": np.array([5.0, 0.0, 0.0])})
    op = Operator(
        rate=1,
        leading="base",
        stream=rows,
        waypoints=[np.array([0.3, 0.0, 0.0])],
        target_key="place",
        tolerance=0.01,
    )
    c = op.act(bb)
    assert np.allclose(c.moves["base"], [0.005, 0.0, 0.01])
    assert np.allclose(c.writes["targets.place"], [0.3, 0.0, 0.0])  # the intermediate target
    bb.variables["base"][:2] = [0.3, 0.0]
    bb.tick = 1
    assert np.allclose(op.act(bb).writes["targets.place"], [5.0, 0.0, 0.0])  # final restored


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("tick,dx,dy,dz,droll,dpitch,dyaw\n0,abc,0,0,0,0,0\n", "line 2"),
        ("tick,dx,dy,dz,droll,dpitch\n0,0,0,0,0,0\n", "missing ['dyaw']"),
        ("tick,dx,dy,dz,droll,dpitch,dyaw\n1.5,0,0,0,0,0,0\n", "integer"),
        ("tick,dx,dy,dz,droll,dpitch,dyaw\n2,nan,0,0,0,0,0\n", "NaN"),
    ],
)
def test_operator_file_bad_rows(tmp_path, text, fragment):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(OperatorFileError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        read_operator_file(f)


# ------------------------------------------------------------------ the master
@pytest.fixture(scope="module")
def aircraft():
    return build("aircraft_trap")


def test_live_rate_and_state_changes_are_applied_at_the_next_tick_and_logged():
    m = build("aircraft_trap", seed=4)
    for _ in range(3):
        m.tick()
    m.set_rate("Visual", 3)
    m.set_state("Cone", "pause")
    m.set_delta(pos=0.02)
    rec = m.tick()  # tick 3
    assert {c["op"] for c in rec["changes"]} == {"rate", "state", "delta_pos"}
    assert all(c["applied_at"] == 3 for c in rec["changes"])
    assert "Cone" not in rec["acted"] and m.bb.delta_pos == 0.02
    acted = [("Visual" in m.tick()["acted"]) for _ in range(6)]  # ticks 4..9
    assert acted == [False, False, True, False, False, True]
    # from another thread: queued, applied at the start of the next tick
    th = threading.Thread(target=lambda: m.set_state("Cone", "work"))
    th.start()
    th.join()
    assert "Cone" in m.tick()["acted"]
    assert m.status()["agents"][1] == {
        "name": "Visual",
        "kind": "visibility",
        "rate": 3,
        "state": "work",
    }


def test_registered_change_is_validated_applied_and_logged():
    m = build("aircraft_trap", seed=4)
    seen = []

    def validate(c):
        if not isinstance(c.value, (int, float)) or c.value < 0:
            raise PlanningError(f"gain {c.value!r} must be a number >= 0.")
        c.value = float(c.value)

    m.register_change("gain", validate=validate, apply=lambda c: seen.append((m.bb.tick, c.value)))
    assert m.change_ops[-1] == "gain"
    with pytest.raises(PlanningError, match="gain"):
        m.submit(Change("gain", -1))
    m.tick()
    m.submit(Change("gain", 2))
    rec = m.tick()
    assert seen == [(1, 2.0)]  # applied once, at the next tick, with the normalised value
    assert rec["changes"] == [
        {"op": "gain", "agent": None, "value": 2.0, "tick": None, "applied_at": 1}
    ]
    with pytest.raises(PlanningError, match="already defined"):
        m.register_change("rate", validate=validate, apply=validate)
    with pytest.raises(PlanningError, match="'gain'"):
        m.submit(Change("gian", 1))  # the unknown-op message lists the registered op


def test_same_seed_and_script_give_bit_identical_logs():
    logs = []
    for _ in range(2):
        m = build("aircraft_trap", seed=11)
        m.add_scheduled(Change("rate", 2, "Visual", tick=3))
        m.add_scheduled(Change("delta_or", 0.05, tick=5))
        for _ in range(12):
            m.tick()
        logs.append(m.log_json())
    assert logs[0] == logs[1]
    assert json.loads(logs[0])[5]["changes"][0]["op"] == "delta_or"


def test_local_minimum_names_the_cancelling_agents():
    m = build("wall", stall_ticks=15)
    # an operator pushing the base away as hard as the attraction pulls it in
    m.agents.append(Operator("Pusher", 3, leading="base", stream=lambda k: [-1, 0, 0, 0, 0, 0]))
    m.agent("IK").state = "pause"
    res = m.run(200)
    assert res.status == "local_minimum"
    pairs = [tuple(c["agents"]) for c in res.local_minimum["cancelling"]]
    assert ("Attraction", "Pusher") in pairs
    rep = local_minimum_report(res.log, 15)
    assert rep["cancelling"][0]["cosine"] < -0.99


def test_local_minimum_names_a_joint_limit():
    # wall, seeded start 13: the inverse kinematics drives the elbow into its limit and stalls
    res = build("wall", seed=13).run(600)
    assert res.status == "local_minimum"
    assert res.local_minimum["at_joint_limits"] == ["elbow"]
    assert res.local_minimum["cancelling"] == []


# ------------------------------------------------------------------ scenarios
def test_aircraft_trap_succeeds_from_the_bundled_start(aircraft):
    res = aircraft.run(400)
    assert res.status == "success", res.local_minimum
    c = res.log[-1]["criteria"]
    assert c["sight_length"] == 0.0 and c["gaze_angle"] <= c["cone_angle"]
    # independent checks: the sight segment by viz.sight_occluded, depth by the checker
    from manikin.scene.collision import CollisionChecker
    from manikin.scene.visibility import in_vision_cone, sight_occluded

    bb = aircraft.bb
    assert sight_occluded(bb.scene, bb.frames["eyes"].translation, bb.targets["gaze"]) == []
    assert in_vision_cone(bb.frames["eyes"], bb.targets["gaze"], bb.cone_angle)
    d = CollisionChecker(bb.model, bb.scene, self_collision=False).distances(bb.q, all_pairs=True)
    assert d.min() >= -1e-3
    lo, hi = bb.model.position_limits()
    assert np.all(bb.q >= lo - 1e-9) and np.all(bb.q <= hi + 1e-9)


def test_wall_scenario_brings_the_tool_to_the_hole():
    res = build("wall").run(600)
    assert res.status == "success", res.local_minimum
    c = res.log[-1]["criteria"]
    assert c["tool_distance"] <= 5e-3 and c["tool_axis_angle"] <= math.radians(2)


def test_cockpit_trap_carries_the_bottle_to_its_goal():
    m = build("cockpit_trap", operator=True)
    res = m.run(900)
    assert res.status == "success", res.local_minimum
    M = m.bb.object_pose
    goal = m.bb.scene.marker("bottle_goal")
    assert np.linalg.norm(M.translation - goal.translation) <= 0.02
    # the bottle never penetrated the bulkhead by more than 1 mm on the way
    assert min(r["criteria"]["object_min_distance"] for r in res.log) >= -1e-3
    # at the goal the bottle is not inside the manikin's body (hands and forearms excepted)
    assert res.log[-1]["criteria"]["bottle_body_min_distance"] >= -1e-3


def test_min_distance_between_two_moving_sets_against_coal_and_analytic():
    # two spheres of radius 0.1, centres 0.15 apart: φ = −0.05; the ignored pair is skipped
    a = Shape("bottle", coal.Sphere(0.1), pin.SE3(np.eye(3), np.zeros(3)), kind="sphere", bound=0.1)
    b = Shape("pelvis", coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([0.15, 0, 0])), bound=0.1)
    h = Shape("left_hand", coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([0.0, 0.1, 0])), bound=0.1)
    assert math.isclose(min_distance_between([a], [b, h], ignore=[("bottle", "*hand*")]), -0.05)
    assert math.isclose(min_distance_between([a], [b, h]), -0.1)
    b.placement = pin.SE3(np.eye(3), np.array([1.0, 0, 0]))  # far: beyond the broad phase
    assert min_distance_between([a], [b], reach=0.05) == math.inf


# ------------------------------------------------------------------ balance in a planner run
def _com_polygon_distance(m, q: np.ndarray) -> float:
    """Signed distance [m] of the CoM's floor projection to the support polygon's edges,
    recomputed here: pinocchio's CoM and cross products on the counter-clockwise hull."""
    from manikin.constraints.balance import Balance

    c = pin.centerOfMass(m.model, m.model.createData(), q)[:2]
    V = Balance(m, support="feet", margin=0.0).support_polygon(q)
    E = np.roll(V, -1, axis=0) - V
    d = (E[:, 0] * (c[1] - V[:, 1]) - E[:, 1] * (c[0] - V[:, 0])) / np.linalg.norm(E, axis=1)
    return float(d.min())


def test_aircraft_trap_with_balance_keeps_the_com_over_the_feet():
    m = build("aircraft_trap", balance=True)
    res = m.run(400)
    assert res.status == "success", res.local_minimum
    assert all("constraints" in r for r in res.log)
    model = m.bb.model
    d = [_com_polygon_distance(model, q) for q in res.q]
    assert min(d) >= -1e-3
    # the logged margin is the same quantity (to the unshrunk polygon)
    logged = [r["constraints"]["com_margin"] for r in res.log]
    assert np.allclose(logged, d[1:], atol=1e-9)
    s = summarise(m, res, "aircraft_trap")
    assert s["balance"]["min_com_margin_m"] == pytest.approx(min(d[1:]), abs=1e-9)
    assert s["balance"]["margin_m"] == 0.02


def test_reach_with_the_feet_on_the_floor_reports_the_shortfall():
    # a hand target 0.8 m ahead, below the floor in the hatch: the standing manikin (base held)
    # cannot reach it; the run ends in a local minimum that says what held it (the lumbar at
    # its limit; the balance rows, if any) and the summary gives the distance left
    m = build(
        "aircraft_trap",
        reach="right_palm",
        reach_target=np.array([0.80, -0.15, -0.15]),
        balance=True,
        stall_ticks=30,
    )
    res = m.run(300)
    assert res.status == "local_minimum"
    lm = res.local_minimum
    assert "held_by_balance" in lm and "infeasible" in lm
    s = summarise(m, res, "aircraft_trap")
    assert s["reach_shortfall_m"] > 0.05
    assert s["reach_shortfall_m"] == pytest.approx(res.log[-1]["criteria"]["hand_distance"])
    assert min(_com_polygon_distance(m.bb.model, q) for q in res.q) >= -1e-3


def test_local_minimum_report_names_the_balance_rows():
    rec = {"contributions": {}, "at_limits": []}
    log = [
        dict(rec, constraints={"balance_held": ["balance:edge2"], "conflicts": []}),
        dict(
            rec, constraints={"balance_held": ["balance:edge2", "balance:edge3"], "conflicts": []}
        ),
        dict(
            rec,
            constraints={"balance_held": [], "conflicts": [["balance:edge2", "contact:a|b"]]},
        ),
    ]
    lm = local_minimum_report(log, 3)
    assert lm["held_by_balance"] == {"balance:edge2": 2, "balance:edge3": 1}
    assert lm["infeasible"] == [["balance:edge2", "contact:a|b"]]
    assert "held_by_balance" not in local_minimum_report([rec], 1)  # no balance: no key


# ------------------------------------------------------------------ bad input
def test_bad_input_errors(aircraft, tmp_path):
    with pytest.raises(UnknownAgentError, match="Visual"):
        aircraft.set_rate("Visuals", 2)
    with pytest.raises(UnknownScenarioError, match="aircraft_trap"):
        build("aircraft")
    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(AgentRateError, match="positive integer"):
            aircraft.set_rate("Visual", bad)
    with pytest.raises(AgentRateError):
        check_rate("x", float("nan"))
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(NormalisationError, match="positive and finite"):
            aircraft.set_delta(pos=bad)
    with pytest.raises(MissingMarkerError, match="equipment"):
        build("aircraft_trap", scene="table")
    with pytest.raises(TargetOutsideSceneError, match="outside"):
        check_target_in_scene(load_scene("aircraft_trap"), np.array([50.0, 0, 0]), "target")
    out = tmp_path / "run"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        run_scenario("aircraft_trap", out=out)
    assert (out / "mine.txt").read_text() == "keep"
    assert all(issubclass(e, ManikinError) for e in (AgentRateError, OutputExistsError))
