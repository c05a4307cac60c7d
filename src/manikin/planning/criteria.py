"""Collision criteria and their gradients over the leading variables (paper §III.B, Fig. 9).

Two criteria between a set of moving convex shapes (the manikin's capsules, the robot's links, a
carried bottle) and the scene's obstacles:

* ``"depth"`` (default): C = Σ_k max(0, m − φ_k), φ_k the signed distance of pair k from coal
  (minus the penetration depth D_max when penetrating, Fig. 9b) and m ≥ 0 a safety margin.
  Default because coal gives it exactly for every convex pair at one instant (the blackboard
  holds no history, which rules out D_move), it is continuous, and its gradient does not vanish
  deep inside an obstacle (the intersection length saturates once a segment is fully inside).
* ``"length"``: C = Σ_k l_k, the length of the moving capsule's axis segment inside the
  obstacle box grown by the capsule radius (for a segment of radius 0, the sight segment ST,
  this is exactly the paper's intersection-line length l = Σ l_i of Fig. 9c).  Boxes only;
  other obstacle shapes fall back to the depth term.
* ``"volume"``: C = Σ_k V(A_k ∩ B_k), the volume [m³] of the intersection of the two convex
  bodies (the paper's "volume" alternative); ``"surface"``: C = Σ_k S(A_k ∩ B_k), the area
  [m²] of the boundary of that intersection body (its "surface").  Each body is a convex
  polytope {x : N x ≤ d}: a box exactly, a capsule, cylinder or sphere as the convex hull of
  points on its surface (:data:`POLY_SIDES` = n around the axis: an inscribed polytope, so its
  volume is under-estimated, by 1 − sin(2π/n)/(2π/n) ≈ 2.6 % for the cylinder part and ≈ 3 %
  for a whole capsule at n = 16, 0.3 % at n = 64); the intersection is the halfspace
  intersection of both sets of planes (scipy/Qhull) from an interior point (the Chebyshev
  centre, a linear programme), its volume and area those of its convex hull.  Pairs with a
  shape of another kind (a mesh) fall back to the depth term.

Gradients over the planar leading variables x_m = (x, y, θ) are central finite differences as
in the paper, with the whole moving set displaced rigidly about the base point p_b:

    X' = p_b + (δx, δy, 0) + R_z(δθ) (X − p_b).

For a carried object, the six variables (δp, δω) move the object's placement,
M' = (exp(δω) R, p + δp).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

__all__ = [
    "Shape",
    "CRITERIA",
    "segment_box_length",
    "planar_displace",
    "fd_gradient",
    "ShapeSet",
    "obstacle_shapes",
    "min_distance_between",
    "halfspaces",
    "intersection_volume_area",
    "POLY_SIDES",
]

#: Criteria names accepted by the repulsion and visibility agents.
CRITERIA = ("depth", "length", "volume", "surface")

#: Sides of the polygon that stands for a round section in the volume/surface criteria.
POLY_SIDES = 16


@dataclass
class Shape:
    """A convex coal shape with a name, a world placement and, for capsules and boxes, the
    dimensions the length criterion uses (``radius``, ``half_length`` of the axis along local z;
    ``half`` box half-sizes)."""

    name: str
    geometry: object
    placement: pin.SE3
    kind: str = "other"
    radius: float = 0.0
    half_length: float = 0.0
    half: np.ndarray | None = None
    bound: float = 0.0  # bounding-sphere radius around the placement's origin [m]


def _coal_transform(M: pin.SE3):
    import coal

    return coal.Transform3s(M.rotation, M.translation)


def obstacle_shapes(scene, skip: Sequence[str] = ()) -> list[Shape]:
    """The scene's static obstacles as :class:`Shape` (halfspaces and planes excluded)."""
    out = []
    for o in scene.obstacles:
        if o.name in skip or o.shape in ("halfspace", "plane"):
            continue
        g = o.geometry()
        s = Shape(o.name, g, o.placement, kind=o.shape)
        if o.shape == "box":
            s.half = 0.5 * np.asarray(o.params["size"], float)
            s.bound = float(np.linalg.norm(s.half))
        elif o.shape in ("capsule", "cylinder"):
            s.radius = float(o.params["radius"])
            s.half_length = 0.5 * float(o.params["length"])
            s.bound = s.radius + s.half_length
        elif o.shape == "sphere":
            s.radius = float(o.params["radius"])
            s.bound = s.radius
        else:
            g.computeLocalAABB()
            s.bound = float(g.aabb_radius) + float(np.linalg.norm(g.aabb_center))
        out.append(s)
    return out


