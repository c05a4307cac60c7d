"""Meshcat visual checks: a live viewer and self-contained HTML animations.

What a user checks by looking: the manikin (or robot) in the mock-up, what it sees (the vision
cone from the eyes, the sight segment to a target, green when free and red when an obstacle is
in the way), where it touches (contact points, normals, force arrows), how it is guided (the
guide axis, the bodies of a virtual mechanism) and where its frames went (polylines).

Geometry conventions
--------------------
* World z up (meshcat's scene is z up too; its camera lives in a y-up sub-frame).
* The vision cone has its apex at the ``eyes`` / ``camera`` frame origin and its axis along that
  frame's **+x** axis (:data:`manikin.model.loading.VISION_AXIS`); a half-angle ``a`` (rad) and a
  length
  ``L`` (m) give a base disc of radius ``L tan a`` at distance ``L`` from the apex.
* The sight segment from ``p_eye`` to ``p_target`` is *occluded* by an obstacle when the coal
  distance between the obstacle and a thin capsule of radius ``r`` (default 1 mm) around the
  segment, shortened by ``target_clearance`` at the target end, is ≤ 0 (see
  :func:`sight_occluded`).  The shortening lets a target lie *on* a surface (a hole to drill in a
  wall) and still be visible from the front.

Process ownership
-----------------
meshcat 0.3.2's ``Visualizer.close()`` is broken.  :class:`Viewer` starts meshcat's ZMQ/web
server as a subprocess (``zmq_url=None``), keeps its :class:`subprocess.Popen` handle and ends
it (terminate, wait, kill if needed) in :meth:`Viewer.close`, on leaving a ``with`` block, when
the viewer is garbage-collected and at interpreter exit (:func:`weakref.finalize`).
:func:`run_view` also turns SIGTERM (and SIGHUP) into a normal exit (code 143 / 129) while it
runs, so ``kill PID`` of ``manikin view`` ends the server too (Python's default action for
these signals would end the process at once, skipping every cleanup and leaving the server
holding its port).

Export
------
:meth:`Viewer.save_html` writes ``Visualizer.static_html()``: one HTML file with three.js inlined
(≈ 0.86 MB of JavaScript) plus base64-encoded msgpack drawing commands, which plays offline.
Animations are resampled to at most ``fps`` (≤ 30) frames per second of trajectory time and
packed in single precision to keep files small.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
import weakref
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import coal
import meshcat
import meshcat.geometry as mg
import numpy as np
import pinocchio as pin
import umsgpack
from meshcat.animation import Animation

from manikin.errors import InvalidInputError, ManikinError, SceneFileError
from manikin.scene.visibility import (
    _homogeneous,
    _obstacle_geometry,
    _obstacles,
    rotation_z_to,
    sight_occluded,
)

#: Colours (0xRRGGBB) used by default.
COLORS = {
    "manikin": 0xE0A070,
    "robot": 0xB0B8C8,
    "obstacle": 0x8899AA,
    "cone": 0xFFE066,
    "sight_free": 0x22CC44,
    "sight_blocked": 0xEE2222,
    "guide": 0x2277FF,
    "mechanism": 0x7755DD,
    "contact": 0xFF6600,
    "normal": 0x00AAAA,
    "target": 0xDD22DD,
    "path": 0x333333,
}

#: Maximum frame rate of exported animations (frames per second of trajectory time).
MAX_FPS = 30.0

# three.js cylinders and cones have their axis along y; coal's along z.
_Y_TO_Z = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


# --------------------------------------------------------------------------------------------
# small geometry helpers (pure functions, tested without a viewer)
# --------------------------------------------------------------------------------------------


def _color(color: Any, default: int) -> tuple[int, float]:
    """(0xRRGGBB, opacity) from an int, an (r, g, b[, a]) sequence in [0, 1] or None."""
    if color is None:
        return default, 1.0
    if isinstance(color, (int, np.integer)):
        return int(color), 1.0
    try:
        c = np.asarray(color, dtype=float).ravel()
    except (TypeError, ValueError):
        c = np.zeros(0)  # reported below
    if c.size not in (3, 4) or not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
        raise InvalidInputError(
            f"colour {color!r} is not understood; give 0xRRGGBB or (r, g, b[, a]) in [0, 1]."
        )
    rgb = int(round(c[0] * 255)) << 16 | int(round(c[1] * 255)) << 8 | int(round(c[2] * 255))
    return rgb, float(c[3]) if c.size == 4 else 1.0


def _material(color: Any, default: int, opacity: float | None = None, basic: bool = False):
    rgb, alpha = _color(color, default)
    if opacity is not None:
        alpha = float(opacity)
    cls = mg.MeshBasicMaterial if basic else mg.MeshPhongMaterial
    kw: dict[str, Any] = {"color": rgb}
    if alpha < 1.0:
        kw.update(transparent=True, opacity=alpha)
    return cls(**kw)




def vision_cone_mesh(
    half_angle: float, length: float, segments: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n+2, 3) and triangles (2n, 3) of a cone, apex at the origin, axis +x.

    The base is the circle ``{(L, L tan a cos φ, L tan a sin φ)}``; vertex 0 is the apex and the
    last vertex the base centre, so the mesh is closed.  ``half_angle`` ``a`` in (0, π/2) rad,
    ``length`` ``L`` > 0 m.
    """
    if not (0.0 < half_angle < math.pi / 2) or not math.isfinite(half_angle):
        raise InvalidInputError(
            f"vision-cone half-angle {half_angle!r} rad must lie in (0, pi/2); "
            "a typical useful field of view is 0.3-0.6 rad."
        )
    if not (length > 0.0) or not math.isfinite(length):
        raise InvalidInputError(f"vision-cone length {length!r} m must be positive and finite.")
    if segments < 3:
        raise InvalidInputError(f"a cone needs at least 3 segments, got {segments}.")
    r = length * math.tan(half_angle)
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.column_stack([np.full(segments, length), r * np.cos(phi), r * np.sin(phi)])
    vertices = np.vstack([[0.0, 0.0, 0.0], ring, [length, 0.0, 0.0]])
    i = np.arange(segments)
    j = (i + 1) % segments
    side = np.column_stack([np.zeros(segments, dtype=int), 1 + i, 1 + j])
    base = np.column_stack([np.full(segments, segments + 1), 1 + j, 1 + i])
    return vertices, np.vstack([side, base])














