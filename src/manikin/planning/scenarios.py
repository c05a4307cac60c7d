"""The paper's three scenarios, built on the bundled scenes (any scene file with the same markers
works the same way).

* ``aircraft_trap`` (Fig. 10–11): the manikin must see the equipment under the hatch; agents
  Repulsion, Visual and Cone at rate 1.  Success: sight segment free, target inside the vision
  cone, head inside its ergonomic ranges, no penetration deeper than 1 mm.
* ``cockpit_trap`` (Fig. 4–5): the manikin carries the oxygen bottle (the leading object) from
  ``bottle_start`` through the hatch to ``bottle_goal``; rates Collision 1, Attraction 3,
  Operator 9, Manikin 9.  Success: bottle within 2 cm and 3° of its goal, no penetration of the
  bottle or the manikin deeper than 1 mm into the scene, nor of the bottle into the manikin's
  body (its hands and forearms, which hold it, excepted; criterion
  ``bottle_body_min_distance``, logged every tick).
* ``wall`` (Fig. 6): the mobile arm's base is attracted toward the wall so that its tool reaches
  the ``hole`` on the hole's axis; repulsion and inverse kinematics agents.  Success: tool within
  5 mm of the hole, tool axis within 2° of the hole's axis, no penetration deeper than 1 mm.

:func:`build` returns a ready :class:`~manikin.planning.master.Master`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.planning.agents import (
    ArmIK,
    Attraction,
    Follower,
    HeadOrientation,
    ObjectAttraction,
    ObjectRepulsion,
    Operator,
    Repulsion,
    Visibility,
    cached_sight_length,
    cached_vision_errors,
)
from manikin.planning.blackboard import VARIABLE_KINDS, Blackboard
from manikin.planning.criteria import Shape, ShapeSet, min_distance_between, obstacle_shapes
from manikin.planning.errors import (
    MissingMarkerError,
    PlanningError,
    TargetOutsideSceneError,
    UnknownScenarioError,
)
from manikin.planning.master import Master, Realiser, body_shapes

__all__ = ["SCENARIOS", "build", "random_start", "check_target_in_scene", "Scenario"]

PENETRATION_TOL = 1e-3  # m


@dataclass
class Scenario:
    """A registered scenario: its scene, model, the markers it needs and its builder."""

    name: str
    scene: str
    model: str
    markers: tuple[str, ...]
    movables: tuple[str, ...]
    builder: Callable[..., Master]
    description: str


def check_target_in_scene(scene: Any, point: np.ndarray, what: str, margin: float = 1.0) -> None:
    """:class:`TargetOutsideSceneError` when ``point`` lies outside the scene's obstacles'
    bounding box grown by ``margin`` [m]."""
    pts = []
    for o in (*scene.obstacles, *scene.movables):
        if o.shape in ("halfspace", "plane"):
            continue
        pts.append(o.placement.translation)
    for M in scene.markers.values():
        pts.append(M.translation)
    if not pts:
        return
    P = np.array(pts)
    lo, hi = P.min(axis=0) - margin, P.max(axis=0) + margin
    p = np.asarray(point, float)
    if not (np.all(np.isfinite(p)) and np.all(p >= lo) and np.all(p <= hi)):
        raise TargetOutsideSceneError(
            f"{what} {np.round(p, 3).tolist()} lies outside scene {scene.name!r} (its objects "
            f"span {np.round(lo + margin, 2).tolist()} .. {np.round(hi - margin, 2).tolist()} m, "
            f"accepted up to {margin} m beyond); give a target inside the scene."
        )


def _need(scene: Any, scenario: str, markers: tuple[str, ...], movables: tuple[str, ...]) -> None:
    for m in markers:
        if m not in scene.markers:
            raise MissingMarkerError(
                f"scenario {scenario!r} needs marker {m!r} in scene {scene.name!r}, which has "
                f"{sorted(scene.markers)}; add a [[marker]] named {m!r} to the scene file."
            )
    names = [o.name for o in scene.movables]
    for m in movables:
        if m not in names:
            raise MissingMarkerError(
                f"scenario {scenario!r} needs the movable {m!r} in scene {scene.name!r}, which "
                f"has movables {names}; add a [[movable]] named {m!r} to the scene file."
            )


def _head_limits(model: Any) -> dict[str, tuple[float, float]]:
    r = model.joint_ranges()
    return {
        "alpha": tuple(r["head_alpha"]),
        "beta": tuple(r["head_beta"]),
        "theta": tuple(r["head_theta"]),
    }


def _qi(model: Any, joint: str) -> int:
    return int(model.model.idx_qs[model.joint_id(joint)])


def _manikin_blackboard(
    scene: Any,
    model: Any,
    start: np.ndarray | None,
    targets: dict[str, Any],
    delta_pos: float,
    delta_or: float,
    *,
    carried: bool = False,
) -> tuple[Blackboard, np.ndarray, tuple[list[int], list[int], list[int]]]:
    """The manikin's blackboard (aircraft and cockpit traps): the start q0 (neutral, the base
    at ``start`` = (x_m, y_m, θ_m) if given), the variables base, head (α_b, β_b, θ_b) and bend
    (lumbar flexion), plus the carried object's pose kind with ``carried``; the head and bend
    ranges in its notes.  Returns (bb, q0, (base, head, bend) configuration indices)."""
    q0 = model.neutral()
    if start is not None:
        q0[:3] = start
    ib, ih, il = (
        [0, 1, 2],
        [_qi(model, j) for j in ("head_alpha", "head_beta", "head_theta")],
        [_qi(model, "lumbar_flexion")],
    )
    variables = {"base": q0[ib], "head": q0[ih], "bend": q0[il]}
    kinds = {k: VARIABLE_KINDS[k] for k in variables}
    if carried:
        kinds["object"] = VARIABLE_KINDS["object"]
    bb = Blackboard(
        scene,
        model,
        q0.copy(),
        variables,
        kinds,
        targets=targets,
        delta_pos=delta_pos,
        delta_or=delta_or,
    )
    bb.notes["head_limits"] = _head_limits(model)
    bb.notes["bend_limits"] = tuple(model.joint_ranges()["lumbar_flexion"])
    return bb, q0, (ib, ih, il)


def _body_refresh(model: Any, obstacles: list[Shape], frames: tuple[str, ...]):
    data = model.create_data()
    gdata = model.create_collision_data()
    state: dict[str, Any] = {"shapes": None}
    fids = {f: model.frame_id(f) for f in frames}

    def refresh(bb: Blackboard) -> None:
        bb.cache.clear()  # a new state: nothing computed from the old one is kept
        state["shapes"] = body_shapes(model, data, gdata, bb.q, state["shapes"])
        bb.notes["body"] = state["shapes"]
        bb.notes["data"] = data
        bb.notes["obstacles"] = obstacles
        for f, i in fids.items():
            bb.frames[f] = pin.SE3(data.oMf[i])

    return refresh


def random_start(scenario: str, seed: int) -> np.ndarray:
    """A seeded random start (x_m, y_m, θ_m) of the leading member for ``scenario``.

    aircraft_trap: on the floor panel, the base at least 0.35 m outside the hatch opening;
    cockpit_trap: behind the bulkhead, x ∈ [−0.6, 0.1], y ∈ [−0.6, 0.6]; wall: x ∈ [−1.2, −0.2],
    y ∈ [−0.8, 0.8]; θ uniform in [−π, π] (cockpit: [−π/2, π/2]).
    """
    rng = np.random.default_rng(int(seed))
    if scenario == "aircraft_trap":
        while True:
            x, y = rng.uniform(-0.5, 1.5), rng.uniform(-0.85, 0.85)
            gx = max(0.30 - x, 0.0, x - 0.80)
            gy = max(abs(y) - 0.30, 0.0)
            if math.hypot(gx, gy) >= 0.35:
                return np.array([x, y, rng.uniform(-math.pi, math.pi)])
    if scenario == "cockpit_trap":
        return np.array(
            [rng.uniform(-0.6, 0.1), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi / 2, math.pi / 2)]
        )
    if scenario == "wall":
        return np.array(
            [rng.uniform(-1.2, -0.2), rng.uniform(-0.8, 0.8), rng.uniform(-math.pi, math.pi)]
        )
    raise UnknownScenarioError(f"unknown scenario {scenario!r}; known: {sorted(SCENARIOS)}.")


# ------------------------------------------------------------------------------ aircraft
#: A reaching hand succeeds within this distance of its target [m].
REACH_TOL = 0.02


def _reach_and_balance(
    model: Any, reach: str | None, target: np.ndarray, balance: bool, margin: float
) -> tuple[dict | None, Any, Any]:
    """The hand port of a reach (``reach``: a hand frame, pulled to ``target`` by a Position
    port), the :class:`~manikin.constraints.balance.Balance` row provider of the control step
    (``balance``; support: the sole corners of both feet, which stand with the trunk, shrunk
    by ``margin`` [m]), and a Balance used to measure the CoM margin (with or without the
    rows)."""
    if reach is not None:
        try:
            model.frame_id(reach)
        except Exception as exc:
            raise PlanningError(
                f"reach frame {reach!r} is not a frame of {model.name!r}; give a hand frame "
                "such as 'right_palm'."
            ) from exc
    hands = {reach: (lambda bb: target)} if reach is not None else None
    if not balance and reach is None:
        return hands, None, None
    from manikin.constraints.balance import Balance

    bal = Balance(model, support="feet", margin=margin) if balance else None
    com = bal if bal is not None else Balance(model, support="feet", margin=margin)
    return hands, bal, com


def _aircraft(
    scene: Any,
    model: Any,
    *,
    start: np.ndarray | None,
    operator: bool,
    criterion: str = "depth",
    delta_pos: float = 0.01,
    delta_or: float = 0.03,
    stall_ticks: int = 80,
    reach: str | None = None,
    reach_target: np.ndarray | None = None,
    balance: bool = False,
    balance_margin: float = 0.02,
) -> Master:
    target = np.array(scene.marker("equipment").translation)
    hand_target = target if reach_target is None else np.asarray(reach_target, float)
    if reach is not None:
        check_target_in_scene(scene, hand_target, "reach target")
    check_target_in_scene(scene, target, "gaze target 'equipment'")
    obstacles = obstacle_shapes(scene)
    bb, q0, (ib, ih, il) = _manikin_blackboard(
        scene, model, start, {"gaze": target}, delta_pos, delta_or
    )
    ignore = [("*foot*", "panel_*")]
    agents: list[Any] = [
        Repulsion("Repulsion", 1, criterion=criterion, ignore=ignore),
        Visibility("Visual", 1),
        HeadOrientation("Cone", 1),
    ]
    if reach is not None:
        # a reach with the feet on the floor: the manikin stands where it starts, looks at
        # the hand's target, bends; the hand is pulled there by its port
        bb.targets["gaze"] = hand_target
        agents = [HeadOrientation("Cone", 1, trunk=False)]
    if operator:
        # the operator's intermediate target: a stand point beside the hatch, on the side the
        # manikin starts from (then the attraction agent brings the trunk there)
        hatch = scene.marker("hatch").translation
        cands = [
            hatch + np.array(d) for d in ([-0.55, 0, 0], [0.55, 0, 0], [0, 0.6, 0], [0, -0.6, 0])
        ]
        p = min(cands, key=lambda c: float(np.linalg.norm(c[:2] - q0[:2])))
        bb.targets["place"] = None  # no final place: once there, the trunk is free again
        agents += [
            Attraction("Attraction", 3, target="place", orient=False),
            Operator(
                "Operator", 9, leading="base", waypoints=[p], target_key="place", tolerance=0.15
            ),
        ]
    hands, bal, com = _reach_and_balance(model, reach, hand_target, balance, balance_margin)
    realiser = Realiser(
        model,
        scene,
        q0,
        {"base": ib, "head": ih, "bend": il},
        hands=hands,
        balance=bal,
        # the feet stand on the floor: the base's target is not read back, so the hand port
        # displaces the base only as far as its posture spring gives (it cannot drag it along)
        hold=("base",) if reach is not None else (),
    )
    refresh = _body_refresh(model, obstacles, ("eyes", *(hands or {})))
    crit_set = ShapeSet(obstacles, margin=0.0)
    lim = bb.notes["head_limits"]

    def criteria(bb: Blackboard) -> dict[str, float]:
        eyes = bb.frames["eyes"]
        _, _, ang = cached_vision_errors(bb, eyes, target)
        a, b, t = bb.variables["head"]
        inside = all(
            lo - 1e-9 <= v <= hi + 1e-9
            for v, (lo, hi) in zip(
                (a, b, t), (lim["alpha"], lim["beta"], lim["theta"]), strict=True
            )
        )
        extra = {}
        if com is not None:
            extra["com_margin"] = com.com_margin(bb.q)
        if reach is not None:
            extra["hand_distance"] = float(
                np.linalg.norm(bb.frames[reach].translation - hand_target)
            )
        return extra | {
            "sight_length": cached_sight_length(bb, obstacles, eyes.translation, target),
            "gaze_angle": ang,
            "cone_angle": bb.cone_angle,
            "head_dispersion": float(np.linalg.norm([a, b, t])),
            "head_in_range": float(inside),
            "min_distance": min(0.0, crit_set.min_distance(bb.notes["body"], reach=0.002)),
            "x_m": bb.variables["base"][0],
            "y_m": bb.variables["base"][1],
        }

    def success(bb: Blackboard, c: dict[str, float]) -> bool:
        return (
            c["sight_length"] <= 0.0
            and c["gaze_angle"] <= c["cone_angle"]
            and c["head_in_range"] == 1.0
            and c["min_distance"] >= -PENETRATION_TOL
            and c.get("hand_distance", 0.0) <= REACH_TOL
        )

    def cost(bb: Blackboard, c: dict[str, float]) -> float:
        return (
            c["sight_length"]
            + c["gaze_angle"]
            + max(0.0, -c["min_distance"])
            + c.get("hand_distance", 0.0)
        )

    return Master(
        bb,
        agents,
        realiser,
        criteria=criteria,
        success=success,
        cost=cost,
        stall_ticks=stall_ticks,
        refresh=refresh,
    )


# ------------------------------------------------------------------------------ cockpit
#: Grasp points on the bottle axis (local z, m), right and left hand.
GRASP_Z = {"right_palm": -0.27, "left_palm": -0.10}
#: Body shapes allowed to touch the carried bottle (the hands that hold it).
BOTTLE_BODY_IGNORE = (("oxygen_bottle", "*hand*"), ("oxygen_bottle", "*forearm*"))


def _cockpit(
    scene: Any,
    model: Any,
    *,
    start: np.ndarray | None,
    operator: bool,
    criterion: str = "depth",
    delta_pos: float = 0.02,
    delta_or: float = 0.05,
    stall_ticks: int = 150,
) -> Master:
    start_M = scene.marker("bottle_start")
    goal = scene.marker("bottle_goal")
    check_target_in_scene(scene, goal.translation, "bottle goal 'bottle_goal'")
    bottle = scene.obstacle("oxygen_bottle")
    obstacles = obstacle_shapes(scene)
    bb, q0, (ib, ih, il) = _manikin_blackboard(
        scene,
        model,
        start,
        {"object_goal": goal, "gaze": goal.translation.copy()},
        delta_pos,
        delta_or,
        carried=True,
    )
    bb.object_pose = pin.SE3(start_M)
    oshape = Shape(
        "oxygen_bottle",
        bottle.geometry(),
        bb.object_pose,
        kind="cylinder",
        radius=float(bottle.params["radius"]),
        half_length=0.5 * float(bottle.params["length"]),
        bound=float(bottle.params["radius"]) + 0.5 * float(bottle.params["length"]),
    )
    agents: list[Any] = [
        ObjectRepulsion("Collision", 1, criterion=criterion),
        Repulsion("Repulsion", 1, criterion=criterion),
        ObjectAttraction("Attraction", 3, target="object_goal"),
        Follower("Manikin", 9, standoff=0.45),
        HeadOrientation("Cone", 3),
    ]
    if operator:
        hatch = scene.marker("hatch")
        pre = pin.SE3(goal.rotation, hatch.translation - np.array([0.40, 0.0, 0.0]))
        agents.append(
            Operator(
                "Operator",
                9,
                leading="object",
                waypoints=[pre],
                target_key="object_goal",
                tolerance=0.03,
                angle_tolerance=0.1,
            )
        )
    base_refresh = _body_refresh(model, obstacles, ("eyes",))

    def grasp(bb: Blackboard, z: float) -> np.ndarray:
        M = bb.object_pose
        return M.translation + M.rotation[:, 2] * z

    def refresh(bb: Blackboard) -> None:
        base_refresh(bb)
        oshape.placement = bb.object_pose
        bb.notes["object_shape"] = oshape
        c = 0.5 * (grasp(bb, GRASP_Z["right_palm"]) + grasp(bb, GRASP_Z["left_palm"]))
        bb.notes["grasp_centre"] = c
        bb.targets["gaze"] = bb.object_pose.translation.copy()

    hands = {f: (lambda bb, z=z: grasp(bb, z)) for f, z in GRASP_Z.items()}
    realiser = Realiser(model, scene, q0, {"base": ib, "head": ih, "bend": il}, hands=hands)
    body_set = ShapeSet(obstacles, margin=0.0)
    data = model.create_data()

    def criteria(bb: Blackboard) -> dict[str, float]:
        M = bb.object_pose
        dp = float(np.linalg.norm(goal.translation - M.translation))
        da = float(np.linalg.norm(pin.log3(goal.rotation @ M.rotation.T)))
        pin.framesForwardKinematics(model.model, data, bb.q)
        ge = max(
            float(np.linalg.norm(data.oMf[model.frame_id(f)].translation - grasp(bb, z)))
            for f, z in GRASP_Z.items()
        )
        return {
            "object_distance": dp,
            "object_angle": da,
            "object_min_distance": min(0.0, body_set.min_distance([oshape], reach=0.002)),
            "bottle_body_min_distance": min(
                0.0,
                min_distance_between(
                    [oshape], bb.notes["body"], ignore=BOTTLE_BODY_IGNORE, reach=0.002
                ),
            ),
            "min_distance": min(0.0, body_set.min_distance(bb.notes["body"], reach=0.002)),
            "grasp_error": ge,
            "head_dispersion": float(np.linalg.norm(bb.variables["head"])),
            "x_m": bb.variables["base"][0],
            "y_m": bb.variables["base"][1],
        }

    def success(bb: Blackboard, c: dict[str, float]) -> bool:
        return (
            c["object_distance"] <= 0.02
            and c["object_angle"] <= math.radians(3.0)
            and c["object_min_distance"] >= -PENETRATION_TOL
            and c["bottle_body_min_distance"] >= -PENETRATION_TOL
            and c["min_distance"] >= -PENETRATION_TOL
        )

    def cost(bb: Blackboard, c: dict[str, float]) -> float:
        return c["object_distance"] + 0.3 * c["object_angle"]

    m = Master(
        bb,
        agents,
        realiser,
        criteria=criteria,
        success=success,
        cost=cost,
        stall_ticks=stall_ticks,
        refresh=refresh,
    )
    return m


# ------------------------------------------------------------------------------ wall
def _wall(
    scene: Any,
    model: Any,
    *,
    start: np.ndarray | None,
    operator: bool,
    criterion: str = "depth",
    delta_pos: float = 0.01,
    delta_or: float = 0.03,
    stall_ticks: int = 80,
) -> Master:
    hole = scene.marker("hole")
    check_target_in_scene(scene, hole.translation, "tool target 'hole'")
    obstacles = obstacle_shapes(scene)
    q0 = model.neutral()
    # a working aspect: shoulder lifted, elbow bent (the posture the IK keeps)
    for j, v in (("shoulder_lift", 0.3), ("elbow", -0.6), ("wrist_pitch", 0.3)):
        q0[_qi(model, j)] = v
    q0[:3] = (-0.6, 0.0, 0.0) if start is None else start  # bundled start: 1.15 m from the wall
    ib = [0, 1, 2]
    ia = [
        _qi(model, j)
        for j in (
            "shoulder_pan",
            "shoulder_lift",
            "upper_arm_roll",
            "elbow",
            "forearm_roll",
            "wrist_pitch",
            "wrist_roll",
        )
    ]
    variables = {"base": q0[ib], "arm": q0[ia]}
    kinds = {"base": VARIABLE_KINDS["base"], "arm": ("or",) * len(ia)}
    bb = Blackboard(
        scene,
        model,
        q0.copy(),
        variables,
        kinds,
        targets={"place": hole.translation.copy(), "tool": hole},
        delta_pos=delta_pos,
        delta_or=delta_or,
    )
    bb.notes["arm_idx"] = ia
    agents: list[Any] = [
        Repulsion("Repulsion", 1, criterion=criterion, ignore=[("flange*", "wall")]),
        Attraction("Attraction", 3, target="place", standoff=0.55),
        ArmIK("IK", 1, target="tool", frame="tool"),
    ]
    if operator:
        agents.append(Operator("Operator", 9, leading="base"))
    realiser = Realiser(model, scene, q0, {"base": ib, "arm": ia}, K_hold=0.0)
    refresh = _body_refresh(model, obstacles, ("tool", "camera"))
    body_set = ShapeSet(obstacles, margin=0.0)

    def criteria(bb: Blackboard) -> dict[str, float]:
        T = bb.frames["tool"]
        ep = float(np.linalg.norm(T.translation - hole.translation))
        ca = float(np.clip(T.rotation[:, 0] @ hole.rotation[:, 0], -1.0, 1.0))
        return {
            "tool_distance": ep,
            "tool_axis_angle": math.acos(ca),
            "min_distance": min(0.0, body_set.min_distance(bb.notes["body"], reach=0.002)),
            "x_m": bb.variables["base"][0],
            "y_m": bb.variables["base"][1],
        }

    def success(bb: Blackboard, c: dict[str, float]) -> bool:
        return (
            c["tool_distance"] <= 5e-3
            and c["tool_axis_angle"] <= math.radians(2.0)
            and c["min_distance"] >= -PENETRATION_TOL
        )

    def cost(bb: Blackboard, c: dict[str, float]) -> float:
        return c["tool_distance"] + 0.1 * c["tool_axis_angle"]

    return Master(
        bb,
        agents,
        realiser,
        criteria=criteria,
        success=success,
        cost=cost,
        stall_ticks=stall_ticks,
        refresh=refresh,
    )


SCENARIOS: dict[str, Scenario] = {
    "aircraft_trap": Scenario(
        "aircraft_trap",
        "aircraft_trap",
        "manikin_m50",
        ("equipment", "hatch"),
        (),
        _aircraft,
        "see the equipment under the hatch (Fig. 10-11)",
    ),
    "cockpit_trap": Scenario(
        "cockpit_trap",
        "cockpit_trap",
        "manikin_m50",
        ("bottle_start", "bottle_goal", "hatch"),
        ("oxygen_bottle",),
        _cockpit,
        "carry the oxygen bottle through the hatch (Fig. 5)",
    ),
    "wall": Scenario(
        "wall",
        "wall",
        "mobile_arm",
        ("hole",),
        (),
        _wall,
        "bring the mobile arm's tool to the hole (Fig. 6)",
    ),
}


def build(
    name: str,
    *,
    scene: Any = None,
    model: Any = None,
    seed: int | None = None,
    start: np.ndarray | None = None,
    operator: bool = False,
    **options: Any,
) -> Master:
    """The :class:`Master` of scenario ``name``, ready to run.

    ``scene``: a :class:`~manikin.scene.description.Scene` or a scene name/path (default the
    scenario's
    bundled scene); ``model``: a model or model name; ``seed``: a random start
    (:func:`random_start`) instead of the bundled start, unless ``start`` (x_m, y_m, θ_m) is
    given; ``operator``: add the scripted operator with its intermediate targets; ``options``:
    ``criterion``, ``delta_pos``, ``delta_or``, ``stall_ticks``.
    """
    from manikin.model.loading import Model, load_model
    from manikin.scene.description import Scene, load_scene

    if name not in SCENARIOS:
        import difflib

        close = difflib.get_close_matches(str(name), list(SCENARIOS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UnknownScenarioError(
            f"unknown scenario {name!r}.{hint} Known scenarios: {sorted(SCENARIOS)}."
        )
    sc = SCENARIOS[name]
    scene = (
        load_scene(sc.scene if scene is None else scene) if not isinstance(scene, Scene) else scene
    )
    _need(scene, name, sc.markers, sc.movables)
    model = model if isinstance(model, Model) else load_model(model or sc.model)
    if start is None and seed is not None:
        start = random_start(name, seed)
    return sc.builder(scene, model, start=start, operator=operator, **options)