def segment_box_length(a: np.ndarray, b: np.ndarray, M: pin.SE3, half: np.ndarray) -> float:
    """Exact length [m] of the segment [a, b] inside the box of half-sizes ``half`` placed at M.

    Slab clipping in the box frame: with x(t) = a' + t (b' − a'), t ∈ [0, 1], keep the t where
    |x_k(t)| ≤ h_k for k = 1..3; the length is (t_1 − t_0) |b − a| when t_1 > t_0.
    """
    R, p = M.rotation, M.translation
    a_ = R.T @ (np.asarray(a, float) - p)
    d = R.T @ (np.asarray(b, float) - np.asarray(a, float))
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if abs(a_[k]) > half[k]:
                return 0.0
            continue
        u0 = (-half[k] - a_[k]) / d[k]
        u1 = (half[k] - a_[k]) / d[k]
        if u0 > u1:
            u0, u1 = u1, u0
        t0 = max(t0, u0)
        t1 = min(t1, u1)
        if t1 <= t0:
            return 0.0
    return (t1 - t0) * float(np.linalg.norm(d))


def planar_displace(M: pin.SE3, pivot: np.ndarray, dx: float, dy: float, dth: float) -> pin.SE3:
    """M moved rigidly by (δx, δy, δθ) about the vertical axis through ``pivot`` (see module)."""
    c, s = math.cos(dth), math.sin(dth)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = pivot + np.array([dx, dy, 0.0]) + Rz @ (M.translation - pivot)
    return pin.SE3(Rz @ M.rotation, p)


def fd_gradient(f: Callable[[np.ndarray], float], n: int, steps: np.ndarray) -> np.ndarray:
    """Central finite-difference gradient of f at 0 ∈ Rⁿ with per-component ``steps``."""
    g = np.zeros(n)
    e = np.zeros(n)
    for i in range(n):
        e[:] = 0.0
        e[i] = steps[i]
        g[i] = (f(e) - f(-e)) / (2.0 * steps[i])
    return g