class _NormalMesh(mg.TriangularMeshGeometry):
    """A triangle mesh with flat per-face normals (three.js shades it under Phong lighting)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]  # (m,3,3)
        nrm = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        flat = v.reshape(-1, 3)
        super().__init__(flat, np.arange(flat.shape[0]).reshape(-1, 3))
        self.normals = np.repeat(nrm, 3, axis=0).astype(np.float32)

    def lower(self, object_data):
        out = super().lower(object_data)
        out["data"]["attributes"]["normal"] = mg.pack_numpy_array(self.normals.T)
        return out


def meshcat_parts(geom: Any, plane_size: float = 10.0) -> list[tuple[str, Any, np.ndarray]]:
    """meshcat geometries drawing a coal shape: a list of (sub-name, geometry, 4x4 offset).

    Box, Sphere, Ellipsoid, Cylinder, Cone, Capsule (a cylinder and two spheres), Plane and
    Halfspace (a thin ``plane_size`` × ``plane_size`` m slab whose top face is the surface),
    Convex and BVH meshes (triangles with flat normals).  Raises :class:`InvalidInputError` for
    any other type.
    """
    I4 = np.eye(4)
    if isinstance(geom, coal.Box):
        return [("", mg.Box(list(2.0 * np.asarray(geom.halfSide))), I4)]
    if isinstance(geom, coal.Sphere):
        return [("", mg.Sphere(float(geom.radius)), I4)]
    if isinstance(geom, coal.Ellipsoid):
        return [("", mg.Ellipsoid(list(np.asarray(geom.radii))), I4)]
    if isinstance(geom, coal.Capsule):
        h, r = float(geom.halfLength), float(geom.radius)
        top, bot = np.eye(4), np.eye(4)
        top[2, 3], bot[2, 3] = h, -h
        return [
            ("cyl", mg.Cylinder(2.0 * h, r), _Y_TO_Z),
            ("cap_top", mg.Sphere(r), top),
            ("cap_bottom", mg.Sphere(r), bot),
        ]
    if isinstance(geom, coal.Cylinder):
        return [("", mg.Cylinder(2.0 * float(geom.halfLength), float(geom.radius)), _Y_TO_Z)]
    if isinstance(geom, coal.Cone):
        h, r = 2.0 * float(geom.halfLength), float(geom.radius)
        return [("", mg.Cylinder(h, radiusTop=0.0, radiusBottom=r), _Y_TO_Z)]
    if isinstance(geom, (coal.Plane, coal.Halfspace)):
        n = np.asarray(geom.n, dtype=float)
        thick = 0.01
        T = np.eye(4)
        T[:3, :3] = rotation_z_to(n)
        T[:3, 3] = (float(geom.d) - 0.5 * thick) * n / np.linalg.norm(n)
        return [("", mg.Box([plane_size, plane_size, thick]), T)]
    if isinstance(geom, coal.BVHModelBase):
        faces = np.array([[t[i] for i in range(3)] for t in _iter(geom.tri_indices, geom.num_tris)])
        return [("", _NormalMesh(np.asarray(geom.vertices()), faces), I4)]
    if isinstance(geom, coal.ConvexBase):
        faces = np.array(
            [[t[i] for i in range(3)] for t in _iter(geom.polygons, geom.num_polygons)]
        )
        return [("", _NormalMesh(np.asarray(geom.points()), faces), I4)]
    raise InvalidInputError(
        f"cannot draw a coal geometry of type {type(geom).__name__}; supported: box, sphere, "
        "ellipsoid, cylinder, cone, capsule, plane, halfspace, convex and triangle meshes."
    )


def _iter(getter, n: int):
    return (getter(k) for k in range(int(n)))


def _arrow_parts(length: float, radius: float) -> list[tuple[str, Any, np.ndarray]]:
    """Shaft + head of an arrow of ``length`` along +z from the origin (head 25 %, ≤ 5 cm)."""
    head = min(0.25 * length, max(4 * radius, 0.02), 0.05)
    shaft = max(length - head, 1e-6)
    Ts, Th = _Y_TO_Z.copy(), _Y_TO_Z.copy()
    Ts[2, 3] = 0.5 * shaft
    Th[2, 3] = shaft + 0.5 * head
    return [
        ("shaft", mg.Cylinder(shaft, radius), Ts),
        ("head", mg.Cylinder(head, radiusTop=0.0, radiusBottom=2.5 * radius), Th),
    ]


# --------------------------------------------------------------------------------------------
# trajectories
# --------------------------------------------------------------------------------------------
def resample_indices(t: np.ndarray, fps: float = MAX_FPS) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a record with times ``t`` (s) sampled on a uniform grid of rate ``fps``.

    Returns (frame_times (K,), indices (K,)) with ``frame_times = t0 + k / fps`` up to ``t[-1]``
    (the last sample always included) and ``indices[k]`` the last recorded sample at or before
    ``frame_times[k]``; never more than ``fps`` frames per second and never more than ``len(t)``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size == 0:
        raise InvalidInputError("the trajectory is empty; nothing to animate.")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise InvalidInputError("trajectory times must be finite and non-decreasing.")
    if not (0 < fps <= MAX_FPS):
        raise InvalidInputError(f"fps {fps!r} must lie in (0, {MAX_FPS:g}].")
    duration = t[-1] - t[0]
    k = int(math.floor(duration * fps + 1e-9)) + 1
    times = t[0] + np.arange(k) / fps
    idx = np.searchsorted(t, times + 1e-12, side="right") - 1
    idx = np.clip(idx, 0, t.size - 1)
    if idx[-1] != t.size - 1:
        times = np.append(times, t[-1])
        idx = np.append(idx, t.size - 1)
    keep = np.concatenate([[True], np.diff(idx) > 0])
    return times[keep], idx[keep]


def _tq(trajectory: Any, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    if q is not None:
        t = np.asarray(trajectory, dtype=float)
        qq = np.asarray(q, dtype=float)
    elif isinstance(trajectory, tuple) and len(trajectory) == 2:
        t, qq = (np.asarray(a, dtype=float) for a in trajectory)
    else:
        t = np.asarray(trajectory.t, dtype=float)
        qq = np.asarray(trajectory.q, dtype=float)
    if qq.ndim != 2 or qq.shape[0] != t.shape[0]:
        raise InvalidInputError(
            f"trajectory q has shape {qq.shape} for {t.shape[0]} times; expected (N, nq)."
        )
    if not np.all(np.isfinite(qq)):
        raise InvalidInputError("trajectory q contains NaN or inf.")
    return t, qq


# --------------------------------------------------------------------------------------------
# process handling
# --------------------------------------------------------------------------------------------
def _stop_server(proc: subprocess.Popen | None, sockets: list) -> None:
    for s in sockets:
        with contextlib.suppress(Exception):
            s.close(linger=0)
    if proc is None:
        return
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for f in (proc.stdout, proc.stderr, proc.stdin):
        if f is not None:
            with contextlib.suppress(Exception):
                f.close()


@dataclass
class _Body:
    path: str  # meshcat path of the node placed by the geometry placement
    gid: int  # geometry index in the displayed GeometryModel
    scale: np.ndarray


class Viewer:
    """A meshcat scene with its own server subprocess, closed reliably.

    ``with Viewer() as v: v.show_model(model, q); v.show_scene(scene); v.save_html("run.html")``

    Everything is drawn under the meshcat path ``/meshcat``; model geometries under
    ``/meshcat/<name>/<geometry>``, scene obstacles under ``/meshcat/scene/<obstacle>``, overlays
    under ``/meshcat/overlays/…``.  ``quiet`` suppresses meshcat's "open the visualizer" print.
    """

    def __init__(self, *, quiet: bool = True, background: Any = (0xF4F6F8, 0xC8D0DA)) -> None:
        self._closed = True
        buf = io.StringIO()
        ctx = contextlib.redirect_stdout(buf) if quiet else contextlib.nullcontext()
        try:
            with ctx:
                self._vis = meshcat.Visualizer()
        except (RuntimeError, OSError) as exc:  # pragma: no cover - environment dependent
            raise ManikinError(
                f"could not start the meshcat server: {exc}. Check that ports 6000-7100 on "
                "127.0.0.1 are free and that meshcat 0.3.2 is installed."
            ) from exc
        self.server_proc: subprocess.Popen = self._vis.window.server_proc
        self._socket = self._vis.window.zmq_socket
        self._finalizer = weakref.finalize(self, _stop_server, self.server_proc, [self._socket])
        self._closed = False
        self._models: dict[str, tuple[Any, pin.GeometryModel, list[_Body]]] = {}
        # overlays attached to a model frame (vision cones, frame triads): path -> (model, frame)
        self._attached: dict[str, tuple[str, str]] = {}
        if background is not None:
            top, bot = background
            self.set_background(top, bot)

    # -- lifecycle --------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The web address of the live viewer (http://127.0.0.1:<port>/static/)."""
        return self._vis.url()

    @property
    def pid(self) -> int:
        """Process id of the meshcat server subprocess."""
        return self.server_proc.pid

    def close(self) -> None:
        """End the meshcat server subprocess (terminate, wait, kill after 5 s). Idempotent."""
        self._closed = True
        self._finalizer()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ManikinError("this Viewer is closed; create a new one.")

    def __getitem__(self, path: str):
        self._check_open()
        return self._vis[path]

    def _send(self, command: Any) -> None:
        """Send a meshcat command with floats packed in single precision (half the bytes)."""
        self._check_open()
        data = command.lower()
        self._socket.send_multipart(
            [
                data["type"].encode("utf-8"),
                data["path"].encode("utf-8"),
                umsgpack.packb(data, force_float_precision="single"),
            ]
        )
        self._socket.recv()

    # -- low-level drawing ------------------------------------------------------------------
    def set_background(self, top: Any = 0xF4F6F8, bottom: Any = 0xC8D0DA) -> None:
        """Background gradient colours (0xRRGGBB or (r, g, b))."""

        def rgb(c):
            v, _ = _color(c, 0xFFFFFF)
            return [((v >> 16) & 255) / 255, ((v >> 8) & 255) / 255, (v & 255) / 255]

        self["/Background"].set_property("top_color", rgb(top))
        self["/Background"].set_property("bottom_color", rgb(bottom))

    def show_grid(self, visible: bool = True) -> None:
        """Show or hide meshcat's floor grid and world axes."""
        self["/Grid"].set_property("visible", bool(visible))
        self["/Axes"].set_property("visible", bool(visible))

    def set_camera(self, target: Sequence[float], position: Sequence[float]) -> None:
        """Look from ``position`` at ``target`` (world coordinates, m).

        meshcat 0.3.2 orbits about the world origin, so the drawing root ``/meshcat`` (and the
        grid) is shifted by ``-target`` and the camera placed at ``position - target`` (in the
        camera's y-up sub-frame: (x, z, -y)).
        """
        tgt = np.asarray(target, dtype=float)
        pos = np.asarray(position, dtype=float)
        if tgt.shape != (3,) or pos.shape != (3,) or not np.all(np.isfinite([*tgt, *pos])):
            raise InvalidInputError(
                f"camera target {target!r} and position {position!r} must be finite 3-vectors (m)."
            )
        off = pos - tgt
        if not np.any(off):
            raise InvalidInputError("the camera position equals its target; move it away.")
        T = np.eye(4)
        T[:3, 3] = -tgt
        for root in ("/meshcat", "/Grid", "/Axes"):
            self[root].set_transform(T)
        cam = self["/Cameras/default/rotated/<object>"]
        cam.set_property("position", [float(off[0]), float(off[2]), float(-off[1])])

    def frame_points(
        self,
        points: np.ndarray,
        direction: Sequence[float] = (-0.55, -1.0, 0.55),
        margin: float = 1.6,
    ) -> None:
        """Aim the camera at the centre of ``points`` (k, 3) from ``direction``, far enough
        (``margin`` × the points' radius / tan(fov/2), fov 75°) to see them all."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] == 0 or not np.all(np.isfinite(P)):
            raise InvalidInputError(
                f"points must be a non-empty, finite (k, 3) array (m), got shape {P.shape}."
            )
        c = 0.5 * (P.min(axis=0) + P.max(axis=0))
        r = max(float(np.linalg.norm(P - c, axis=1).max()), 0.5)
        u = np.asarray(direction, dtype=float)
        if u.shape != (3,) or not (np.all(np.isfinite(u)) and np.any(u)):
            raise InvalidInputError(f"direction {direction!r} must be a finite, non-zero 3-vector.")
        u = u / np.linalg.norm(u)
        self.set_camera(c, c + u * margin * r / math.tan(math.radians(37.5)))

    def add_shape(
        self,
        path: str,
        geometry: Any,
        placement: pin.SE3 | np.ndarray | None = None,
        color: Any = None,
        opacity: float | None = None,
    ) -> str:
        """Draw a coal shape at ``placement`` (world) under ``/meshcat/<path>``; returns path."""
        parts = meshcat_parts(geometry)
        mat = _material(color, COLORS["obstacle"], opacity)
        self._place_parts(path, parts, mat, placement)
        return path

    def _place_parts(self, path: str, parts, material, placement) -> None:
        node = self[path]
        for sub, geometry, offset in parts:
            child = node[sub or "shape"]
            child.set_object(geometry, material)
            if not np.allclose(offset, np.eye(4)):
                child.set_transform(offset)
        node.set_transform(_homogeneous(placement))

    # -- model ------------------------------------------------------------------------------
    def show_model(
        self,
        model: Any,
        q: np.ndarray | None = None,
        *,
        name: str | None = None,
        geometry: str = "visual",
        color: Any = None,
        opacity: float | None = None,
    ) -> str:
        """Draw a :class:`manikin.Model` (its ``geometry`` = "visual" or "collision").

        Primitive shapes (the bundled manikin's capsules) are drawn by :func:`meshcat_parts`;
        mesh files through Pinocchio's ``MeshcatVisualizer``.  Returns the node name.
        """
        if geometry not in ("visual", "collision"):
            raise InvalidInputError(f"geometry must be 'visual' or 'collision', not {geometry!r}.")
        gm = model.visual_model if geometry == "visual" else model.collision_model
        if gm is None or len(gm.geometryObjects) == 0:
            gm = model.collision_model if geometry == "visual" else model.visual_model
        name = name or _safe(model.name)
        default = COLORS["manikin"] if "manikin" in model.name else COLORS["robot"]
        bodies: list[_Body] = []
        pin_vis = None
        for gid, go in enumerate(gm.geometryObjects):
            path = f"{name}/{_safe(go.name)}"
            g = go.geometry
            mesh_file = bool(go.meshPath) and Path(go.meshPath).suffix.lower() in (
                ".dae",
                ".stl",
                ".obj",
            )
            if isinstance(g, coal.ShapeBase) and not mesh_file:
                rgba = None if color is not None else np.clip(np.asarray(go.meshColor), 0, 1)
                use = color
                if use is None:
                    use = rgba if rgba is not None and not _is_default_grey(rgba) else default
                self._place_parts(path, meshcat_parts(g), _material(use, default, opacity), None)
            else:
                if pin_vis is None:
                    from pinocchio.visualize import MeshcatVisualizer

                    pin_vis = MeshcatVisualizer(model.model, None, gm)
                    pin_vis.viewer = self._vis
                    pin_vis.viewerVisualGroupName = f"{name}_mesh"
                pin_vis.loadViewerGeometryObject(
                    go, pin.GeometryType.VISUAL, None if color is None else _rgba(color, opacity)
                )
                # pin draws it at /meshcat/<name>_mesh/<geom>; move it under our node name
                path = f"{name}_mesh/{go.name}"
            bodies.append(_Body(path, gid, np.asarray(go.meshScale, dtype=float)))
        self._models[name] = (model, gm, bodies)
        self.display(q if q is not None else model.neutral(), name=name)
        return name

    def placements(self, name: str, q: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """(path, 4x4 world transform incl. mesh scale) of every drawn body of model ``name``."""
        if name not in self._models:
            raise InvalidInputError(f"no model {name!r} shown; known: {list(self._models)}.")
        model, gm, bodies = self._models[name]
        q = model.check_configuration(q)
        data = model.model.createData()
        gdata = pin.GeometryData(gm)
        pin.forwardKinematics(model.model, data, q)
        pin.updateGeometryPlacements(model.model, data, gm, gdata)
        out = []
        for b in bodies:
            T = np.array(gdata.oMg[b.gid].homogeneous)
            if b.path.startswith(f"{name}_mesh/"):
                T[:3, :3] = T[:3, :3] @ np.diag(b.scale)
            out.append((b.path, T))
        return out

    def display(self, q: np.ndarray, name: str | None = None) -> None:
        """Place the bodies of model ``name`` (default: the only one shown) at configuration q."""
        name = self._default_model(name)
        for path, T in self.placements(name, q):
            self[path].set_transform(T)
        for cname, (mname, frame) in self._attached.items():
            if mname == name:
                self[cname].set_transform(self.frame_placement(name, frame, q).homogeneous)

    def _default_model(self, name: str | None) -> str:
        if name is not None:
            return name
        if len(self._models) != 1:
            raise InvalidInputError(
                f"give the model name; shown models: {list(self._models)} (need exactly one)."
            )
        return next(iter(self._models))

    def frame_placement(self, name: str | None, frame: str, q: np.ndarray) -> pin.SE3:
        """World placement of frame ``frame`` of the shown model ``name`` at q."""
        name = self._default_model(name)
        model = self._models[name][0]
        fid = model.frame_id(frame)
        data = model.model.createData()
        pin.framesForwardKinematics(model.model, data, model.check_configuration(q))
        return data.oMf[fid].copy()

    # -- scene ------------------------------------------------------------------------------
    def show_scene(self, scene: Any, *, markers: bool = True, marker_size: float = 0.08) -> None:
        """Draw the scene's obstacles (coloured) and, if ``markers``, its named markers (triads)."""
        for ob in [*_obstacles(scene), *(getattr(scene, "movables", None) or [])]:
            self.add_shape(
                f"scene/{_safe(ob.name)}",
                _obstacle_geometry(ob),
                ob.placement,
                getattr(ob, "color", None),
            )
        if markers:
            for mname, M in (getattr(scene, "markers", None) or {}).items():
                self.show_triad(f"scene_markers/{_safe(mname)}", M, marker_size)

    # -- overlays ---------------------------------------------------------------------------
    def show_triad(
        self, path: str, placement: pin.SE3 | np.ndarray, length: float = 0.1, width: float = 3
    ) -> str:
        """An RGB (x, y, z) axis triad of ``length`` (m) at ``placement``."""
        pos = np.array(
            [[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 1]], dtype=np.float32
        ).T * float(length)
        col = np.array(
            [[1, 0, 0], [1, 0.6, 0], [0, 1, 0], [0.6, 1, 0], [0, 0, 1], [0, 0.6, 1]],
            dtype=np.float32,
        ).T
        self[path].set_object(
            mg.LineSegments(
                mg.PointsGeometry(position=pos, color=col),
                mg.LineBasicMaterial(linewidth=width, vertexColors=True),
            )
        )
        self[path].set_transform(_homogeneous(placement))
        return path

    def show_frames(
        self,
        q: np.ndarray,
        frames: Iterable[str] | None = None,
        *,
        name: str | None = None,
        length: float = 0.1,
    ) -> list[str]:
        """Triads at the model's frames of interest (or ``frames``) at configuration q; they
        follow the frames in :meth:`display` and :meth:`animate`."""
        name = self._default_model(name)
        model = self._models[name][0]
        frames = list(model.frames_of_interest if frames is None else frames)
        data = model.model.createData()
        pin.framesForwardKinematics(model.model, data, model.check_configuration(q))
        paths = []
        for f in frames:
            path = f"overlays/frames/{_safe(name)}/{_safe(f)}"
            self.show_triad(path, data.oMf[model.frame_id(f)].homogeneous, length)
            self._attached[path] = (name, f)
            paths.append(path)
        return paths

    def show_target(
        self,
        name: str,
        target: pin.SE3 | np.ndarray,
        *,
        radius: float = 0.02,
        color: Any = None,
        triad: float | None = 0.06,
    ) -> str:
        """A target: a small sphere of ``radius`` (m) and, for a placement, a triad."""
        path = f"overlays/targets/{_safe(name)}"
        T = _homogeneous(target)
        self._place_parts(path, [("", mg.Sphere(radius), np.eye(4))], _material(color, 0xDD22DD), T)
        if triad and isinstance(target, (pin.SE3, np.ndarray)) and np.shape(target) != (3,):
            self.show_triad(f"{path}/triad", np.eye(4), triad)
        return path

    def show_vision_cone(
        self,
        eyes: pin.SE3 | np.ndarray | None = None,
        *,
        half_angle: float = 0.5,
        length: float = 1.0,
        color: Any = None,
        opacity: float = 0.25,
        model: str | None = None,
        frame: str = "eyes",
        q: np.ndarray | None = None,
        path: str = "overlays/vision_cone",
    ) -> str:
        """The vision cone: apex at the eyes, axis along the eyes' +x, ``half_angle`` rad.

        Give the eyes placement directly, or ``q`` (and the shown ``model`` and its ``frame``):
        then :meth:`display` and :meth:`animate` move the cone with that frame.
        """
        v, f = vision_cone_mesh(half_angle, length)
        mat = _material(color, COLORS["cone"], opacity, basic=True)
        mat.side = 2  # THREE.DoubleSide: visible from inside too
        self[path].set_object(mg.TriangularMeshGeometry(v, f), mat)
        if eyes is None:
            if q is None:
                raise InvalidInputError("give the eyes placement, or q (and model/frame).")
            mname = self._default_model(model)
            self._attached[path] = (mname, frame)
            eyes = self.frame_placement(mname, frame, q)
        self[path].set_transform(_homogeneous(eyes))
        return path

    def show_sight(
        self,
        p_eye: np.ndarray,
        p_target: np.ndarray,
        scene: Any = None,
        *,
        name: str = "sight",
        radius: float = 0.004,
        **occlusion: Any,
    ) -> list[str]:
        """The sight segment eye → target: green if free, red if the scene occludes it.

        Returns the blocking obstacles' names (:func:`sight_occluded`).
        """
        blocked = sight_occluded(scene, p_eye, p_target, **occlusion) if scene is not None else []
        col = COLORS["sight_blocked"] if blocked else COLORS["sight_free"]
        self._segment(f"overlays/{_safe(name)}", p_eye, p_target, radius, col)
        return blocked

    def _segment(self, path: str, p0, p1, radius: float, color: Any, opacity=None) -> None:
        p0 = np.asarray(p0, dtype=float)
        p1 = np.asarray(p1, dtype=float)
        d = p1 - p0
        L = float(np.linalg.norm(d))
        if L < 1e-12:
            raise InvalidInputError("segment of zero length.")
        T = np.eye(4)
        T[:3, :3] = rotation_z_to(d)
        T[:3, 3] = 0.5 * (p0 + p1)
        self._place_parts(
            path, [("", mg.Cylinder(L, radius), _Y_TO_Z)], _material(color, 0, opacity), T
        )

    def show_guide_axis(
        self,
        name: str,
        point: np.ndarray,
        direction: np.ndarray,
        *,
        length: float = 0.6,
        radius: float = 0.006,
        color: Any = None,
        opacity: float | None = None,
    ) -> str:
        """A guide axis: a cylinder of ``length`` (m) centred on ``point``, along ``direction``."""
        u = np.asarray(direction, dtype=float)
        if u.shape != (3,) or not (np.all(np.isfinite(u)) and np.any(u)):
            raise InvalidInputError(f"direction {direction!r} must be a finite, non-zero 3-vector.")
        u = u / np.linalg.norm(u)
        p = np.asarray(point, dtype=float)
        path = f"overlays/guides/{_safe(name)}"
        col = color if color is not None else COLORS["guide"]
        self._segment(path, p - 0.5 * length * u, p + 0.5 * length * u, radius, col, opacity)
        return path

    def show_mechanism(
        self,
        name: str,
        bodies: Sequence[tuple[str, Any, pin.SE3 | np.ndarray]],
        *,
        color: Any = None,
        opacity: float | None = 0.8,
    ) -> list[str]:
        """A virtual mechanism as bodies ``(body_name, coal shape, world placement)``."""
        return [
            self.add_shape(
                f"overlays/mechanisms/{_safe(name)}/{_safe(b)}",
                g,
                M,
                color if color is not None else COLORS["mechanism"],
                opacity,
            )
            for b, g, M in bodies
        ]

    def show_contacts(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        forces: np.ndarray | None = None,
        *,
        name: str = "contacts",
        force_scale: float = 0.01,
        normal_length: float = 0.08,
        radius: float = 0.004,
    ) -> list[str]:
        """Contact points (spheres), unit normals (cyan arrows of ``normal_length`` m) and force
        magnitudes (orange arrows of ``force_scale * |f|`` m along the normal, ``f`` in N)."""
        P = np.atleast_2d(np.asarray(points, dtype=float))
        Nn = np.atleast_2d(np.asarray(normals, dtype=float))
        if P.shape[1] != 3 or Nn.shape != P.shape:
            raise InvalidInputError("points and normals must both be (k, 3) arrays.")
        F = np.zeros(len(P)) if forces is None else np.asarray(forces, dtype=float).reshape(-1)
        if F.shape != (len(P),) or not np.all(np.isfinite(F)):
            raise InvalidInputError("forces must be k finite magnitudes (N).")
        self[f"overlays/{name}"].delete()
        paths = []
        for k, (p, n, f) in enumerate(zip(P, Nn, F, strict=True)):
            base = f"overlays/{name}/{k}"
            T = np.eye(4)
            T[:3, :3] = rotation_z_to(n)
            T[:3, 3] = p
            self._place_parts(
                f"{base}/point", [("", mg.Sphere(2 * radius), np.eye(4))], _material(0xFF6600, 0), T
            )
            self._place_parts(
                f"{base}/normal",
                _arrow_parts(normal_length, 0.5 * radius),
                _material(COLORS["normal"], 0),
                T,
            )
            if abs(f) * force_scale > 1e-4:
                Tf = T.copy()
                if f < 0:
                    Tf[:3, :3] = rotation_z_to(-np.asarray(n))
                self._place_parts(
                    f"{base}/force",
                    _arrow_parts(abs(f) * force_scale, radius),
                    _material(COLORS["contact"], 0),
                    Tf,
                )
            paths.append(base)
        return paths

    def show_path(
        self, name: str, points: np.ndarray, *, color: Any = None, width: float = 2
    ) -> str:
        """A polyline through ``points`` (N, 3) (m), e.g. a frame's path over a run."""
        P = np.asarray(points, dtype=np.float32)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
            raise InvalidInputError("a path needs an (N >= 2, 3) array of points.")
        rgb, _ = _color(color, COLORS["path"])
        path = f"overlays/paths/{_safe(name)}"
        self[path].set_object(
            mg.Line(mg.PointsGeometry(P.T), mg.LineBasicMaterial(color=rgb, linewidth=width))
        )
        return path

    # -- animation and export ---------------------------------------------------------------
    def animate(
        self,
        trajectory: Any,
        q: np.ndarray | None = None,
        *,
        name: str | None = None,
        fps: float = MAX_FPS,
        frame_paths: Iterable[str] = (),
        progress: bool | None = None,
        repetitions: int = 1,
        play: bool = True,
        sight_target: np.ndarray | None = None,
        sight_scene: Any = None,
        sight_frame: str = "eyes",
        frame_hook: Callable[[Any, int], None] | None = None,
        marker_tracks: np.ndarray | None = None,
        marker_radius: float = 0.012,
    ) -> int:
        """Set a meshcat animation of model ``name`` along a trajectory; returns the frame count.

        ``trajectory`` is an object with ``t`` (N,) and ``q`` (N, nq) (a
        :class:`manikin.Trajectory`), a ``(t, q)`` tuple, or ``t`` with ``q`` given.
        The record is resampled to ``fps`` ≤ 30 frames per second (:func:`resample_indices`).
        ``frame_paths`` names frames whose paths are drawn as polylines (all samples).
        A tqdm bar (stderr) shows progress when ``progress`` is True, or None and K > 200.
        With ``sight_target`` (a world point, m), the sight segment from ``sight_frame`` to it is
        animated too, green or red in each frame by :func:`sight_occluded` against
        ``sight_scene``; the per-frame result is kept in :attr:`sight_log` as
        ``(time, blocking obstacle names)``.
        ``frame_hook(frame, k)``, if given, is called in every animation frame with the meshcat
        frame visualizer and the index k of the trajectory sample shown (to animate more
        properties, e.g. the part-score colours of :mod:`manikin.analysis.ergonomics.view`).
        ``marker_tracks`` (N, n, 3) [m], one row per trajectory sample: recorded points (motion
        capture markers) drawn as small spheres beside the model, hidden where NaN.
        """
        name = self._default_model(name)
        model = self._models[name][0]
        t, Q = _tq(trajectory, q)
        if Q.shape[1] != model.nq:
            raise InvalidInputError(
                f"trajectory has nq={Q.shape[1]} but model {model.name!r} has nq={model.nq}; "
                "pick the model the trajectory was recorded with (--model)."
            )
        idx, frame_no = _clip_frames(t, fps)
        anim = Animation(default_framerate=fps)
        target, sight_fid = None, None
        if sight_target is not None:
            target = np.asarray(sight_target, dtype=float).reshape(3)
            sight_fid = model.frame_id(sight_frame)
            self._draw_sight_segments()
            self.sight_log: list[tuple[float, list[str]]] = []
        tracks = None
        if marker_tracks is not None:
            tracks = self._draw_marker_spheres(marker_tracks, len(t), marker_radius)
        attached = [(p, f) for p, (m, f) in self._attached.items() if m == name]
        att_fids = [model.frame_id(f) for _, f in attached]
        data = model.model.createData()
        for k in _frame_iterator(len(idx), progress):
            qk = Q[idx[k]]
            with anim.at_frame(self._vis, int(frame_no[k])) as fr:
                for path, T in self.placements(name, qk):
                    fr[path].set_transform(T)
                if attached or sight_fid is not None:
                    pin.framesForwardKinematics(model.model, data, qk)
                for (apath, _), fid in zip(attached, att_fids, strict=True):
                    fr[apath].set_transform(data.oMf[fid].homogeneous)
                if tracks is not None:
                    _pose_marker_spheres(fr, tracks[idx[k]])
                if sight_fid is not None:
                    p_eye = data.oMf[sight_fid].translation
                    blocked = sight_occluded(sight_scene, p_eye, target) if sight_scene else []
                    self.sight_log.append((float(t[idx[k]]), blocked))
                    _pose_sight_segments(fr, p_eye, target, blocked)
                if frame_hook is not None:
                    frame_hook(fr, int(idx[k]))
        for f in frame_paths:
            self._show_frame_path(name, model, data, Q, f)
        from meshcat.commands import SetAnimation

        self._send(SetAnimation(anim, play=play, repetitions=repetitions))
        return len(idx)

    def _draw_sight_segments(self) -> None:
        """The two animated sight segments (free: green, blocked: red), unit length along z;
        :func:`_pose_sight_segments` places, stretches and shows one of them in each frame."""
        for kind in ("free", "blocked"):
            col = COLORS["sight_free" if kind == "free" else "sight_blocked"]
            self._place_parts(
                f"overlays/sight_anim/{kind}",
                [("", mg.Cylinder(1.0, 0.004), _Y_TO_Z)],
                _material(col, 0),
                None,
            )

    def _draw_marker_spheres(
        self, marker_tracks: np.ndarray, n_samples: int, radius: float
    ) -> np.ndarray:
        """Check ``marker_tracks`` is (n_samples, n, 3) and draw one sphere per marker; returns
        the tracks as a float array."""
        tracks = np.asarray(marker_tracks, dtype=float)
        if tracks.ndim != 3 or tracks.shape[0] != n_samples or tracks.shape[2] != 3:
            raise InvalidInputError(
                f"marker_tracks has shape {tracks.shape}; expected ({n_samples}, n, 3)."
            )
        for i in range(tracks.shape[1]):
            self[f"overlays/markers/m{i}"].set_object(
                mg.Sphere(radius), _material(0xE8A33D, 0, basic=True)
            )
        return tracks

    def _show_frame_path(self, name: str, model: Any, data: Any, Q: np.ndarray, frame: str) -> None:
        """The polyline of ``frame``'s origin over every sample of ``Q`` (forward kinematics)."""
        fid = model.frame_id(frame)
        pts = []
        for qk in Q:
            pin.framesForwardKinematics(model.model, data, qk)
            pts.append(data.oMf[fid].translation.copy())
        self.show_path(f"{name}_{frame}", np.array(pts))

    def static_html(self) -> str:
        """The whole scene (and animation) as one self-contained HTML page (three.js inlined)."""
        self._check_open()
        return self._vis.static_html()

    def save_html(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write :meth:`static_html` to ``path``; refuses to replace a file unless ``overwrite``."""
        p = Path(path)
        if p.exists() and not overwrite:
            raise InvalidInputError(
                f"{str(p)!r} exists; pass overwrite=True (CLI: --overwrite) to replace it."
            )
        if p.parent and not p.parent.is_dir():
            raise InvalidInputError(f"folder {str(p.parent)!r} does not exist; create it first.")
        p.write_text(self.static_html(), encoding="utf-8")
        return p


def _clip_frames(t: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``t`` shown at ``fps`` (:func:`resample_indices`) and their integer
    frame numbers in the clip; an off-grid last sample replaces the frame it rounds onto."""
    times, idx = resample_indices(t, fps)
    frame_no = np.round((times - times[0]) * fps).astype(int)
    keep = np.append(frame_no[1:] != frame_no[:-1], True)
    return idx[keep], frame_no[keep]


def _frame_iterator(n_frames: int, progress: bool | None) -> Iterable:
    """``range(n_frames)``, wrapped in a tqdm bar (stderr) when ``progress`` is True, or None
    and there are more than 200 frames."""
    iterator: Iterable = range(n_frames)
    if progress or (progress is None and n_frames > 200):
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="animation frames", unit="frame", file=sys.stderr)
    return iterator


def _pose_marker_spheres(fr: Any, points: np.ndarray) -> None:
    """In animation frame ``fr``: each marker sphere at its point (m), hidden where NaN."""
    for i, x in enumerate(points):
        node = fr[f"overlays/markers/m{i}"]
        ok = bool(np.all(np.isfinite(x)))
        if ok:
            T = np.eye(4)
            T[:3, 3] = x
            node.set_transform(T)
        node.set_property("visible", "boolean", ok)


def _pose_sight_segments(fr: Any, p_eye: np.ndarray, target: np.ndarray, blocked: list) -> None:
    """In animation frame ``fr``: both sight segments from ``p_eye`` to ``target`` (m), the
    red one visible when ``blocked`` names an obstacle, the green one otherwise."""
    T = np.eye(4)
    T[:3, :3] = rotation_z_to(target - p_eye)
    T[:3, 3] = 0.5 * (p_eye + target)
    length = float(np.linalg.norm(target - p_eye))
    for kind, vis in (("free", not blocked), ("blocked", bool(blocked))):
        node = fr[f"overlays/sight_anim/{kind}"]
        node.set_transform(T)
        node.set_property("scale", "vector3", [1.0, 1.0, length])
        node.set_property("visible", "boolean", vis)


def _safe(name: str) -> str:
    """A meshcat path component: no slashes."""
    return str(name).replace("/", "_").replace(" ", "_") or "_"


def _is_default_grey(rgba: np.ndarray) -> bool:
    # URDF primitives without a material come out of Pinocchio in 0.9 grey; GeometryObjects
    # built in code (the fused manikin capsules) in opaque black: neither is a chosen colour
    return bool(np.allclose(rgba[:3], [0.9, 0.9, 0.9], atol=0.02) or np.allclose(rgba[:3], 0.0))


def _rgba(color: Any, opacity: float | None) -> list[float]:
    v, a = _color(color, 0xFFFFFF)
    return [((v >> 16) & 255) / 255, ((v >> 8) & 255) / 255, (v & 255) / 255, opacity or a]


# --------------------------------------------------------------------------------------------
# `manikin view`
# --------------------------------------------------------------------------------------------
#: Model shown with a scene when ``--model`` is not given.
DEFAULT_VIEW_MODEL = "manikin_m50"


def show_balance(
    viewer: Viewer, trajectory: Any, *, floor_z: float = 0.0, name: str = "balance"
) -> dict[str, Any]:
    """Draw a run's balance record (channels ``com``, ``support_polygon``,
    ``support_polygon_count`` of :class:`manikin.constraints.balance.Balance`) on the floor ``z =
    floor_z``
    (m): the path of the CoM's horizontal projection (blue), the support polygon of the first
    (grey) and the last sample (green), and the last CoM projection (a sphere, red if outside
    the last polygon).  Returns the meshcat paths and whether the last CoM is inside."""
    ch = getattr(trajectory, "channels", {})
    missing = [c for c in ("com", "support_polygon", "support_polygon_count") if c not in ch]
    if missing:
        raise InvalidInputError(
            f"the trajectory has no balance channels {missing}; record it with a "
            "manikin.constraints.balance.Balance in the constraint stage's extra providers."
        )
    com = np.asarray(ch["com"], dtype=float)
    poly = np.asarray(ch["support_polygon"], dtype=float)
    cnt = np.asarray(ch["support_polygon_count"]).astype(int).reshape(-1)
    z = float(floor_z) + 0.002  # just above the floor, so the lines are not hidden by it
    pts = np.column_stack([com[:, 0], com[:, 1], np.full(len(com), z)])
    paths = {"com_path": viewer.show_path(f"{name}_com", pts, color=0x2255DD, width=3)}
    for tag, k, col in (("first", 0, 0x888888), ("last", len(cnt) - 1, 0x22AA44)):
        V = poly[k, : cnt[k]]
        ring = np.column_stack([V[:, 0], V[:, 1], np.full(len(V), z)])
        ring = np.vstack([ring, ring[:1]])
        paths[f"polygon_{tag}"] = viewer.show_path(f"{name}_polygon_{tag}", ring, color=col)
    V = poly[-1, : cnt[-1]]
    E = np.roll(V, -1, axis=0) - V
    c = com[-1, :2]
    inside = bool(np.all(E[:, 0] * (c[1] - V[:, 1]) - E[:, 1] * (c[0] - V[:, 0]) >= 0.0))
    T = np.eye(4)
    T[:3, 3] = [c[0], c[1], z]
    path = f"overlays/{_safe(name)}_com"
    viewer._place_parts(
        path,
        [("", mg.Sphere(0.012), np.eye(4))],
        _material(0x2255DD if inside else 0xEE2222, 0),
        T,
    )
    paths["com_point"] = path
    return {"paths": paths, "com_inside_last": inside}


def build_view(
    viewer: Viewer,
    target: str | os.PathLike,
    *,
    model: str | None = None,
    geometry: str = "collision",
    fps: float = MAX_FPS,
    progress: bool | None = None,
    vision_cone: bool = True,
    look_at: str | None = None,
    scene: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Fill ``viewer`` with what ``manikin view TARGET`` shows; return a short description.

    ``target`` is a trajectory file (``.npz`` written by :meth:`manikin.Trajectory.save`:
    its model and scene come from its metadata, the run is animated) or a scene (bundled name or
    ``.toml`` path: shown with ``model``, default :data:`DEFAULT_VIEW_MODEL`, at its neutral
    configuration; ``model="none"`` shows the scene alone).  A model with an ``eyes`` frame gets
    its vision cone and, with ``look_at`` (a scene marker name), the sight segment to that marker,
    animated and coloured by occlusion along a trajectory.

    The scene of a trajectory: ``scene`` (a bundled name or ``.toml`` path) when given, else the
    description recorded in the run (``scene_description``, see
    :func:`manikin.sim.trajectory.scene_metadata`), else the bundled scene of the recorded name.  A
    ``scene`` whose description hash differs from the recorded ``scene_sha256`` is used with a
    warning.  ``scene`` is refused when ``target`` is itself a scene.
    """
    from manikin.scene.description import load_scene

    s = os.fspath(target)
    info: dict[str, Any] = {"target": s}
    traj = None
    if s.endswith(".npz"):
        traj = _load_view_trajectory(s, info)
        meta = traj.metadata or {}
        model = model or meta.get("model")
        if not model:
            raise InvalidInputError(
                f"trajectory {s!r} does not name its model in its metadata; pass --model NAME."
            )
        scene = _trajectory_scene(s, meta, scene)
    else:
        if scene is not None:
            raise InvalidInputError(
                f"--scene is for a trajectory (.npz); {s!r} is shown as a scene already. Give "
                "either a scene or a run with --scene."
            )
        scene = load_scene(s)
        model = model or DEFAULT_VIEW_MODEL
    pts = _show_view_scene(viewer, scene, info)
    if model and model.lower() != "none":
        pts += _show_view_model(
            viewer,
            model,
            scene,
            traj,
            info,
            geometry=geometry,
            fps=fps,
            progress=progress,
            vision_cone=vision_cone,
            look_at=look_at,
        )
    if pts:
        viewer.frame_points(np.array(pts))
    return info


def _load_view_trajectory(s: str, info: dict[str, Any]) -> Any:
    """The run saved at ``s``; its tank summary (and the run) go into ``info`` when it has
    energy tanks."""
    from manikin.sim.trajectory import Trajectory
    from manikin.viz.tanks import tank_summary

    traj = Trajectory.load(s)
    tank = tank_summary(traj)
    if tank is not None:
        info["tank"] = tank
        info["_trajectory"] = traj
    return traj


def _trajectory_scene(s: str, meta: dict[str, Any], scene_arg: str | os.PathLike | None) -> Any:
    """The scene to show with the run at ``s`` of metadata ``meta``: ``scene_arg`` (warning
    when its hash differs from the recorded one), else the recorded description, else the
    bundled scene of the recorded name, else None (see :func:`build_view`)."""
    import warnings

    from manikin.scene.description import load_scene, scene_from_dict
    from manikin.sim.trajectory import scene_metadata

    scene_name = meta.get("scene")
    recorded = meta.get("scene_description")
    if scene_arg is not None:
        scene = load_scene(scene_arg)
        want, got = meta.get("scene_sha256"), scene_metadata(scene).get("scene_sha256")
        if want and got != want:
            warnings.warn(
                f"the scene {os.fspath(scene_arg)!r} differs from the one run {s!r} recorded "
                f"({scene_name!r}, sha256 {want[:12]}…, from {meta.get('scene_source')!r}); "
                "showing the given scene. Omit --scene to show the recorded one.",
                UserWarning,
                stacklevel=3,  # the caller of build_view
            )
        return scene
    if isinstance(recorded, dict):
        return scene_from_dict(recorded)
    if scene_name:
        try:
            return load_scene(scene_name)
        except SceneFileError as exc:
            raise SceneFileError(
                f"trajectory {s!r} names the scene {scene_name!r} but does not hold its "
                f"description (written by an older manikin) and it is not a bundled scene "
                f"({exc}). Pass the scene file: --scene FILE.toml."
            ) from exc
    return None


def _show_view_scene(viewer: Viewer, scene: Any, info: dict[str, Any]) -> list[np.ndarray]:
    """Draw ``scene`` (if any), note its name and obstacles in ``info``; returns the positions
    (m) of its bounded objects, for framing the camera."""
    pts = []
    if scene is not None:
        viewer.show_scene(scene)
        info["scene"] = scene.name
        info["obstacles"] = [o.name for o in scene.obstacles]
        for o in (*scene.obstacles, *scene.movables):
            if o.shape not in ("plane", "halfspace"):
                pts.append(np.asarray(o.placement.translation))
    return pts


def _show_view_model(
    viewer: Viewer,
    model: str,
    scene: Any,
    traj: Any,
    info: dict[str, Any],
    *,
    geometry: str,
    fps: float,
    progress: bool | None,
    vision_cone: bool,
    look_at: str | None,
) -> list[np.ndarray]:
    """Draw model ``model`` at the run's first sample (or its neutral configuration) with its
    frames, vision cone and sight to marker ``look_at``; animate it along ``traj`` if given.
    Notes what it shows in ``info``; returns the positions (m) of the model's parts."""
    from manikin.model.loading import load_model

    m = load_model(model)
    q0 = traj.q[0] if traj is not None else m.neutral()
    name = viewer.show_model(m, q0, geometry=geometry)
    info["model"] = m.name
    pts = [T[:3, 3] for _, T in viewer.placements(name, q0)]
    viewer.show_frames(q0, name=name, length=0.08)
    if m.model.existFrame("eyes") and vision_cone:
        viewer.show_vision_cone(model=name, frame="eyes", q=q0, half_angle=0.5, length=0.6)
    target, eye = None, "eyes"
    if look_at is not None:
        if scene is None:
            raise InvalidInputError("--look-at needs a scene (the trajectory names none).")
        eye = "eyes" if m.model.existFrame("eyes") else "camera"
        target = scene.marker(look_at).translation
        if traj is None:
            p_eye = viewer.frame_placement(name, eye, q0).translation
            info["sight_blocked_by"] = viewer.show_sight(p_eye, target, scene)
    if traj is not None:
        _animate_view_run(viewer, m, name, traj, scene, target, eye, info, fps, progress)
    return pts


def _animate_view_run(
    viewer: Viewer,
    m: Any,
    name: str,
    traj: Any,
    scene: Any,
    target: np.ndarray | None,
    eye: str,
    info: dict[str, Any],
    fps: float,
    progress: bool | None,
) -> None:
    """Animate model ``name`` along ``traj`` (with the path of its tool frame, the sight to
    ``target`` from frame ``eye``, and the balance record if it has one); notes the frame
    count, duration, balance and blocked-sight frames in ``info``."""
    frames = [f for f in ("right_tool", "tool") if m.model.existFrame(f)][:1]
    info["frames"] = viewer.animate(
        traj,
        name=name,
        fps=fps,
        frame_paths=frames,
        progress=progress,
        sight_target=target,
        sight_scene=scene,
        sight_frame=eye,
    )
    info["duration"] = float(traj.t[-1] - traj.t[0])
    if "com" in traj.channels and "support_polygon" in traj.channels:
        info["balance"] = show_balance(viewer, traj)["com_inside_last"]
    if target is not None:
        info["sight_blocked_frames"] = sum(bool(b) for _, b in viewer.sight_log)


def run_view(
    target: str | os.PathLike,
    *,
    model: str | None = None,
    html: str | os.PathLike | None = None,
    overwrite: bool = False,
    fps: float = MAX_FPS,
    geometry: str = "collision",
    wait: bool = True,
    look_at: str | None = None,
    scene: str | os.PathLike | None = None,
) -> int:
    """``manikin view``: write the HTML animation (``html``) or serve a live viewer.

    Live: prints the URL and blocks until Ctrl-C or SIGTERM (``wait=False`` returns at once,
    for tests); the server subprocess is always ended (SIGTERM / SIGHUP end the command with
    exit code 143 / 129 after closing the server).  Refuses to replace an existing ``html`` file
    unless ``overwrite``.  ``scene``: see :func:`build_view`.  Returns the exit code 0.
    """
    with _signals_exit():
        return _run_view(
            target,
            model=model,
            html=html,
            overwrite=overwrite,
            fps=fps,
            geometry=geometry,
            wait=wait,
            look_at=look_at,
            scene=scene,
        )


@contextlib.contextmanager
def _signals_exit():
    """While inside: SIGTERM and SIGHUP raise ``SystemExit(128 + signum)`` so that ``with`` blocks
    and ``finally`` clauses (the meshcat server's shutdown) run.  Main thread only (elsewhere
    Python cannot install handlers; nothing is changed)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum, frame):
        raise SystemExit(128 + signum)

    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            previous[sig] = signal.signal(sig, _exit)
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def _run_view(
    target: str | os.PathLike,
    *,
    model: str | None,
    html: str | os.PathLike | None,
    overwrite: bool,
    fps: float,
    geometry: str,
    wait: bool,
    look_at: str | None,
    scene: str | os.PathLike | None,
) -> int:
    if html is not None:
        out = Path(html)
        if out.exists() and not overwrite:
            raise InvalidInputError(
                f"{str(out)!r} exists; pass --overwrite to replace it or choose another file."
            )
    with Viewer(quiet=True) as v:
        info = build_view(
            v,
            target,
            model=model,
            geometry=geometry,
            fps=fps,
            progress=None if html else False,
            look_at=look_at,
            scene=scene,
        )
        if "sight_blocked_by" in info:
            b = info["sight_blocked_by"]
            print(f"sight to {look_at!r}: " + (f"blocked by {b}" if b else "free"))
        if "sight_blocked_frames" in info:
            print(f"sight to {look_at!r} blocked in {info['sight_blocked_frames']} frames")
        if "tank" in info:  # hook: a tanked run (manikin.control.tanks) gets its numbers and a plot
            tk = info["tank"]
            print(
                f"energy tank: min T = {tk['min_T']:.4g} J, final T = {tk['final_T']:.4g} J, "
                f"strict priority kept {100 * tk['kept_fraction']:.1f} % of the steps"
            )
            if html is not None:
                from manikin.viz.tanks import plot_tank

                png = Path(html).with_suffix(".tank.png")
                plot_tank(info["_trajectory"], png, overwrite=overwrite)
                print(f"wrote {png} (tank level, gate, drawn power)")
        if html is not None:
            p = v.save_html(html, overwrite=overwrite)
            size = p.stat().st_size
            what = f", {info['frames']} frames" if "frames" in info else ""
            print(f"wrote {p} ({size / 1e6:.2f} MB{what})")
            return 0
        print(f"meshcat viewer: {v.url} (server pid {v.pid})")
        print("open it in a browser; press Ctrl-C to stop", flush=True)
        if wait:
            import time

            try:
                while v.server_proc.poll() is None:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                print("stopped", file=sys.stderr)
    return 0
