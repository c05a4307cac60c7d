"""The floor of the capture volume as exact unilateral rows: every collision capsule above a plane.

A capsule (segment from a to b, radius ρ) lies above the plane z = z₀ exactly when both end
spheres do (its lowest point is at an end of its segment, or along the whole segment when it is
parallel to the plane), so the floor constraint of one capsule is the two rows

    φ_e = z(c_e) − ρ − z₀ ≥ 0,    J_e = e_zᵀ (J_v − [c_e]× J_ω)   (e = a, b),

with c_e the end centre in world coordinates and J_v, J_ω the WORLD joint Jacobian columns of
the capsule's joint support (``data.J``): ``dφ_e/dt = J_e v`` exactly.  A sphere gives one row.

Why not the capsule–box distance of the scene (coal): the distance of a capsule lying flat on the
floor is the *minimum* over its two ends, a non-smooth function whose witness point jumps from
heel to toe when the foot rocks; the stage linearises it at one end only, the other end sinks
during the step, and on the tennis serve this left the feet up to 2.0 mm in the floor (15 frames
above 1 mm).  Two rows per capsule remove that (see docs/mocap.md §4), and cost a handful of
multiply-adds instead of a narrow-phase distance query per pair.

Rows are named ``floor:<geometry>:a|b`` (``floor:<geometry>`` for a sphere).  A row is handed to
the stage when its gap is below ``activation_distance`` (m) now or after the free step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from manikin.constraints.stage import ConstraintRows
from manikin.errors import InvalidInputError

__all__ = ["FloorPlane"]


def _floor_rows_py(H, slot, local, radius, z0, Jw, mask, v_free, h, act, phi, Jz, keep):
    """φ (n,), rows Jz (n, nv) of every end sphere, keep (n,) bool; returns min φ.  World
    centre c = R l + p; J_z = J_v,z + c_y J_ω,x − c_x J_ω,y on the support (module docstring)."""
    n = slot.shape[0]
    nv = Jw.shape[1]
    mn = np.inf
    for i in range(n):
        s = slot[i]
        cx = (
            H[s, 0, 3]
            + H[s, 0, 0] * local[i, 0]
            + H[s, 0, 1] * local[i, 1]
            + H[s, 0, 2] * local[i, 2]
        )
        cy = (
            H[s, 1, 3]
            + H[s, 1, 0] * local[i, 0]
            + H[s, 1, 1] * local[i, 1]
            + H[s, 1, 2] * local[i, 2]
        )
        cz = (
            H[s, 2, 3]
            + H[s, 2, 0] * local[i, 0]
            + H[s, 2, 1] * local[i, 1]
            + H[s, 2, 2] * local[i, 2]
        )
        f = cz - radius[i] - z0
        phi[i] = f
        if f < mn:
            mn = f
        rate = 0.0
        for c in range(nv):
            if mask[i, c] != 0.0:
                jz = Jw[2, c] + cy * Jw[3, c] - cx * Jw[4, c]
            else:
                jz = 0.0
            Jz[i, c] = jz
            rate += jz * v_free[c]
        keep[i] = f < act or f + h * rate < act
    return mn


try:
    from numba import njit as _njit

    _floor_rows = _njit(cache=True)(_floor_rows_py)
except ImportError:  # pragma: no cover - the same loops in Python
    _floor_rows = _floor_rows_py


class FloorPlane:
    """Row provider (``rows(q, v_free, h)``) keeping the model's collision capsules and spheres
    above the plane ``z = z0`` (module docstring).  Needs ``model.collision_model``."""

    def __init__(self, model: Any, *, z0: float = 0.0, activation_distance: float = 0.03) -> None:
        import coal

        cm = getattr(model, "collision_model", None)
        if cm is None or not len(cm.geometryObjects):
            raise InvalidInputError(
                f"model {getattr(model, 'name', '?')!r} has no collision geometry; the floor "
                "needs its capsules (load a manikin, or pass floor=False)."
            )
        if not (np.isfinite(z0) and np.isfinite(activation_distance) and activation_distance >= 0):
            raise InvalidInputError(
                f"z0 must be finite and activation_distance ≥ 0 (m), got {z0!r}, "
                f"{activation_distance!r}."
            )
        pm = model.model
        self.model = model
        self.pm = pm
        self.z0 = float(z0)
        self.activation_distance = float(activation_distance)
        joints, local, radius, names = [], [], [], []
        for g in cm.geometryObjects:
            geo = g.geometry
            if isinstance(geo, coal.Capsule):
                hl = float(geo.halfLength)
                for tag, s in (("a", -1.0), ("b", 1.0)):
                    joints.append(g.parentJoint)
                    local.append(g.placement.act(np.array([0.0, 0.0, s * hl])))
                    radius.append(float(geo.radius))
                    names.append(f"floor:{g.name}:{tag}")
            elif isinstance(geo, coal.Sphere):
                joints.append(g.parentJoint)
                local.append(g.placement.translation.copy())
                radius.append(float(geo.radius))
                names.append(f"floor:{g.name}")
        if not names:
            raise InvalidInputError(
                f"model {model.name!r} has no capsule or sphere collision geometry; FloorPlane "
                "handles those two shapes only (use the scene's floor box instead)."
            )
        self.joint = np.array(joints, dtype=np.int64)
        self.local = np.array(local, dtype=float)
        self.radius = np.array(radius, dtype=float)
        self.names = names
        mask = np.zeros((len(names), pm.nv))
        for i, j in enumerate(joints):
            for s in pm.supports[j]:
                if s == 0:
                    continue
                jm = pm.joints[s]
                mask[i, jm.idx_v : jm.idx_v + jm.nv] = 1.0
        self.mask = mask
        self.data = pm.createData()
        self._uj = np.unique(self.joint)
        self._uj_list = self._uj.tolist()
        self._slot = np.searchsorted(self._uj, self.joint)
        self._H = np.zeros((self._uj.size, 4, 4))
        self._group: Any = None
        n = len(names)
        self._phi = np.zeros(n)
        self._Jz = np.zeros((n, pm.nv))
        self._keep = np.zeros(n, dtype=np.bool_)

    def share(self, group: Any) -> None:
        """Read the kinematics of a :class:`~manikin.inputs.mocap.tracking.ClusterGroup`'s last
        evaluation (its joint placements ``H`` and the control step's ``data.J``) when it was at
        the same q, instead of computing them again.  Register before the group's ports."""
        self._group = group
        self._slot_g = np.array(group.add_joints(self._uj_list), dtype=np.int64)[self._slot]

    def _kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """(H, slot, data) at q: the shared group's if it was evaluated at q, else our own."""
        g = self._group
        if g is not None and g._data is not None and np.array_equal(g._q, q):
            return g.H, self._slot_g, g._data
        pin.computeJointJacobians(self.pm, self.data, q)
        self._placements(self.data)
        return self._H, self._slot, self.data

    def points(self, q: np.ndarray) -> np.ndarray:
        """World end centres (n, 3) [m] at q (forward kinematics in the provider's own data)."""
        pin.forwardKinematics(self.pm, self.data, q)
        return self._points(self.data)

    def _points(self, data: Any) -> np.ndarray:
        self._placements(data)
        Hn = self._H[self._slot]
        return np.einsum("nab,nb->na", Hn[:, :3, :3], self.local) + Hn[:, :3, 3]

    def _placements(self, data: Any) -> None:
        oMi = data.oMi.tolist()  # one boost call; per-element access costs ~1 µs per joint
        H = self._H
        for s, j in enumerate(self._uj_list):
            H[s] = oMi[j].np

    def gaps(self, q: np.ndarray) -> np.ndarray:
        """φ per end sphere (n,) [m]: height above the plane minus the radius."""
        return self.points(q)[:, 2] - self.radius - self.z0

    def rows(self, q: np.ndarray, v_free: np.ndarray, h: float) -> ConstraintRows:
        """Rows of the end spheres within the activation distance now or after the free step."""
        H, slot, data = self._kinematics(q)
        phi, Jz, keep = self._phi, self._Jz, self._keep
        mn = _floor_rows(
            H, slot, self.local, self.radius, self.z0, data.J, self.mask,
            np.asarray(v_free, dtype=float), float(h), self.activation_distance, phi, Jz, keep,
        )  # fmt: skip
        idx = np.flatnonzero(keep)
        names = self.names
        return ConstraintRows(Jz[idx], phi[idx], [names[i] for i in idx.tolist()], float(mn))
