"""Signed distances, witness points and normal Jacobians between a robot, itself and a scene.

For every candidate pair k of convex shapes (a, b), coal gives the signed distance φ_k (negative
when penetrating: minus the penetration depth found by EPA), witness points p_a ∈ a and p_b ∈ b in
world coordinates and a unit normal n_k from a to b, with

    p_b − p_a = φ_k n_k      (separated and penetrating alike).

The time derivative of φ_k is, for strictly convex features (unique witnesses),

    dφ_k/dt = n_kᵀ (v_b(p_b) − v_a(p_a)) = [n_kᵀ (J_b(p_b) − J_a(p_a))] v,

where J_x(p) is the 3 × nv translational Jacobian, with world-aligned axes
(``pin.LOCAL_WORLD_ALIGNED``), of the point p attached to the body that carries geometry x
(zero for static scene obstacles).  :meth:`CollisionChecker.normal_jacobian` returns these rows.

Candidate pairs are robot–scene pairs (every robot collision geometry against every scene
obstacle) and self-collision pairs (those registered in ``model.collision_model``, i.e. after
adjacency and SRDF filtering), optionally restricted by a ``pairs`` filter.

Broad phase: each robot geometry is bounded by a sphere (centre and radius from coal's local
AABB) and each obstacle by its oriented local AABB (a halfspace or plane by itself).  Per
configuration the spheres move with their joints; a pair whose *lower bound* on the distance
(centre distance minus radii; sphere to oriented box; sphere to halfspace) exceeds the activation
distance is skipped without calling coal; for a self pair of two capsules the bound is the exact
distance of their axis segments minus the radii (minus 1e-6 m), far tighter than the spheres.
This is safe: for a separated pair the bound never
exceeds the true distance, and a penetrating pair has intersecting bounding volumes, hence a
bound ≤ 0 ≤ activation distance.  (For penetrating pairs the bound is not a bound on the EPA
depth, so the activation distance must be ≥ 0.)  Remaining pairs go through coal's GJK/EPA
narrow phase one by one; points and normals are read back only for pairs that are reported.

Units: metres, seconds; v is the tangent-space velocity of size nv.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from manikin.errors import InvalidInputError, ManikinError
from manikin.model.loading import Model
from manikin.scene.description import Obstacle, Scene, convex_hull

__all__ = ["CollisionChecker", "Distances"]


@dataclass
class Distances:
    """Results of :meth:`CollisionChecker.distances`, one row per reported pair (n rows).

    ``distance`` (n,) signed distances [m] (negative when penetrating); ``point_a``, ``point_b``
    (n, 3) world witness points; ``normal`` (n, 3) unit normals from a to b; ``geom_a``,
    ``geom_b`` geometry indices in :attr:`CollisionChecker.geometry_model`; ``joint_a``,
    ``joint_b`` their parent joints (0 for static scene obstacles); ``pair`` the indices into
    :attr:`CollisionChecker.pair_names`; ``q`` the configuration they were computed at.
    """

    names: list[str]
    distance: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    geom_a: np.ndarray
    geom_b: np.ndarray
    joint_a: np.ndarray
    joint_b: np.ndarray
    pair: np.ndarray
    q: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.names)

    def min(self) -> float:
        """Smallest signed distance [m]; ``inf`` when no pair is reported."""
        return float(self.distance.min()) if len(self.distance) else float("inf")

    def argmin(self) -> int:
        """Row of the smallest distance (``-1`` when empty)."""
        return int(np.argmin(self.distance)) if len(self.distance) else -1

    def as_dict(self) -> dict[str, float]:
        """``{"geomA|geomB": distance}``."""
        return {n: float(d) for n, d in zip(self.names, self.distance, strict=True)}


class CollisionChecker:
    """Robot–scene and self-collision distance queries for one model (and optional scene).

    Parameters
    ----------
    model:
        The robot or manikin; its ``collision_model`` supplies the robot geometries and the
        self-collision pairs.
    scene:
        Static obstacles to check against (movables are not included).
    self_collision:
        Include the self-collision pairs registered in ``model.collision_model``.
    activation_distance:
        Default distance [m] under which a pair is reported by :meth:`distances`.
    pairs:
        Optional filter: a list of ``(pattern_a, pattern_b)`` shell-style patterns
        (``fnmatch``) on geometry / obstacle names; a candidate pair is kept when its two names
        match the two patterns in either order.
    convexify_meshes:
        Replace robot mesh (BVH) geometries by their convex hulls, so that penetration gives a
        negative distance (coal gives no signed distance for triangle soups).
    """

    def __init__(
        self,
        model: Model,
        scene: Scene | None = None,
        *,
        self_collision: bool = True,
        activation_distance: float = 0.05,
        pairs: list[tuple[str, str]] | None = None,
        convexify_meshes: bool = True,
    ) -> None:
        _check_distance(activation_distance, "activation_distance")
        if not isinstance(model, Model):
            raise InvalidInputError(
                f"CollisionChecker needs a manikin.Model, got {type(model).__name__}; "
                "load one with manikin.load_model."
            )
        if scene is not None and not isinstance(scene, Scene):
            raise InvalidInputError(
                f"CollisionChecker needs a manikin.scene.description.Scene or None, got "
                f"{type(scene).__name__}; load one with manikin.scene.description.load_scene."
            )
        self.model = model
        self.scene = scene
        self.activation_distance = float(activation_distance)
        pm = model.model
        self._pm = pm
        self._data = pm.createData()

        src = model.collision_model
        self.n_robot = len(src.geometryObjects)
        obstacles = list(scene.obstacles) if scene is not None else []
        gm = _robot_and_obstacle_geometries(src, obstacles, convexify_meshes)
        self.geometry_model = gm
        names = [go.name for go in gm.geometryObjects]

        cand: list[tuple[int, int]] = []
        if self_collision:
            cand += [(int(cp.first), int(cp.second)) for cp in src.collisionPairs]
        cand += [(i, self.n_robot + k) for i in range(self.n_robot) for k in range(len(obstacles))]
        if pairs is not None:
            cand = _filter_pairs(cand, names, pairs)
        for a, b in cand:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        self._pairs = np.array(cand, dtype=int).reshape(-1, 2)
        self._names = [f"{names[a]}|{names[b]}" for a, b in cand]
        self.geometry_data = pin.GeometryData(gm)
        for req in self.geometry_data.distanceRequests:
            req.enable_signed_distance = True
            req.gjk_tolerance = 1e-8  # tighter than coal's 1e-6 (accurate Jacobian checks);
            # a tighter EPA tolerance makes EPA fail (-DBL_MAX) on cylinder pairs: keep 1e-6

        # -- broad-phase data -------------------------------------------------------------------
        ng = len(gm.geometryObjects)
        self._gjoint = np.array([go.parentJoint for go in gm.geometryObjects], dtype=int)
        centre, radius = _bounding_spheres(gm, ng, self.n_robot)
        self._centre_j = centre
        self._radius = radius
        self._joints = np.unique(self._gjoint[: self.n_robot])
        self._jslot = np.zeros(pm.njoints, dtype=int)
        self._jslot[self._joints] = np.arange(len(self._joints))

        kinds = {"halfspace": 1, "plane": 2}
        self._okind = np.array([kinds.get(o.shape, 0) for o in obstacles], dtype=int)
        self._oR = np.array([o.placement.rotation for o in obstacles]).reshape(-1, 3, 3)
        self._op = np.array([o.placement.translation for o in obstacles]).reshape(-1, 3)
        self._om, self._oh, self._on, self._od = _obstacle_bounds(
            gm, obstacles, self.n_robot, self._okind
        )
        self._has_planes = bool(np.any(self._okind))
        is_scene = self._pairs[:, 1] >= self.n_robot
        self._self_idx = np.flatnonzero(~is_scene)
        self._scene_idx = np.flatnonzero(is_scene)
        self._pa = self._pairs[:, 0]
        self._pb = self._pairs[:, 1]
        # static per-pair arrays of the broad phase (no fancy indexing of constants per call)
        self._joints_list = [int(j) for j in self._joints]
        self._H = np.zeros((len(self._joints), 4, 4))
        self._gslot = self._jslot[self._gjoint[: self.n_robot]]
        self._centre_h = np.hstack([centre[: self.n_robot], np.ones((self.n_robot, 1))])
        self._lb = np.empty(len(self._pairs))
        self._self_a = self._pa[self._self_idx]
        self._self_b = self._pb[self._self_idx]
        self._self_rr = radius[self._self_a] + radius[self._self_b]
        ks = self._pb[self._scene_idx] - self.n_robot
        self._sc_a = self._pa[self._scene_idx]
        self._sc_r = radius[self._sc_a]
        self._sc_kind = self._okind[ks]
        self._sc_R = self._oR[ks]
        # loc = Rᵀ(c − p) − m  =  Rᵀc − (Rᵀp + m)
        self._sc_m = np.einsum("kji,kj->ki", self._sc_R, self._op[ks]) + self._om[ks]
        self._sc_h = self._oh[ks]
        self._sc_n = self._on[ks]
        self._sc_d = self._od[ks]
        # capsule–capsule self pairs: the exact distance of the two axes (a far tighter bound
        # than the spheres; capsules are the manikin's segments)
        seg, is_cap, cap_r = _capsule_axes(gm, self.n_robot)
        self._seg_h = seg
        self._cap_pair = is_cap[self._self_a] & is_cap[self._self_b]
        self._cap_rr = cap_r[self._self_a] + cap_r[self._self_b]
        self._cap_k = np.flatnonzero(self._cap_pair)
        try:  # compiled broad phase when numba is installed
            from manikin._kernels import step as _kernels

            self._nb = _kernels
        except ImportError:
            self._nb = None

        # -- Jacobian column masks: columns of the joints supporting each joint ------------------
        self._mask = _support_column_masks(pm)

    # -- properties ---------------------------------------------------------------------------
    @property
    def pair_names(self) -> list[str]:
        """Every candidate pair, ``"geomA|geomB"`` (robot geometry first for scene pairs)."""
        return list(self._names)

    @property
    def n_pairs(self) -> int:
        """Number of candidate pairs."""
        return len(self._names)

    # -- queries ------------------------------------------------------------------------------
    def lower_bounds(self, q: np.ndarray, *, data: pin.Data | None = None) -> np.ndarray:
        """Broad-phase bounds [m] of every candidate pair at ``q`` (n_pairs,): ≤ the distance of a
        separated pair, ≤ 0 for a penetrating one.

        Also updates the internal kinematics and geometry placements for ``q``.  ``data``: a
        ``pinocchio.Data`` of this model whose joint placements ``data.oMi`` are already
        computed at ``q`` (e.g. by ``pin.computeJointJacobians``); then q is trusted (not
        re-checked) and the forward kinematics are not recomputed.
        """
        pm = self._pm
        if data is None:
            q = self.model.check_configuration(q)
            data = self._data
            pin.forwardKinematics(pm, data, q)
        pin.updateGeometryPlacements(pm, data, self.geometry_model, self.geometry_data)
        oMi = data.oMi.tolist()  # one boost call; per-element access costs ~1 µs per joint
        H = self._H
        for s, j in enumerate(self._joints_list):
            H[s] = oMi[j].homogeneous
        if self._nb is not None:  # compiled: the same arithmetic in one call
            self._nb.broad_phase(
                H, self._gslot, self._centre_h, self._self_idx, self._self_a, self._self_b,
                self._self_rr, self._scene_idx, self._sc_a, self._sc_R, self._sc_m, self._sc_h,
                self._sc_r, self._sc_kind, self._sc_n, self._sc_d, self._lb,
                self._seg_h, self._cap_pair, self._cap_rr, _SEG_MARGIN,
            )  # fmt: skip
            return self._lb.copy()
        return self._bounds_numpy(H)

    def _lower_bounds_numpy(self, q: np.ndarray) -> np.ndarray:
        """:meth:`lower_bounds` by numpy arithmetic only (the reference of the compiled one)."""
        q = self.model.check_configuration(q)
        pm, data = self._pm, self._data
        pin.forwardKinematics(pm, data, q)
        oMi = data.oMi.tolist()
        H = np.array([oMi[j].homogeneous for j in self._joints_list]).reshape(-1, 4, 4)
        return self._bounds_numpy(H)

    def _bounds_numpy(self, H: np.ndarray) -> np.ndarray:
        C = np.ascontiguousarray((H[self._gslot] @ self._centre_h[:, :, None])[:, :3, 0])
        lb = self._lb
        if len(self._self_idx):
            dc = C[self._self_a] - C[self._self_b]
            lb[self._self_idx] = np.sqrt(np.einsum("ki,ki->k", dc, dc)) - self._self_rr
            ck = self._cap_k
            if ck.size:  # capsule pairs: exact axis–axis distance
                Hg = H[self._gslot]
                P = np.einsum("gij,gej->gei", Hg, self._seg_h[: self.n_robot])[:, :, :3]
                a, b = self._self_a[ck], self._self_b[ck]
                dseg = _segment_distances(P[a, 0], P[a, 1], P[b, 0], P[b, 1])
                lb[self._self_idx[ck]] = dseg - self._cap_rr[ck] - _SEG_MARGIN
        if len(self._scene_idx):
            c = C[self._sc_a]
            # oriented box: centre into the obstacle frame, distance to its local AABB
            loc = np.einsum("kji,kj->ki", self._sc_R, c) - self._sc_m
            ex = np.maximum(np.abs(loc) - self._sc_h, 0.0)
            box = np.sqrt(np.einsum("ki,ki->k", ex, ex))
            if self._has_planes:
                sd = np.einsum("ki,ki->k", self._sc_n, c) - self._sc_d
                box = np.where(
                    self._sc_kind == 0, box, np.where(self._sc_kind == 1, sd, np.abs(sd))
                )
            lb[self._scene_idx] = box - self._sc_r
        return lb.copy()

    def distances(
        self,
        q: np.ndarray,
        *,
        activation_distance: float | None = None,
        all_pairs: bool = False,
        data: pin.Data | None = None,
    ) -> Distances:
        """Signed distances of the candidate pairs closer than the activation distance.

        With ``all_pairs=True`` every candidate pair is computed and reported (in the order of
        :attr:`pair_names`), with no broad phase.  Otherwise pairs whose broad-phase bound
        exceeds the activation distance are skipped and only pairs with φ ≤ activation distance
        are reported.  ``data``: kinematics already computed at ``q`` (see
        :meth:`lower_bounds`).
        """
        act = self.activation_distance if activation_distance is None else activation_distance
        _check_distance(act, "activation_distance")
        lb = self.lower_bounds(q, data=data)
        idx = np.arange(len(lb)) if all_pairs else np.flatnonzero(lb <= act)
        gm, gd = self.geometry_model, self.geometry_data
        compute = pin.computeDistance
        kept: list[int] = []
        results = []
        dl: list[float] = []
        for k in idx.tolist():
            res = compute(gm, gd, k)
            dk = res.min_distance
            if not abs(dk) < 1e10:  # EPA failed (-DBL_MAX): retry with a looser tolerance
                res = self._retry(k)
                dk = res.min_distance
            if all_pairs or dk <= act:
                kept.append(k)
                results.append(res)
                dl.append(dk)
        n = len(kept)
        idx = np.array(kept, dtype=int)
        dist = np.array(dl, dtype=float)
        if n:
            pa = np.array([r.getNearestPoint1() for r in results])
            pb = np.array([r.getNearestPoint2() for r in results])
            nrm = np.array([r.normal for r in results])
        else:
            pa = pb = nrm = np.zeros((0, 3))
        if n and not np.all(np.isfinite(nrm)):
            for row in np.flatnonzero(~np.all(np.isfinite(nrm), axis=1)):
                diff = pb[row] - pa[row]
                nd = float(np.linalg.norm(diff))
                nrm[row] = diff / nd if nd > 0 else np.array([0.0, 0.0, 1.0])
        ga, gb = self._pa[idx], self._pb[idx]
        return Distances(
            names=[self._names[k] for k in idx],
            distance=dist,
            point_a=pa,
            point_b=pb,
            normal=nrm,
            geom_a=ga,
            geom_b=gb,
            joint_a=self._gjoint[ga],
            joint_b=self._gjoint[gb],
            pair=idx,
            q=np.array(q, dtype=float),
        )

    def _retry(self, k: int):
        req = self.geometry_data.distanceRequests[k]
        old = (req.gjk_tolerance, req.epa_tolerance, req.epa_max_iterations)
        try:
            for tol in (1e-6, 1e-5, 1e-4):
                req.gjk_tolerance, req.epa_tolerance = tol, tol
                req.epa_max_iterations = 1000
                res = pin.computeDistance(self.geometry_model, self.geometry_data, k)
                if abs(res.min_distance) < 1e10:
                    return res
        finally:
            req.gjk_tolerance, req.epa_tolerance, req.epa_max_iterations = old
        raise ManikinError(
            f"coal failed to compute the distance of pair {self._names[k]!r} (EPA did not "
            "converge); check that both shapes are convex and not degenerate."
        )

    def normal_jacobian(
        self,
        q: np.ndarray,
        d: Distances,
        data: pin.Data | None = None,
        *,
        jacobians_computed: bool = False,
    ) -> np.ndarray:
        """Rows ``n_kᵀ (J_b(p_b) − J_a(p_a))`` (n × nv) so that dφ/dt ≈ J_n v.

        Uses the world-frame joint Jacobians ``data.J`` of ``pin.computeJointJacobians``:
        for a point p on joint j, ``nᵀ J_lin(p) = nᵀ J_v + (p × n)ᵀ J_ω`` restricted to the joints
        supporting j.  ``data`` (from ``model.model.createData()``) is used instead of the
        checker's own; with ``jacobians_computed=True`` its ``data.J`` is trusted to be already
        computed at ``q`` (saves the call).
        """
        pm = self._pm
        if data is None:
            data = self._data
            jacobians_computed = False
        if not jacobians_computed:
            q = self.model.check_configuration(q)
            pin.computeJointJacobians(pm, data, q)
        n = len(d)
        if n == 0:
            return np.zeros((0, pm.nv))
        J = data.J
        if self._nb is not None:  # compiled: the same rows in one call
            out = np.empty((n, pm.nv))
            self._nb.normal_rows(
                J, d.normal, d.point_a, d.point_b, d.joint_a, d.joint_b, self._mask, out
            )
            return out
        Jv, Jw = J[:3], J[3:]
        N = d.normal
        Ma, Mb = self._mask[d.joint_a], self._mask[d.joint_b]
        out = (N @ Jv) * (Mb - Ma)
        out += (_cross(d.point_b, N) @ Jw) * Mb
        out -= (_cross(d.point_a, N) @ Jw) * Ma
        return out


# --- helpers ----------------------------------------------------------------------------------
#: Subtracted from the exact capsule–capsule broad-phase distance (m), so that coal's narrow
#: phase (GJK tolerance 1e-8) never reports a pair the broad phase dropped.
_SEG_MARGIN = 1e-6


def _robot_and_obstacle_geometries(
    src: pin.GeometryModel, obstacles: list[Obstacle], convexify_meshes: bool
) -> pin.GeometryModel:
    """A geometry model of the robot's collision geometries (copies; meshes replaced by their
    convex hulls when ``convexify_meshes``) followed by the scene's ``obstacles`` (fixed to
    the world); refuses an obstacle named like a robot geometry."""
    gm = pin.GeometryModel()
    for go in src.geometryObjects:
        g = go.copy() if hasattr(go, "copy") else go
        if convexify_meshes and _is_bvh(g.geometry):
            g.geometry = _hull_of_bvh(g.geometry)
        gm.addGeometryObject(g)
    robot_names = {go.name for go in src.geometryObjects}
    for ob in obstacles:
        if ob.name in robot_names:
            raise InvalidInputError(
                f"scene obstacle {ob.name!r} has the name of a robot collision geometry; "
                "rename the obstacle in the scene file."
            )
        gm.addGeometryObject(pin.GeometryObject(ob.name, 0, 0, ob.placement, ob.geometry()))
    return gm


def _bounding_spheres(
    gm: pin.GeometryModel, ng: int, n_robot: int
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (ng, 3) [m], in the parent joint's frame, and radii (ng,) [m] of spheres
    holding the local AABBs of the first ``n_robot`` geometries (zeros for the others)."""
    centre = np.zeros((ng, 3))
    radius = np.zeros(ng)
    for i, go in enumerate(gm.geometryObjects):
        if i >= n_robot:
            continue
        geo = go.geometry
        geo.computeLocalAABB()
        lo, hi = np.array(geo.aabb_local.min_), np.array(geo.aabb_local.max_)
        centre[i] = go.placement.act(0.5 * (lo + hi))  # in the parent joint's frame
        radius[i] = 0.5 * float(np.linalg.norm(hi - lo))
    return centre, radius


