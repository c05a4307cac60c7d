"""Scenes: static obstacles, movable objects and named markers, read from a small TOML file.

A scene file (see ``docs/scenes.md`` for the full reference) holds

* a ``[scene]`` table: ``name``, ``description``;
* ``[[obstacle]]`` entries: ``name``, ``shape`` (``box``, ``sphere``, ``cylinder``, ``capsule``,
  ``halfspace``, ``plane``, ``mesh``), the shape's dimensions as keys of the same table, a
  placement (``xyz`` in m, and ``rpy`` in rad *or* ``quat = [x, y, z, w]``) and an optional
  ``color = [r, g, b, a]``;
* ``[[movable]]`` entries: same format as obstacles; objects a manikin carries (not static
  obstacles, so :class:`manikin.scene.collision.CollisionChecker` does not include them);
* ``[[marker]]`` entries: a named placement with a ``description`` (and optional ``size``), e.g. a
  wall's drilling ``hole`` whose +x axis is the drilling axis.

The placement ``M = (R, p)`` maps the shape's own coordinates to world coordinates,
``x_world = R x_local + p``; ``rpy`` is the URDF convention ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
Shape conventions are coal's: a box is centred with full edge lengths ``size``; a cylinder and a
capsule are centred with their axis along local z and ``length`` the full length of the
cylindrical part (a capsule adds a hemisphere of ``radius`` at each end); a halfspace is the solid
``{x : normal·x <= offset}`` in local coordinates; a plane is the two-sided surface
``normal·x = offset``.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.errors import SceneFileError, ShapeError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

#: Dimension keys each shape needs (all required) and optional keys.
SHAPES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "box": (("size",), ()),
    "sphere": (("radius",), ()),
    "cylinder": (("radius", "length"), ()),
    "capsule": (("radius", "length"), ()),
    "halfspace": (("normal",), ("offset",)),
    "plane": (("normal",), ("offset",)),
    "mesh": (("path",), ("scale", "convex")),
}

#: Bundled scene names (files ``robots/scenes/<name>.toml``).
BUNDLED_SCENES = ("table", "wall", "aircraft_trap", "cockpit_trap")

_PLACEMENT_KEYS = ("xyz", "rpy", "quat")
_OBJECT_KEYS = ("name", "shape", "color", *_PLACEMENT_KEYS)
_MARKER_KEYS = ("name", "description", "size", *_PLACEMENT_KEYS)


@dataclass
class Obstacle:
    """One named rigid shape with a world placement.

    ``params`` holds the shape's dimensions in metres (``size`` as a 3-vector, ``radius``,
    ``length``, ``normal`` unit 3-vector and ``offset``, or ``path``/``scale``/``convex`` for
    meshes, the path absolute).
    """

    name: str
    shape: str
    params: dict[str, Any]
    placement: pin.SE3
    color: tuple[float, float, float, float] | None = None

    def geometry(self):
        """The coal collision geometry of this shape (in its own local frame).

        Meshes are read with coal's mesh loader (STL, OBJ, DAE, …) and scaled per axis; with
        ``convex = true`` the mesh is replaced by its convex hull (computed with scipy), which
        gives signed (negative) distances when penetrating; otherwise the triangle soup is kept
        and distances are those to the surface.
        """
        import coal

        p = self.params
        if self.shape == "box":
            return coal.Box(*[float(v) for v in p["size"]])
        if self.shape == "sphere":
            return coal.Sphere(float(p["radius"]))
        if self.shape == "cylinder":
            return coal.Cylinder(float(p["radius"]), float(p["length"]))
        if self.shape == "capsule":
            return coal.Capsule(float(p["radius"]), float(p["length"]))
        if self.shape == "halfspace":
            return coal.Halfspace(np.asarray(p["normal"], float), float(p.get("offset", 0.0)))
        if self.shape == "plane":
            return coal.Plane(np.asarray(p["normal"], float), float(p.get("offset", 0.0)))
        if self.shape == "mesh":
            scale = np.asarray(p.get("scale", [1.0, 1.0, 1.0]), float)
            try:
                bvh = coal.MeshLoader().load(str(p["path"]), scale)
            except Exception as exc:  # coal raises a bare RuntimeError/ValueError
                why = " ".join(str(exc).split())  # coal's message spans several lines
                if "message:" in why:
                    why = why.split("message:", 1)[1].strip()
                why = why.rstrip(". ")
                raise SceneFileError(
                    f"obstacle {self.name!r}: cannot load mesh {str(p['path'])!r}: {why}. "
                    "Give a readable STL, OBJ or DAE file."
                ) from exc
            if p.get("convex", False):
                return convex_hull(np.asarray(bvh.vertices(), float))
            return bvh
        raise ShapeError(f"unknown shape {self.shape!r}; known shapes: {sorted(SHAPES)}.")

    def to_dict(self) -> dict[str, Any]:
        """TOML-ready dictionary (``xyz``, ``quat = [x, y, z, w]``)."""
        d: dict[str, Any] = {"name": self.name, "shape": self.shape}
        for k, v in self.params.items():
            d[k] = _plain(v)
        d.update(_placement_dict(self.placement))
        if self.color is not None:
            d["color"] = [float(c) for c in self.color]
        return d


def convex_hull(points: np.ndarray):
    """A ``coal.Convex`` of the convex hull of ``points`` (n, 3), computed with scipy."""
    import coal
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    verts = points[hull.vertices]
    remap = {int(old): new for new, old in enumerate(hull.vertices)}
    pts = coal.StdVec_Vec3s()
    for v in verts:
        pts.append(np.asarray(v, float))
    tris = coal.StdVec_Triangle()
    for simplex, eq in zip(hull.simplices, hull.equations, strict=True):
        a, b, c = (remap[int(i)] for i in simplex)
        # orient each face outward (coal expects counter-clockwise seen from outside)
        n = np.cross(verts[b] - verts[a], verts[c] - verts[a])
        if float(n @ eq[:3]) < 0:
            b, c = c, b
        tris.append(coal.Triangle(a, b, c))
    return coal.Convex(pts, tris)


@dataclass
class Scene:
    """A scene: static ``obstacles``, carried ``movables``, named ``markers`` (world SE3).

    ``marker_info`` holds each marker's ``description`` (and ``size`` when given).
    """

    name: str
    obstacles: list[Obstacle] = field(default_factory=list)
    markers: dict[str, pin.SE3] = field(default_factory=dict)
    source: Path | None = None
    description: str = ""
    movables: list[Obstacle] = field(default_factory=list)
    marker_info: dict[str, dict[str, Any]] = field(default_factory=dict)

    def obstacle(self, name: str) -> Obstacle:
        """The obstacle (or movable) called ``name``; :class:`SceneFileError` if absent."""
        for o in (*self.obstacles, *self.movables):
            if o.name == name:
                return o
        raise SceneFileError(
            f"scene {self.name!r} has no obstacle or movable {name!r}; it has "
            f"{[o.name for o in (*self.obstacles, *self.movables)]}."
        )

    def marker(self, name: str) -> pin.SE3:
        """The placement of marker ``name``; :class:`SceneFileError` if absent."""
        if name not in self.markers:
            raise SceneFileError(
                f"scene {self.name!r} has no marker {name!r}; it has {sorted(self.markers)}."
            )
        return self.markers[name]

    def to_dict(self) -> dict[str, Any]:
        """TOML-ready dictionary; ``load_scene`` of its saved form gives an equal scene."""
        d: dict[str, Any] = {"scene": {"name": self.name, "description": self.description}}
        if self.obstacles:
            d["obstacle"] = [o.to_dict() for o in self.obstacles]
        if self.movables:
            d["movable"] = [o.to_dict() for o in self.movables]
        if self.markers:
            out = []
            for name, M in self.markers.items():
                m: dict[str, Any] = {"name": name}
                info = self.marker_info.get(name, {})
                if "description" in info:
                    m["description"] = str(info["description"])
                if "size" in info:
                    m["size"] = _plain(info["size"])
                m.update(_placement_dict(M))
                out.append(m)
            d["marker"] = out
        return d


# --- loading --------------------------------------------------------------------------------
def scenes_dir() -> Path:
    """Folder of the bundled scenes: ``models.repo_robots_dir() / "scenes"``."""
    from manikin.model.loading import repo_robots_dir

    return repo_robots_dir() / "scenes"


def list_scenes() -> list[str]:
    """Names of the bundled scenes found on disk (sorted)."""
    d = scenes_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def load_scene(name_or_path: str | os.PathLike) -> Scene:
    """Load a bundled scene by name (``table``, ``wall``, ``aircraft_trap``, ``cockpit_trap``)
    or any scene file by path.

    Raises :class:`SceneFileError` (missing file, malformed TOML with its line, unknown key,
    duplicate names, unknown scene name) or :class:`ShapeError` (unknown shape, non-positive or
    non-finite dimension).
    """
    s = os.fspath(name_or_path)
    p = Path(s)
    if p.suffix.lower() != ".toml" and os.sep not in s and "/" not in s:
        cand = scenes_dir() / f"{s}.toml"
        if not cand.is_file():
            import difflib

            known = list_scenes()
            close = difflib.get_close_matches(s, known, n=3, cutoff=0.5)
            hint = f" Did you mean {close}?" if close else ""
            raise SceneFileError(
                f"unknown scene {s!r}.{hint} Bundled scenes: {known}; or give the path of a "
                ".toml scene file."
            )
        p = cand
    if not p.is_file():
        raise SceneFileError(f"scene file {str(p)!r} does not exist; check the path.")
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneFileError(
            f"scene file {str(p)!r} is not valid TOML: {exc}. Fix the file at that line "
            "(see docs/scenes.md for the format)."
        ) from exc
    except UnicodeDecodeError as exc:
        raise SceneFileError(
            f"scene file {str(p)!r} is not UTF-8 text ({exc.reason} at byte {exc.start}); a scene "
            "is a TOML text file (see docs/scenes.md for the format)."
        ) from exc
    return scene_from_dict(data, source=p)


def scene_from_dict(data: Mapping[str, Any], source: Path | None = None) -> Scene:
    """Build a :class:`Scene` from the parsed TOML mapping (see :func:`load_scene`)."""
    where = f"scene file {str(source)!r}" if source else "scene"
    unknown = set(data) - {"scene", "obstacle", "movable", "marker"}
    if unknown:
        raise SceneFileError(
            f"{where}: unknown top-level tables {sorted(unknown)}; allowed are [scene], "
            "[[obstacle]], [[movable]], [[marker]]."
        )
    head = data.get("scene", {})
    if not isinstance(head, Mapping) or "name" not in head:
        raise SceneFileError(f'{where}: needs a [scene] table with name = "...".')
    bad = set(head) - {"name", "description"}
    if bad:
        raise SceneFileError(
            f"{where}: unknown keys {sorted(bad)} in [scene]; allowed: name, description."
        )
    base = source.parent if source else Path.cwd()
    scene = Scene(
        name=str(head["name"]), description=str(head.get("description", "")), source=source
    )
    # obstacles and movables share one namespace, markers another (a marker may name the
    # obstacle it marks, e.g. the table's ``table_top``)
    seen: dict[tuple[str, str], str] = {}

    def claim(name: str, kind: str) -> None:
        if not name.strip():
            raise SceneFileError(
                f"{where}: one {kind} has an empty name; give every {kind} a name."
            )
        key = ("marker" if kind == "marker" else "object", name)
        if key in seen:
            what = "markers" if kind == "marker" else "obstacles and movables"
            raise SceneFileError(
                f"{where}: duplicate name {name!r} (two {seen[key]}s); give all {what} "
                "distinct names."
            )
        seen[key] = kind

    for kind, target in (("obstacle", scene.obstacles), ("movable", scene.movables)):
        entries = data.get(kind, [])
        if not isinstance(entries, list):
            raise SceneFileError(f"{where}: use [[{kind}]] (an array of tables) for {kind}s.")
        for i, e in enumerate(entries):
            ob = _parse_object(e, where, kind, i, base)
            claim(ob.name, kind)
            target.append(ob)
    markers = data.get("marker", [])
    if not isinstance(markers, list):
        raise SceneFileError(f"{where}: use [[marker]] (an array of tables) for markers.")
    for i, e in enumerate(markers):
        ctx = f"{where}, marker #{i + 1}"
        if not isinstance(e, Mapping) or "name" not in e:
            raise SceneFileError(f'{ctx}: every [[marker]] needs name = "...".')
        ctx = f"{where}, marker {e['name']!r}"
        bad = set(e) - set(_MARKER_KEYS)
        if bad:
            raise SceneFileError(f"{ctx}: unknown keys {sorted(bad)}; allowed: {_MARKER_KEYS}.")
        name = str(e["name"])
        claim(name, "marker")
        scene.markers[name] = _parse_placement(e, ctx)
        info: dict[str, Any] = {"description": str(e.get("description", ""))}
        if "size" in e:
            info["size"] = _vector(e["size"], ctx, "size", None, positive=True)
        scene.marker_info[name] = info
    return scene


def _parse_object(e: Any, where: str, kind: str, index: int, base: Path) -> Obstacle:
    if not isinstance(e, Mapping) or "name" not in e:
        raise SceneFileError(f'{where}, {kind} #{index + 1}: needs name = "...".')
    ctx = f"{where}, {kind} {e['name']!r}"
    shape = _object_shape(e, ctx)
    params = _SHAPE_PARAMS[shape](e, ctx, base)
    color = _parse_color(e, ctx)
    return Obstacle(
        name=str(e["name"]),
        shape=shape,
        params=params,
        placement=_parse_placement(e, ctx),
        color=color,  # type: ignore[arg-type]
    )


def _object_shape(e: Mapping[str, Any], ctx: str) -> str:
    """The (lower-case) shape of object entry ``e``, after checking it is known, that ``e``
    has only the keys of an object of that shape and all the keys the shape requires."""
    if "shape" not in e:
        raise ShapeError(f"{ctx}: needs shape = one of {sorted(SHAPES)}.")
    shape = str(e["shape"]).lower()
    if shape not in SHAPES:
        raise ShapeError(f"{ctx}: unknown shape {e['shape']!r}; known shapes: {sorted(SHAPES)}.")
    required, optional = SHAPES[shape]
    allowed = set(_OBJECT_KEYS) | set(required) | set(optional)
    bad = set(e) - allowed
    if bad:
        import difflib

        close = sorted(
            {c for k in bad for c in difflib.get_close_matches(k, allowed, n=1, cutoff=0.6)}
        )
        hint = f" Did you mean {close}?" if close else ""
        raise SceneFileError(
            f"{ctx}: unknown keys {sorted(bad)} for shape {shape!r}.{hint} "
            f"Allowed: {sorted(allowed)}."
        )
    missing = [k for k in required if k not in e]
    if missing:
        raise ShapeError(f"{ctx}: shape {shape!r} needs {list(required)}; missing {missing}.")
    return shape


def _box_params(e: Mapping[str, Any], ctx: str, base: Path) -> dict[str, Any]:
    return {"size": _vector(e["size"], ctx, "size", 3, positive=True)}


def _sphere_params(e: Mapping[str, Any], ctx: str, base: Path) -> dict[str, Any]:
    return {"radius": _positive(e["radius"], ctx, "radius")}


def _round_params(e: Mapping[str, Any], ctx: str, base: Path) -> dict[str, Any]:
    """A cylinder's or capsule's radius and length (m)."""
    return {
        "radius": _positive(e["radius"], ctx, "radius"),
        "length": _positive(e["length"], ctx, "length"),
    }


def _halfspace_params(e: Mapping[str, Any], ctx: str, base: Path) -> dict[str, Any]:
    """A half-space's or plane's unit normal and offset (m): the given ``normal`` n and
    ``offset`` d (n·x = d) both divided by |n|."""
    n = _vector(e["normal"], ctx, "normal", 3)
    norm = float(np.linalg.norm(n))
    if norm < 1e-12:
        raise ShapeError(f"{ctx}: normal must be a non-zero 3-vector, got {e['normal']}.")
    return {"normal": n / norm, "offset": _finite(e.get("offset", 0.0), ctx, "offset") / norm}


def _mesh_params(e: Mapping[str, Any], ctx: str, base: Path) -> dict[str, Any]:
    """A mesh's file (relative paths from the scene file's folder ``base``), its scale (a
    number or a 3-vector) and whether it is used as its convex hull, when given."""
    path = Path(str(e["path"]))
    if not path.is_absolute():
        path = base / path
    if not path.is_file():
        raise SceneFileError(
            f"{ctx}: mesh file {str(path)!r} does not exist; paths are relative to the scene file."
        )
    params: dict[str, Any] = {"path": path}
    if "scale" in e:
        sc = e["scale"]
        params["scale"] = (
            np.full(3, _positive(sc, ctx, "scale"))
            if isinstance(sc, (int, float))
            else _vector(sc, ctx, "scale", 3, positive=True)
        )
    if "convex" in e:
        if not isinstance(e["convex"], bool):
            raise SceneFileError(f"{ctx}: convex must be true or false.")
        params["convex"] = e["convex"]
    return params


#: The reader of each shape's parameters (the keys of :data:`SHAPES`).
_SHAPE_PARAMS: dict[str, Callable[[Mapping[str, Any], str, Path], dict[str, Any]]] = {
    "box": _box_params,
    "sphere": _sphere_params,
    "cylinder": _round_params,
    "capsule": _round_params,
    "halfspace": _halfspace_params,
    "plane": _halfspace_params,
    "mesh": _mesh_params,
}


def _parse_color(e: Mapping[str, Any], ctx: str) -> tuple[float, ...] | None:
    """The entry's ``color`` as (r, g, b, a) in [0, 1] (a = 1 when not given), or None."""
    if "color" not in e:
        return None
    c = _vector(e["color"], ctx, "color", None)
    if c.size not in (3, 4) or np.any(c < 0) or np.any(c > 1):
        raise SceneFileError(f"{ctx}: color must be [r, g, b] or [r, g, b, a] in [0, 1].")
    return tuple(float(v) for v in (c if c.size == 4 else [*c, 1.0]))