class ShapeSet:
    """Moving convex shapes against static obstacles: the criterion at a displacement.

    ``moving``: the moving shapes with their current world placements; ``obstacles`` from
    :func:`obstacle_shapes`; ``ignore``: (moving-name pattern, obstacle-name pattern) pairs
    left out (e.g. the feet standing on the floor panel); ``margin`` m [m] of the depth term;
    ``criterion``: ``"depth"`` or ``"length"``.
    """

    def __init__(
        self,
        obstacles: list[Shape],
        *,
        criterion: str = "depth",
        margin: float = 0.01,
        ignore: Sequence[tuple[str, str]] = (),
        reach: float = 0.05,
    ) -> None:
        import coal

        from manikin.planning.errors import PlanningError

        if criterion not in CRITERIA:
            raise PlanningError(
                f"unknown collision criterion {criterion!r}; choose one of {CRITERIA}."
            )
        self.obstacles = obstacles
        self.criterion = criterion
        self.margin = float(margin)
        self.ignore = list(ignore)
        self.reach = float(reach)
        self._req = coal.DistanceRequest()
        self._res = coal.DistanceResult()
        self._otf = [_coal_transform(o.placement) for o in obstacles]
        self._ign: dict[tuple[str, str], bool] = {}
        self._masks: dict[tuple[str, ...], np.ndarray] = {}
        # obstacle bounds: an oriented box (half sizes H, radius 0) or a sphere (H = 0, radius)
        m = len(obstacles)
        self._R = np.array([o.placement.rotation for o in obstacles]).reshape(m, 3, 3)
        self._C = np.array([o.placement.translation for o in obstacles]).reshape(m, 3)
        self._H = np.array([o.half if o.kind == "box" else np.zeros(3) for o in obstacles]).reshape(
            m, 3
        )
        self._Rb = np.array([0.0 if o.kind == "box" else o.bound for o in obstacles])

    def _ignored(self, a: str, b: str) -> bool:
        key = (a, b)
        v = self._ign.get(key)
        if v is None:
            import fnmatch

            v = any(fnmatch.fnmatch(a, pa) and fnmatch.fnmatch(b, pb) for pa, pb in self.ignore)
            self._ign[key] = v
        return v

    def _mask(self, moving: list[Shape]) -> np.ndarray:
        key = tuple(s.name for s in moving)
        m = self._masks.get(key)
        if m is None:
            m = np.array(
                [[not self._ignored(s.name, o.name) for o in self.obstacles] for s in moving],
                dtype=bool,
            ).reshape(len(moving), len(self.obstacles))
            self._masks[key] = m
        return m

    def candidates(self, moving: list[Shape], slack: float) -> list[tuple[int, int]]:
        """Pairs (moving index, obstacle index) whose bounds come within margin + slack (the
        broad phase, vectorised: a moving shape's bounding sphere against an obstacle's
        oriented box, or its bounding sphere; the displacements of the finite differences stay
        within ``slack``)."""
        if not moving or not self.obstacles:
            return []
        P = np.array([s.placement.translation for s in moving])
        rb = np.array([s.bound for s in moving])
        loc = np.einsum("mji,nmj->nmi", self._R, P[:, None, :] - self._C[None, :, :])
        gap = np.sqrt(np.sum(np.maximum(np.abs(loc) - self._H[None], 0.0) ** 2, axis=2))
        gap = gap - self._Rb[None, :] - rb[:, None]
        ok = (gap <= self.margin + slack) & self._mask(moving)
        return [(int(i), int(j)) for i, j in zip(*np.nonzero(ok), strict=True)]

    def pair_value(self, s: Shape, M: pin.SE3, j: int) -> float:
        """Criterion term of moving shape ``s`` at placement M against obstacle j."""
        o = self.obstacles[j]
        if self.criterion == "length" and o.kind == "box" and s.kind in ("capsule", "segment"):
            ax = M.rotation[:, 2] * s.half_length
            grown = o.half + s.radius
            return segment_box_length(M.translation - ax, M.translation + ax, o.placement, grown)
        if self.criterion in ("volume", "surface") and s.kind in _POLY and o.kind in _POLY:
            v, a = intersection_volume_area(halfspaces(s, M), halfspaces(o, o.placement))
            return v if self.criterion == "volume" else a
        import coal

        self._res.clear()
        phi = coal.distance(
            s.geometry, _coal_transform(M), o.geometry, self._otf[j], self._req, self._res
        )
        return max(0.0, self.margin - float(phi))

    def min_distance(self, moving: list[Shape], reach: float | None = None) -> float:
        """Smallest signed distance [m] between the moving shapes and the obstacles (ignored
        pairs excluded; ``inf`` when no pair is within ``reach`` of the broad phase)."""
        import coal

        best = math.inf
        r = self.reach if reach is None else float(reach)
        for i, j in self.candidates(moving, r - self.margin):
            s = moving[i]
            self._res.clear()
            phi = coal.distance(
                s.geometry,
                _coal_transform(s.placement),
                self.obstacles[j].geometry,
                self._otf[j],
                self._req,
                self._res,
            )
            best = min(best, float(phi))
        return best

    def value(
        self,
        moving: list[Shape],
        displace: Callable[[pin.SE3], pin.SE3] | None = None,
        pairs: list[tuple[int, int]] | None = None,
    ) -> float:
        """C at the moving shapes' placements, each displaced by ``displace`` (None: as is)."""
        if pairs is None:
            pairs = self.candidates(moving, 0.0)
        c = 0.0
        for i, j in pairs:
            s = moving[i]
            M = s.placement if displace is None else displace(s.placement)
            c += self.pair_value(s, M, j)
        return c


def min_distance_between(
    a: Sequence[Shape],
    b: Sequence[Shape],
    *,
    ignore: Sequence[tuple[str, str]] = (),
    reach: float = 0.05,
) -> float:
    """Smallest signed distance [m] (coal; negative: penetration depth) between two sets of
    world-placed shapes that both move (e.g. the carried bottle against the manikin's body).

    Pairs whose names match an ``ignore`` (a-pattern, b-pattern) pair are left out (the hands
    that hold the bottle); a pair is passed to coal only when its bounding spheres come within
    ``reach`` [m]; ``inf`` when none does.
    """
    import fnmatch

    import coal

    req, res = coal.DistanceRequest(), coal.DistanceResult()
    best = math.inf
    for s in a:
        ps = s.placement.translation
        for o in b:
            if any(
                fnmatch.fnmatch(s.name, pa) and fnmatch.fnmatch(o.name, pb) for pa, pb in ignore
            ):
                continue
            gap = float(np.linalg.norm(ps - o.placement.translation)) - s.bound - o.bound
            if gap > reach:
                continue
            res.clear()
            phi = coal.distance(
                s.geometry,
                _coal_transform(s.placement),
                o.geometry,
                _coal_transform(o.placement),
                req,
                res,
            )
            best = min(best, float(phi))
    return best