def _obstacle_bounds(
    gm: pin.GeometryModel, obstacles: list[Obstacle], n_robot: int, okind: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per obstacle k: the centre m_k and half-sizes h_k [m] of its local AABB (bounded
    shapes; h = inf for planes), and the world normal n_k and offset d_k [m] (n_k·x = d_k) of
    a half-space or plane (``okind[k]`` non-zero; zeros otherwise)."""
    om = np.zeros((len(obstacles), 3))
    oh = np.full((len(obstacles), 3), np.inf)
    on = np.zeros((len(obstacles), 3))
    od = np.zeros(len(obstacles))
    for k, o in enumerate(obstacles):
        geo = gm.geometryObjects[n_robot + k].geometry
        if okind[k]:
            n_w = o.placement.rotation @ np.asarray(o.params["normal"], float)
            on[k] = n_w
            od[k] = float(o.params.get("offset", 0.0)) + float(n_w @ o.placement.translation)
        else:
            geo.computeLocalAABB()
            lo, hi = np.array(geo.aabb_local.min_), np.array(geo.aabb_local.max_)
            om[k], oh[k] = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return om, oh, on, od


def _capsule_axes(gm: pin.GeometryModel, n_robot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the first ``n_robot`` geometries: the homogeneous end points (n, 2, 4) of each
    capsule's axis in its parent joint's frame [m], whether it is a capsule, its radius [m]
    (n = max(n_robot, 1); zeros, False for other shapes)."""
    import coal

    seg = np.zeros((max(n_robot, 1), 2, 4))
    seg[:, :, 3] = 1.0
    is_cap = np.zeros(max(n_robot, 1), dtype=bool)
    cap_r = np.zeros(max(n_robot, 1))
    for i, go in enumerate(gm.geometryObjects):
        if i >= n_robot or not isinstance(go.geometry, coal.Capsule):
            continue
        hl = float(go.geometry.halfLength)
        seg[i, 0, :3] = go.placement.act(np.array([0.0, 0.0, -hl]))
        seg[i, 1, :3] = go.placement.act(np.array([0.0, 0.0, hl]))
        cap_r[i] = float(go.geometry.radius)
        is_cap[i] = True
    return seg, is_cap, cap_r


def _support_column_masks(pm: pin.Model) -> np.ndarray:
    """(njoints, nv): row j is 1 in the velocity columns of the joints supporting joint j
    (the universe excluded), 0 elsewhere."""
    mask = np.zeros((pm.njoints, pm.nv))
    for j in range(1, pm.njoints):
        for s in pm.supports[j]:
            if s == 0:
                continue
            jm = pm.joints[s]
            mask[j, jm.idx_v : jm.idx_v + jm.nv] = 1.0
    return mask


def _segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Row-wise distances between segments [p1, q1] and [p2, q2] ((n, 3) arrays), the numpy
    twin of ``_kernels._segment_distance`` (clamped closest-point parameters)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ki,ki->k", d1, d1)
    e = np.einsum("ki,ki->k", d2, d2)
    f = np.einsum("ki,ki->k", d2, r)
    c = np.einsum("ki,ki->k", d1, r)
    b = np.einsum("ki,ki->k", d1, d2)
    eps = 1e-300
    with np.errstate(divide="ignore", invalid="ignore"):
        den = a * e - b * b
        s = np.where(den > 0.0, np.clip((b * f - c * e) / den, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        lo, hi = t < 0.0, t > 1.0
        s = np.where(lo, np.clip(-c / a, 0.0, 1.0), np.where(hi, np.clip((b - c) / a, 0.0, 1.0), s))
        t = np.clip(t, 0.0, 1.0)
        # degenerate segments (points)
        pa, pe = a <= eps, e <= eps
        s = np.where(pa, 0.0, np.where(pe, np.clip(-c / a, 0.0, 1.0), s))
        t = np.where(pe, 0.0, np.where(pa, np.clip(f / e, 0.0, 1.0), t))
    w = (p1 + s[:, None] * d1) - (p2 + t[:, None] * d2)
    return np.sqrt(np.einsum("ki,ki->k", w, w))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is slow on small arrays)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _check_distance(x: float, name: str) -> None:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x) or x < 0:
        raise InvalidInputError(
            f"{name} must be a finite number of metres >= 0, got {x!r}; penetrating pairs "
            "(distance < 0) are always reported."
        )


def _is_bvh(geo) -> bool:
    import coal

    return isinstance(geo, coal.BVHModelBase)


def _hull_of_bvh(geo):
    return convex_hull(np.asarray(geo.vertices(), float))


def _filter_pairs(
    cand: list[tuple[int, int]], names: list[str], pairs: list[tuple[str, str]]
) -> list[tuple[int, int]]:
    pats = []
    for p in pairs:
        if not (isinstance(p, (tuple, list)) and len(p) == 2):
            raise InvalidInputError(
                "pairs entries must be (name_a, name_b) tuples of geometry-name patterns, "
                f"got {p!r}."
            )
        for s in p:
            if not any(fnmatch.fnmatchcase(nm, str(s)) for nm in names):
                raise InvalidInputError(
                    f"pairs pattern {s!r} matches no geometry; geometries are {names}."
                )
        pats.append((str(p[0]), str(p[1])))

    def keep(a: int, b: int) -> bool:
        na, nb = names[a], names[b]
        return any(
            (fnmatch.fnmatchcase(na, x) and fnmatch.fnmatchcase(nb, y))
            or (fnmatch.fnmatchcase(na, y) and fnmatch.fnmatchcase(nb, x))
            for x, y in pats
        )

    return [c for c in cand if keep(*c)]