def _parse_placement(e: Mapping[str, Any], ctx: str) -> pin.SE3:
    p = _vector(e.get("xyz", [0.0, 0.0, 0.0]), ctx, "xyz", 3)
    if "rpy" in e and "quat" in e:
        raise SceneFileError(f"{ctx}: give either rpy or quat, not both.")
    if "quat" in e:
        qv = _vector(e["quat"], ctx, "quat", 4)
        n = float(np.linalg.norm(qv))
        if n < 1e-9:
            raise SceneFileError(f"{ctx}: quat = [x, y, z, w] must be non-zero.")
        R = pin.Quaternion(qv / n).toRotationMatrix()
    else:
        R = pin.rpy.rpyToMatrix(_vector(e.get("rpy", [0.0, 0.0, 0.0]), ctx, "rpy", 3))
    return pin.SE3(R, p)


def _finite(v: Any, ctx: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ShapeError(f"{ctx}: {key} must be a number, got {v!r}.")
    x = float(v)
    if not math.isfinite(x):
        raise ShapeError(f"{ctx}: {key} must be finite, got {v!r}.")
    return x


def _positive(v: Any, ctx: str, key: str) -> float:
    x = _finite(v, ctx, key)
    if x <= 0:
        raise ShapeError(f"{ctx}: {key} must be positive (metres), got {v!r}; give a size > 0.")
    return x


def _vector(v: Any, ctx: str, key: str, n: int | None, positive: bool = False) -> np.ndarray:
    if not isinstance(v, (list, tuple, np.ndarray)) or (n is not None and len(v) != n):
        want = f"a list of {n} numbers" if n else "a list of numbers"
        raise SceneFileError(f"{ctx}: {key} must be {want}, got {v!r}.")
    f = _positive if positive else _finite
    return np.array([f(x, ctx, key) for x in v], dtype=float)


# --- saving ---------------------------------------------------------------------------------
def _placement_dict(M: pin.SE3) -> dict[str, list[float]]:
    q = pin.Quaternion(M.rotation).coeffs()  # x, y, z, w
    if q[3] < 0:
        q = -q
    d = {"xyz": [float(v) for v in M.translation]}
    if not np.allclose(M.rotation, np.eye(3), atol=1e-15):
        d["quat"] = [float(v) for v in q]
    return d


def _plain(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return float(v)
    return v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        import json

        return json.dumps(v, ensure_ascii=False)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_scene(scene: Scene) -> str:
    """The TOML text of ``scene`` (as :func:`save_scene` writes it)."""
    d = scene.to_dict()
    lines = ["[scene]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in d["scene"].items()]
    for kind in ("obstacle", "movable", "marker"):
        for e in d.get(kind, []):
            lines += ["", f"[[{kind}]]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in e.items()]
    return "\n".join(lines) + "\n"


def save_scene(scene: Scene, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``scene`` as TOML to ``path``; refuses to replace an existing file unless
    ``overwrite=True`` (:class:`SceneFileError`).  Mesh paths are written absolute."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise SceneFileError(
            f"{str(p)!r} exists; refusing to overwrite it. Choose another path or pass "
            "overwrite=True."
        )
    if not p.parent.is_dir():
        raise SceneFileError(
            f"cannot save the scene to {str(p)!r}: folder {str(p.parent)!r} does not exist; "
            "create it first or choose another path."
        )
    p.write_text(dumps_scene(scene), encoding="utf-8")
    return p