_POLY = ("box", "capsule", "cylinder", "sphere")
_LOCAL_HULLS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _local_hull(kind: str, dims: tuple[float, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, d) of the body in its own frame, {x : N x ≤ d}, cached by kind and dimensions."""
    key = (kind, dims, n)
    out = _LOCAL_HULLS.get(key)
    if out is not None:
        return out
    if kind == "box":
        h = np.asarray(dims, float)
        N = np.vstack([np.eye(3), -np.eye(3)])
        d = np.concatenate([h, h])
    else:
        from scipy.spatial import ConvexHull

        r, hl = dims
        phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        if kind == "cylinder":
            pts = [np.column_stack([r * ring, np.full(n, z)]) for z in (-hl, hl)]
        else:  # capsule (hl ≥ 0) or sphere (hl = 0): latitude rings on the two half-spheres
            pts = []
            for k in range(0, n // 4 + 1):
                lat = 0.5 * np.pi * k / (n // 4)
                rr, zz = r * math.cos(lat), r * math.sin(lat)
                for sgn in (-1.0, 1.0):
                    pts.append(np.column_stack([rr * ring, np.full(n, sgn * (hl + zz))]))
        P = np.unique(np.round(np.vstack(pts), 12), axis=0)
        eq = ConvexHull(P).equations  # a·x + b ≤ 0 inside
        N, d = eq[:, :3], -eq[:, 3]
    _LOCAL_HULLS[key] = out = (N, d)
    if len(_LOCAL_HULLS) > 256:
        _LOCAL_HULLS.pop(next(iter(_LOCAL_HULLS)))
    return out


def halfspaces(s: Shape, M: pin.SE3, n: int = POLY_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """The convex body of ``s`` placed at M as world halfspaces (N, d): {x : N x ≤ d}.

    A box exactly; a capsule, cylinder or sphere (axis local z) as the convex hull of points on
    its surface (``n`` around the axis, n/4 + 1 latitude rings per half-sphere).  With the
    local set {y : N_l y ≤ d_l} and x = R y + p: N = N_l Rᵀ, d = d_l + N p.
    """
    if s.kind == "box":
        N, d = _local_hull("box", tuple(float(v) for v in s.half), n)
    elif s.kind in ("capsule", "cylinder"):
        N, d = _local_hull(s.kind, (float(s.radius), float(s.half_length)), n)
    elif s.kind == "sphere":
        N, d = _local_hull("capsule", (float(s.radius), 0.0), n)
    else:
        from manikin.planning.errors import PlanningError

        raise PlanningError(
            f"shape {s.name!r} of kind {s.kind!r} has no polytope form; the volume and surface "
            "criteria take boxes, capsules, cylinders and spheres (use criterion 'depth')."
        )
    Nw = N @ M.rotation.T
    return Nw, d + Nw @ M.translation


def intersection_volume_area(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], tol: float = 1e-7
) -> tuple[float, float]:
    """Volume [m³] and boundary area [m²] of {N_a x ≤ d_a} ∩ {N_b x ≤ d_b} (0, 0 if the
    intersection has no interior ball of radius > ``tol``).

    Interior point: the Chebyshev centre, max t s.t. N x + t |n_i| ≤ d (scipy ``linprog``,
    HiGHS); then the halfspace intersection's vertices (Qhull) and their convex hull's volume
    and area.
    """
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    N = np.vstack([a[0], b[0]])
    d = np.concatenate([a[1], b[1]])
    nn = np.linalg.norm(N, axis=1)
    A = np.column_stack([N, nn])
    res = linprog(
        c=[0.0, 0.0, 0.0, -1.0],
        A_ub=A,
        b_ub=d,
        bounds=[(None, None)] * 3 + [(0.0, None)],
        method="highs",
    )
    if res.status != 0 or res.x[3] <= tol:
        return 0.0, 0.0
    x0 = res.x[:3]
    try:
        hs = HalfspaceIntersection(np.column_stack([N, -d]), x0)
        hull = ConvexHull(hs.intersections)
    except QhullError:  # a sliver too thin for Qhull: no volume to speak of
        return 0.0, 0.0
    return float(hull.volume), float(hull.area)
