"""The blackboard: the only medium between the agents (paper §II.B–C, Fig. 2).

Agents never call each other: each reads the blackboard and returns a
:class:`Contribution`; the master agent (:mod:`manikin.planning.master`) sums the
contributions of the agents whose turn it is, writes the result here and has the control step
realise it.

What the blackboard holds (the paper's symbols):

* ``scene``: obstacles, movable objects (the oxygen bottle) and markers;
* ``q``: the realised configuration of the manikin or robot (after the control step, with its
  joint limits and contacts);
* ``variables``: the variables the agents act on, each an array whose components are either
  translations [m] or rotations [rad] (``kinds``), normalised by Δ_pos resp. Δ_or:

  - ``base`` = x_m = (x_m, y_m, θ_m): the leading member (trunk of the manikin, base of the
    robot) on the floor;
  - ``head`` = q_b = (α_b, β_b, θ_b): the head–trunk joint (resp. the robot's wrist/camera);
  - ``bend``: the trunk flexion (lumbar joint) that takes what the head cannot do within its
    comfort range (an addition to the paper, needed when the target is far below the eyes);
  - ``object`` = (x, y, z, ω) increments of a carried object's pose (world translation and world
    rotation vector, R ← exp(ω) R);
  - ``arm`` = (q_1 … q_n): the robot's arm joints;

* ``targets``: named world targets (a gaze point, an object goal placement, a tool placement)
  and the operator's intermediate targets;
* the vision cone (apex at the eyes, axis y_s): half angle ε_c with its limits;
* ``delta_pos`` Δ_pos [m] and ``delta_or`` Δ_or [rad], and the ``tick`` counter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.planning.errors import NormalisationError

__all__ = ["Blackboard", "Contribution", "normalise", "check_delta", "VARIABLE_KINDS"]

#: Kinds of the components of each standard variable ("pos": translation [m], "or": rotation
#: [rad]).  ``arm`` is all rotations, of the robot's arm size.
VARIABLE_KINDS: dict[str, tuple[str, ...]] = {
    "base": ("pos", "pos", "or"),
    "head": ("or", "or", "or"),
    "bend": ("or",),
    "object": ("pos", "pos", "pos", "or", "or", "or"),
}


def check_delta(name: str, value: Any) -> float:
    """``value`` as a float > 0 and finite, else :class:`NormalisationError`."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise NormalisationError(
            f"{name} = {value!r} is not a number; give a positive step (m for Δ_pos, rad for Δ_or)."
        ) from exc
    if not (math.isfinite(v) and v > 0.0):
        raise NormalisationError(
            f"{name} = {value!r} must be positive and finite (m for Δ_pos, rad for Δ_or), e.g. "
            "delta_pos=0.01, delta_or=0.02."
        )
    return v


def normalise(
    delta: np.ndarray, kinds: tuple[str, ...], delta_pos: float, delta_or: float
) -> np.ndarray:
    """Normalise a raw displacement by Δ_pos (translations) and Δ_or (rotations), §III.A.

    The translation block d_p and the rotation block d_r are scaled separately,

        d_p ← d_p · min(1, Δ_pos / |d_p|),     d_r ← d_r · min(1, Δ_or / |d_r|),

    so a contribution never moves a variable by more than Δ_pos [m] or Δ_or [rad] per action:
    the actions are relative, not absolute (§II.D); close to its goal an agent's step shrinks to
    the remaining distance (no chattering).
    """
    d = np.array(delta, dtype=float).reshape(-1)
    out = d.copy()
    for kind, lim in (("pos", delta_pos), ("or", delta_or)):
        idx = [i for i, k in enumerate(kinds) if k == kind]
        if not idx:
            continue
        n = float(np.linalg.norm(d[idx]))
        if n > lim:
            out[idx] = d[idx] * (lim / n)
    return out


@dataclass
class Contribution:
    """What one agent returns when it acts.

    ``moves``: variable name → displacement (already normalised by Δ_pos / Δ_or);
    ``writes``: blackboard entries to set (e.g. the operator's next intermediate target, the
    cone angle); ``info``: scalar criteria the agent computed (logged).
    """

    agent: str
    moves: dict[str, np.ndarray] = field(default_factory=dict)
    writes: dict[str, Any] = field(default_factory=dict)
    info: dict[str, float] = field(default_factory=dict)


_MISSING = object()


@dataclass
class Blackboard:
    """The shared state of one planning run (see the module docstring)."""

    scene: Any
    model: Any
    q: np.ndarray
    variables: dict[str, np.ndarray]
    kinds: dict[str, tuple[str, ...]]
    targets: dict[str, Any] = field(default_factory=dict)
    intermediate: list[Any] = field(default_factory=list)
    delta_pos: float = 0.01
    delta_or: float = 0.02
    cone_angle: float = math.radians(5.0)
    cone_min: float = math.radians(5.0)
    cone_max: float = math.radians(20.0)
    tick: int = 0
    #: Realised frames (world placements) the agents read, refreshed by the master each tick.
    frames: dict[str, pin.SE3] = field(default_factory=dict)
    #: Carried object placement (world), when an object leads.
    object_pose: pin.SE3 | None = None
    #: Free-form values written by agents (``Contribution.writes``) and read by others.
    notes: dict[str, Any] = field(default_factory=dict)
    #: Values computed from the current state, keyed by their exact inputs (see :meth:`cached`);
    #: emptied by the master after each control step.
    cache: dict[Any, Any] = field(default_factory=dict, repr=False)

    def cached(self, key: Any, fn: Any) -> Any:
        """``fn()``, computed once per ``key`` until :attr:`cache` is emptied: the agents and
        the criteria of a tick share e.g. the sight segment's length.  ``key`` must hold every
        input of ``fn`` (e.g. the bytes of the points), so a cached value is never stale."""
        v = self.cache.get(key, _MISSING)
        if v is _MISSING:
            v = self.cache[key] = fn()
        return v

    def __post_init__(self) -> None:
        self.delta_pos = check_delta("delta_pos (Δ_pos)", self.delta_pos)
        self.delta_or = check_delta("delta_or (Δ_or)", self.delta_or)
        for k, v in self.variables.items():
            self.variables[k] = np.array(v, dtype=float).reshape(-1)
            if len(self.kinds[k]) != self.variables[k].size:
                raise NormalisationError(
                    f"variable {k!r} has {self.variables[k].size} components but "
                    f"{len(self.kinds[k])} kinds; give one 'pos' or 'or' per component."
                )

    def apply(self, name: str, delta: np.ndarray) -> None:
        """Add a (combined) displacement to variable ``name``.

        ``object`` increments move the carried object's placement: p ← p + δp,
        R ← exp(δω) R (world rotation vector).
        """
        d = np.asarray(delta, dtype=float)
        if name == "object" and self.object_pose is not None:
            M = self.object_pose
            self.object_pose = pin.SE3(pin.exp3(d[3:6]) @ M.rotation, M.translation + d[:3])
            return
        self.variables[name] = self.variables[name] + d

    def snapshot(self) -> dict[str, Any]:
        """Plain-Python copy of the state for the log (lists of floats)."""
        s: dict[str, Any] = {
            "tick": self.tick,
            "variables": {k: v.tolist() for k, v in self.variables.items()},
            "cone_angle": float(self.cone_angle),
            "delta_pos": float(self.delta_pos),
            "delta_or": float(self.delta_or),
        }
        if self.object_pose is not None:
            s["object"] = pin.SE3ToXYZQUAT(self.object_pose).tolist()
        return s
