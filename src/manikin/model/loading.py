"""Robot and manikin models: a Pinocchio model, its collision geometry and named frames.

A :class:`Model` bundles

* ``model`` — the :class:`pinocchio.Model` (kinematic tree, inertias, joint limits);
* ``collision_model`` — a :class:`pinocchio.GeometryModel` of coal shapes with the self-collision
  pairs of interest already registered (adjacent bodies and SRDF-disabled pairs removed);
* ``visual_model`` — the visual geometry (may equal the collision geometry);
* ``frames_of_interest`` — the named frames users drive or look through (eyes, palms, tools…).

Conventions used throughout the package
---------------------------------------
* World frame: z up; a manikin or mobile robot at its neutral configuration faces +x.
* Vision axis: the **+x axis** of an ``eyes`` or ``camera`` frame (see :data:`VISION_AXIS`).
* Jacobians are expressed in ``pin.LOCAL_WORLD_ALIGNED`` unless a function says otherwise.
* Units: metres, radians, kilograms, seconds.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from manikin.errors import (
    FrameNotFoundError,
    InputTypeError,
    InvalidInputError,
    ModelFileError,
    UnknownModelError,
)

#: Vision axis of ``eyes`` / ``camera`` frames, in the frame's own coordinates.
VISION_AXIS = np.array([1.0, 0.0, 0.0])

#: Frame names that, when present, are listed as frames of interest.
FRAMES_OF_INTEREST = (
    "eyes",
    "head",
    "pelvis",
    "left_palm",
    "right_palm",
    "left_tool",
    "right_tool",
    "left_foot",
    "right_foot",
    "camera",
    "tool",
)


#: The data package that carries the bundled models and scenes (pyproject.toml maps it onto
#: the repository's ``robots/``; the wheel ships it inside ``manikin/``).
ROBOTS_PACKAGE = "manikin._robots"


def packaged_robots_dir() -> Path | None:
    """Folder of the data package :data:`ROBOTS_PACKAGE` found through the import system
    (:func:`importlib.resources.files`), or ``None`` when it is not importable (running from a
    source checkout with only ``src/`` on ``sys.path``, nothing installed).

    In a wheel install this is ``<site-packages>/manikin/_robots``; in ``pip install -e`` it
    is the repository's ``robots/`` (setuptools' editable finder maps the package there).
    """
    import importlib.resources

    try:
        root = importlib.resources.files(ROBOTS_PACKAGE)
    except ModuleNotFoundError:
        return None
    if not isinstance(root, Path):
        raise ModelFileError(
            f"the bundled models ({ROBOTS_PACKAGE}) are not plain files on disk ({root!r}); "
            "install manikin unzipped (pip install, not a zip import)."
        )
    return root


def repo_robots_dir() -> Path:
    """Folder of the bundled robot descriptions and scenes (``arm/``, ``manikin/``, ``scenes/``).

    ``$MANIKIN_ROBOTS_DIR`` if set; else the installed data package (see
    :func:`packaged_robots_dir`); else, only when that package is not importable (``src/`` on
    ``sys.path`` without an install), ``robots/`` beside ``src/`` in the source tree.
    """
    env = os.environ.get("MANIKIN_ROBOTS_DIR")
    if env:
        return Path(env)
    packaged = packaged_robots_dir()
    if packaged is not None:
        return packaged
    return Path(__file__).resolve().parents[3] / "robots"


def erd_share_dir() -> Path | None:
    """``<site-packages>/cmeel.prefix/share``: where example-robot-data's pip package puts its
    model files (it ships no Python loader).  ``None`` when not installed."""
    import sysconfig

    for key in ("purelib", "platlib"):
        p = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
        if (p / "example-robot-data").is_dir():
            return p
    return None


@dataclass
class Model:
    """A kinematic model with collision geometry and named frames (see module docstring)."""

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    urdf_path: Path | None = None
    srdf_path: Path | None = None
    frames_of_interest: tuple[str, ...] = field(default_factory=tuple)
    metadata: dict = field(default_factory=dict)

    # -- sizes ------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        """Dimension of the configuration vector q."""
        return self.model.nq

    @property
    def nv(self) -> int:
        """Dimension of the velocity vector v (tangent space)."""
        return self.model.nv

    # -- look-ups ---------------------------------------------------------------------------
    def frame_id(self, name: str) -> int:
        """Index of frame ``name``; :class:`FrameNotFoundError` naming close matches if absent."""
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise FrameNotFoundError(
                f"model {self.name!r} has no frame {name!r}. "
                f"{_suggest(name, [f.name for f in self.model.frames])}"
                f"Frames of interest: {list(self.frames_of_interest)}."
            )
        return self.model.getFrameId(name)

    def joint_id(self, name: str) -> int:
        """Index of joint ``name`` (Pinocchio joint index, 0 is the universe)."""
        if not isinstance(name, str) or not self.model.existJointName(name):
            raise FrameNotFoundError(
                f"model {self.name!r} has no joint {name!r}. "
                f"{_suggest(name, list(self.model.names))}"
            )
        return self.model.getJointId(name)

    def create_data(self) -> pin.Data:
        """A fresh :class:`pinocchio.Data` for this model."""
        return self.model.createData()

    def create_collision_data(self) -> pin.GeometryData:
        """A fresh :class:`pinocchio.GeometryData` for the collision model."""
        return pin.GeometryData(self.collision_model)

    # -- configurations ---------------------------------------------------------------------
    def neutral(self) -> np.ndarray:
        """Neutral configuration, clipped into the joint limits."""
        q = pin.neutral(self.model)
        lo, hi = self.position_limits()
        return np.clip(q, lo, hi)

    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) position limits of size nq; ±inf where the model has none."""
        lo = np.array(self.model.lowerPositionLimit, dtype=float)
        hi = np.array(self.model.upperPositionLimit, dtype=float)
        return lo, hi

    def random_configuration(self, seed: int, margin: float = 0.0) -> np.ndarray:
        """A configuration drawn uniformly inside the joint limits (seeded).

        Unbounded coordinates (e.g. a planar base's x, y) are drawn in [-1, 1] m; quaternion
        and unit-complex coordinates are normalised.  ``margin`` (rad or m) shrinks each bounded
        interval from both sides; an interval narrower than ``2 margin`` collapses to its midpoint.
        """
        try:
            margin = float(margin)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"margin = {margin!r} is not a number (rad or m).") from exc
        if not (np.isfinite(margin) and margin >= 0.0):
            raise InvalidInputError(f"margin = {margin!r} must be finite and ≥ 0 (rad or m).")
        rng = np.random.default_rng(seed)
        lo0, hi0 = self.position_limits()
        bounded = np.isfinite(lo0) & np.isfinite(hi0) & (np.abs(lo0) < 1e10) & (np.abs(hi0) < 1e10)
        lo = np.where(np.isfinite(lo0) & (np.abs(lo0) < 1e10), lo0 + margin, -1.0)
        hi = np.where(np.isfinite(hi0) & (np.abs(hi0) < 1e10), hi0 - margin, 1.0)
        narrow = bounded & (hi < lo)  # keep the draw inside the joint's limits
        mid = 0.5 * (lo0 + hi0)
        lo, hi = np.where(narrow, mid, lo), np.where(narrow, mid, hi)
        q = rng.uniform(lo, np.maximum(lo, hi))
        return pin.normalize(self.model, q)

    def check_configuration(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of size nq, or raise :class:`InvalidInputError`."""
        try:
            q = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(
                f"{name} is not numeric ({exc}); give an array of {self.nq} numbers."
            ) from exc
        if q.shape != (self.nq,):
            raise InvalidInputError(
                f"{name} has shape {q.shape}, model {self.name!r} needs ({self.nq},)."
            )
        if not np.all(np.isfinite(q)):
            raise InvalidInputError(f"{name} contains NaN or inf; give a finite configuration.")
        return q

    def joint_ranges(self) -> dict[str, tuple[float, float]]:
        """Range [lower, upper] of every one-coordinate joint, by joint name (rad or m)."""
        out: dict[str, tuple[float, float]] = {}
        lo, hi = self.position_limits()
        for jid in range(1, self.model.njoints):
            j = self.model.joints[jid]
            if j.nq == 1:
                out[self.model.names[jid]] = (float(lo[j.idx_q]), float(hi[j.idx_q]))
        return out

    def summary(self) -> dict:
        """A JSON-serialisable description: name, nq, nv, ``nv_base`` (base joints' DOF, see
        :func:`base_nv`) and ``nv_joints`` (the rest), frames of interest, joint ranges, the
        head-trunk joints (α_b, β_b, θ_b) with their ranges when present, collision counts
        (``None`` when the geometry was not loaded)."""
        geom = self.metadata.get("geometry_loaded", True)
        nvb = base_nv(self.model)
        ranges = self.joint_ranges()
        return {
            "name": self.name,
            "nq": self.nq,
            "nv": self.nv,
            "nv_base": nvb,
            "nv_joints": self.nv - nvb,
            "njoints": self.model.njoints - 1,
            "frames_of_interest": list(self.frames_of_interest),
            "head_joints": {k: list(ranges[k]) for k in HEAD_JOINT_NAMES if k in ranges},
            "joint_ranges": {k: list(v) for k, v in ranges.items()},
            "n_collision_geometries": len(self.collision_model.geometryObjects) if geom else None,
            "n_collision_pairs": len(self.collision_model.collisionPairs) if geom else None,
            "source": str(self.urdf_path) if self.urdf_path else None,
            **({"metadata": self.metadata} if self.metadata else {}),
        }


def _suggest(name: object, candidates: Iterable[str]) -> str:
    import difflib

    close = difflib.get_close_matches(str(name), list(candidates), n=3, cutoff=0.5)
    return f"Did you mean {close}? " if close else ""


def remove_adjacent_pairs(model: pin.Model, geom_model: pin.GeometryModel) -> None:
    """Drop collision pairs between geometries on the same joint or on parent/child joints."""
    keep = []
    for cp in geom_model.collisionPairs:
        ja = geom_model.geometryObjects[cp.first].parentJoint
        jb = geom_model.geometryObjects[cp.second].parentJoint
        if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
            continue
        keep.append(cp)
    geom_model.removeAllCollisionPairs()
    for cp in keep:
        geom_model.addCollisionPair(cp)


# -- XML checks, stderr capture and capsules ---------------------------------------------------
_URDF_JOINT_TYPES = {"revolute", "continuous", "prismatic", "fixed", "floating", "planar"}


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Redirect the process's file descriptor 2 (C++ parsers print there) into a buffer.

    Yields a list that holds the captured text after the block.  Falls back to no capture when
    fd 2 cannot be duplicated (e.g. some embedded interpreters).
    """
    out: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield out
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode(errors="replace"))


def _relay_parser_output(captured: list[str], path: Path) -> None:
    """After a successful load, pass on what the C++ parser printed, as a warning."""
    text = " ".join(" ".join(captured).split())
    if text:
        warnings.warn(f"while loading {str(path)!r}: {text[:600]}", stacklevel=3)


def _parser_says(captured: list[str]) -> str:
    text = " ".join(" ".join(captured).split())
    return f" The parser reported: {text[:600]}" if text else ""


def _parse_xml(path: Path, kind: str, root_tag: str) -> ET.Element:
    """Parse ``path`` as XML and check its root element; :class:`ModelFileError` otherwise."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ModelFileError(
            f"{kind} file {str(path)!r} is not well-formed XML ({exc}). Fix the file (is it "
            "truncated?) or regenerate it."
        ) from exc
    except OSError as exc:
        raise ModelFileError(f"cannot read {kind} file {str(path)!r}: {exc}.") from exc
    if root.tag != root_tag:
        raise ModelFileError(
            f"{str(path)!r} is XML but not a {kind} file: its root element is <{root.tag}>, "
            f"{kind} needs <{root_tag}>. Give a {kind} file"
            + (" (or use the .urdf / .xml suffix matching the format)." if kind else ".")
        )
    return root


def _check_urdf_tree(root: ET.Element, path: Path) -> None:
    """Structural checks urdfdom would otherwise report only on stderr."""
    where = f"URDF {str(path)!r}"
    links = _check_link_names(root, where)
    known = set(links)
    children: set[str] = set()
    for j in root.findall("joint"):
        jname = j.get("name")
        jtype = j.get("type")
        if jtype not in _URDF_JOINT_TYPES:
            raise ModelFileError(
                f"{where}: joint {jname!r} has type {jtype!r}; use one of "
                f"{sorted(_URDF_JOINT_TYPES)}."
            )
        _check_joint_links(j, where, known, children)
        _check_joint_axis(j, where)
        _check_joint_limits(j, where)
    for link in root.findall("link"):
        _check_link_geometry(link, where)
        _check_link_mass(link, where)
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise ModelFileError(
            f"{where} has {len(roots)} root links {roots[:5]}; a URDF tree needs exactly one. "
            "Connect the extra links with joints."
        )


def _check_link_names(root: ET.Element, where: str) -> list[str]:
    """The names of the URDF's links: at least one, every one named, no name twice."""
    links = [e.get("name") for e in root.findall("link")]
    if not links:
        raise ModelFileError(f"{where} has no <link> element; a robot needs at least one link.")
    if None in links:
        raise ModelFileError(f"{where} has a <link> without a name attribute; name every link.")
    dup = sorted({n for n in links if links.count(n) > 1})
    if dup:
        raise ModelFileError(f"{where} defines links {dup} more than once; link names are unique.")
    return links  # type: ignore[return-value]


def _check_joint_links(j: ET.Element, where: str, known: set[str], children: set[str]) -> None:
    """Joint ``j``'s parent and child are defined links and its child is no other joint's
    child (``children``: the children seen so far; the child is added)."""
    jname = j.get("name")
    for tag in ("parent", "child"):
        e = j.find(tag)
        lk = e.get("link") if e is not None else None
        if lk not in known:
            raise ModelFileError(
                f"{where}: joint {jname!r} has {tag} link {lk!r}, which is not defined. "
                f"{_suggest(lk, known)}Add the <link> or fix the name."
            )
        if tag == "child":
            if lk in children:
                raise ModelFileError(f"{where}: link {lk!r} is the child of two joints.")
            children.add(lk)


def _check_joint_axis(j: ET.Element, where: str) -> None:
    """A revolute, continuous or prismatic joint's ``<axis xyz>``, when given, is non-zero."""
    axis = j.find("axis")
    if j.get("type") in ("revolute", "continuous", "prismatic") and axis is not None:
        try:
            a = [float(x) for x in axis.get("xyz", "1 0 0").split()]
        except ValueError:
            a = None  # urdfdom reports the unparsable number
        if a is not None and not sum(x * x for x in a) > 1e-24:
            raise ModelFileError(
                f"{where}: joint {j.get('name')!r} has a zero <axis xyz>; give a non-zero "
                "direction."
            )


def _check_joint_limits(j: ET.Element, where: str) -> None:
    """A revolute or prismatic joint's ``<limit>``, when given, has lower ≤ upper."""
    limit = j.find("limit")
    if j.get("type") in ("revolute", "prismatic") and limit is not None:
        try:
            lo, hi = float(limit.get("lower", "0")), float(limit.get("upper", "0"))
        except ValueError:
            lo = hi = 0.0  # urdfdom reports the unparsable number
        if lo > hi:
            raise ModelFileError(
                f"{where}: joint {j.get('name')!r} has lower limit {lo:g} > upper limit {hi:g}; "
                "swap them."
            )


def _check_link_mass(link: ET.Element, where: str) -> None:
    """A link's ``<inertial><mass value>``, when given and readable, is ≥ 0 kg."""
    mass = link.find("inertial/mass")
    try:
        value = float(mass.get("value", "0")) if mass is not None else 0.0
    except ValueError:
        value = 0.0  # urdfdom reports the unparsable number
    if value < 0.0:
        raise ModelFileError(
            f"{where}: link {link.get('name')!r} has a negative mass {value:g} kg; give a mass ≥ 0."
        )


#: URDF primitive shapes and their dimension attributes (m).
_URDF_SHAPE_DIMS = {
    "box": ("size",),
    "sphere": ("radius",),
    "cylinder": ("radius", "length"),
    "capsule": ("radius", "length"),
}


def _check_link_geometry(link: ET.Element, where: str) -> None:
    """Primitive dimensions must be finite and positive (a capsule's length may be 0)."""
    for kind in ("collision", "visual"):
        for el in link.findall(kind):
            for shape, attrs in _URDF_SHAPE_DIMS.items():
                g = el.find(f"geometry/{shape}")
                if g is None:
                    continue
                for attr in attrs:
                    txt = g.get(attr)
                    if txt is None:
                        continue  # urdfdom reports a missing attribute
                    try:
                        vals = np.array([float(x) for x in txt.split()])
                    except ValueError:
                        vals = np.zeros(0)
                    zero_ok = shape == "capsule" and attr == "length"
                    ok = vals.size > 0 and np.all(np.isfinite(vals))
                    ok = ok and bool(np.all(vals >= 0) if zero_ok else np.all(vals > 0))
                    if not ok:
                        raise ModelFileError(
                            f"{where}: link {link.get('name')!r} has a {kind} <{shape}> with "
                            f'{attr}="{txt}"; give finite, positive dimensions in metres.'
                        )


def _capsule_slots(root: ET.Element) -> dict[str, dict[int, tuple[float, float] | None]]:
    """Per link, the collision elements (by index) that are capsules: ``(radius, length)``.

    A capsule is either a ``<capsule radius length>`` geometry (which the URDF parser does not
    know: the caller rewrites it into a cylinder first) or a ``<cylinder>`` in a
    ``<collision name="..._capsule">`` element (the convention of the bundled arm).
    """
    out: dict[str, dict[int, tuple[float, float] | None]] = {}
    for link in root.findall("link"):
        slots: dict[int, tuple[float, float] | None] = {}
        for i, col in enumerate(link.findall("collision")):
            geom = col.find("geometry")
            if geom is None:
                continue
            cap = geom.find("capsule")
            cyl = geom.find("cylinder")
            if cap is not None:
                slots[i] = (float(cap.get("radius", "nan")), float(cap.get("length", "nan")))
            elif cyl is not None and (col.get("name") or "").endswith("capsule"):
                slots[i] = (float(cyl.get("radius", "nan")), float(cyl.get("length", "nan")))
        if slots:
            out[link.get("name", "")] = slots
    return out


def _capsules_to_cylinders(root: ET.Element, base_dir: Path) -> str:
    """URDF text with ``<capsule>`` tags turned into cylinders and relative meshes absolute."""
    for geom in root.iter("geometry"):
        cap = geom.find("capsule")
        if cap is not None:
            cap.tag = "cylinder"
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn and "://" not in fn and not os.path.isabs(fn):
            mesh.set("filename", str((base_dir / fn).resolve()))
    return ET.tostring(root, encoding="unicode")


def _apply_capsules(
    geom_model: pin.GeometryModel, slots: dict[str, dict[int, tuple[float, float] | None]]
) -> int:
    """Replace the cylinders listed in ``slots`` by coal capsules; returns how many."""
    import coal

    n = 0
    for go in geom_model.geometryObjects:
        link, _, idx = go.name.rpartition("_")
        if link in slots and idx.isdigit() and int(idx) in slots[link]:
            r, length = slots[link][int(idx)]  # type: ignore[misc]
            if not (r > 0 and length >= 0):
                raise ModelFileError(
                    f"capsule on link {link!r} has radius {r} and length {length}; "
                    "give a positive radius and a non-negative length."
                )
            go.geometry = coal.Capsule(r, length)
            n += 1
    return n


def _package_dirs(path: Path, package_dirs: Iterable[str | os.PathLike] | None) -> list[str]:
    dirs = [str(path.parent), str(path.parent.parent)] + [os.fspath(d) for d in package_dirs or []]
    share = erd_share_dir()
    if share is not None:
        dirs.append(str(share))
    return dirs


def _finish(
    model: pin.Model,
    collision: pin.GeometryModel,
    visual: pin.GeometryModel,
    path: Path,
    srdf: str | os.PathLike | None,
    name: str | None,
) -> Model:
    collision.addAllCollisionPairs()
    remove_adjacent_pairs(model, collision)
    srdf_path = None
    if srdf is not None:
        srdf_path = Path(srdf)
        if not srdf_path.is_file():
            raise ModelFileError(f"SRDF file {str(srdf_path)!r} does not exist; check the path.")
        _parse_xml(srdf_path, "SRDF", "robot")
        with _captured_stderr() as err:
            try:
                pin.removeCollisionPairs(model, collision, str(srdf_path))
            except (RuntimeError, ValueError, IndexError) as exc:
                raise ModelFileError(f"cannot parse SRDF {str(srdf_path)!r}: {exc}") from exc
        _relay_parser_output(err, srdf_path)
    foi = tuple(f for f in FRAMES_OF_INTEREST if model.existFrame(f))
    return Model(
        name=name or model.name or path.stem,
        model=model,
        collision_model=collision,
        visual_model=visual,
        urdf_path=path,
        srdf_path=srdf_path,
        frames_of_interest=foi,
    )


def load_urdf(
    path: str | os.PathLike,
    srdf: str | os.PathLike | None = None,
    *,
    name: str | None = None,
    root_joint: pin.JointModel | None = None,
    package_dirs: list[str] | None = None,
    root_joint_name: str = "root",
    geometry: bool = True,
) -> Model:
    """Load a URDF (and optional SRDF of disabled collision pairs) into a :class:`Model`.

    ``root_joint`` (e.g. ``pin.JointModelFreeFlyer()``) is prepended to the tree under the
    name ``root_joint_name`` (``"root"`` by convention).  Package URIs (``package://…``) are
    resolved in ``package_dirs`` plus example-robot-data's share folder.

    Capsules: a ``<capsule radius length>`` geometry, or a ``<cylinder>`` inside a
    ``<collision name="…capsule">`` element, becomes a :class:`coal.Capsule` whose cylindrical
    part has that length (its caps add ``radius`` at each end).

    ``geometry=False`` skips the collision and visual geometry (both left empty, and
    ``metadata["geometry_loaded"] = False``): a fast kinematics-only load for listings.

    Raises :class:`ModelFileError` for a missing file, malformed XML, a non-URDF XML file or a
    structural error (unknown link, several roots, unknown joint type, missing mesh).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"URDF file {str(path)!r} does not exist; check the path.")
    root = _parse_xml(path, "URDF", "robot")
    _check_urdf_tree(root, path)
    slots = _capsule_slots(root)
    has_capsule_tags = any(True for g in root.iter("geometry") if g.find("capsule") is not None)
    xml = _capsules_to_cylinders(root, path.parent) if has_capsule_tags else None
    dirs = _package_dirs(path, package_dirs)
    with _captured_stderr() as err:
        try:
            args = () if root_joint is None else (root_joint, root_joint_name)
            if xml is None:
                model = pin.buildModelFromUrdf(str(path), *args)
            else:
                model = pin.buildModelFromXML(xml, *args)
            if geometry:
                geoms = []
                for kind in (pin.COLLISION, pin.VISUAL):
                    if xml is None:
                        g = pin.buildGeomFromUrdf(model, str(path), kind, package_dirs=dirs)
                    else:
                        g = pin.buildGeomFromUrdfString(model, xml, kind, package_dirs=dirs)
                    geoms.append(g)
                collision, visual = geoms
            else:
                collision, visual = pin.GeometryModel(), pin.GeometryModel()
        except (RuntimeError, ValueError, IndexError) as exc:
            failure: Exception | None = exc
        else:
            failure = None
    if failure is not None:
        raise ModelFileError(
            f"cannot load URDF {str(path)!r}: {str(failure).rstrip('.')}.{_parser_says(err)} "
            "Check that it is a valid URDF and that its mesh files exist (package:// URIs "
            "are searched in "
            f"{dirs})."
        ) from failure
    _relay_parser_output(err, path)
    if geometry:
        _apply_capsules(collision, slots)
        _apply_capsules(visual, slots)
    out = _finish(model, collision, visual, path, srdf, name)
    if not geometry:
        out.metadata["geometry_loaded"] = False
    return out


def load_mjcf(
    path: str | os.PathLike,
    *,
    name: str | None = None,
    root_joint: pin.JointModel | None = None,
    geometry: bool = True,
) -> Model:
    """Load a MuJoCo MJCF file (``.xml`` / ``.mjcf``) into a :class:`Model`.

    Uses ``pin.buildModelFromMJCF`` and ``pin.buildGeomFromMJCF``.  MJCF angles are in degrees
    unless the file says ``<compiler angle="radian"/>`` (Pinocchio honours it).  Sites become
    frames, so a ``<site name="tool">`` is a frame of interest.  ``root_joint`` must be ``None``
    (Pinocchio 3.8 ignores it for MJCF: put a ``<freejoint/>`` in the file).  Raises
    :class:`ModelFileError` for a missing, malformed or non-MJCF file.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"MJCF file {str(path)!r} does not exist; check the path.")
    root = _parse_xml(path, "MJCF", "mujoco")
    wb = root.find("worldbody")
    if root.find("include") is None and (wb is None or not list(wb)):
        raise ModelFileError(
            f"MJCF {str(path)!r} has no bodies under <worldbody>; nothing to load."
        )
    if root_joint is not None:
        raise InvalidInputError(
            "pin 3.8's MJCF parser ignores a root joint; put a <freejoint/> in the root <body> "
            f"of {str(path)!r} instead."
        )
    with _captured_stderr() as err:
        try:
            model = pin.buildModelFromMJCF(str(path))
            if geometry:
                collision = pin.buildGeomFromMJCF(model, str(path), pin.COLLISION)
                visual = pin.buildGeomFromMJCF(model, str(path), pin.VISUAL)
            else:
                collision, visual = pin.GeometryModel(), pin.GeometryModel()
        except (RuntimeError, ValueError, IndexError) as exc:
            failure: Exception | None = exc
        else:
            failure = None
    if failure is not None:
        msg = " ".join(str(failure).split())
        if "message:" in msg:
            msg = msg.split("message:", 1)[1].strip()
        raise ModelFileError(
            f"cannot load MJCF {str(path)!r}: {msg}.{_parser_says(err)} Check that it is a valid "
            "MuJoCo model (bodies, joints of type hinge/slide/ball/free, geoms)."
        ) from failure
    _relay_parser_output(err, path)
    out = _finish(model, collision, visual, path, None, name or root.get("model"))
    if not geometry:
        out.metadata["geometry_loaded"] = False
    return out


# -- registry of models by name ------------------------------------------------------------------
#: Bundled models: name -> (URDF, SRDF) relative to :func:`repo_robots_dir`.
BUNDLED_MODELS: dict[str, tuple[str, str]] = {
    "manikin_f05": ("manikin/manikin_f05.urdf", "manikin/manikin_f05.srdf"),
    "manikin_m50": ("manikin/manikin_m50.urdf", "manikin/manikin_m50.srdf"),
    "manikin_m95": ("manikin/manikin_m95.urdf", "manikin/manikin_m95.srdf"),
    "arm": ("arm/arm.urdf", "arm/arm.srdf"),
    "mobile_arm": ("arm/mobile_arm.urdf", "arm/mobile_arm.srdf"),
}

#: Percentile descriptions of the bundled manikins (sex, percentile).
MANIKIN_PERCENTILES: dict[str, tuple[str, int]] = {
    "manikin_f05": ("female", 5),
    "manikin_m50": ("male", 50),
    "manikin_m95": ("male", 95),
}


@dataclass(frozen=True)
class ErdEntry:
    """An example-robot-data model: paths relative to ``<share>/example-robot-data/robots``."""

    urdf: str
    srdf: str | None
    free_flyer: bool
    #: Model-specific frames of interest (end effectors, feet), added when present.
    frames: tuple[str, ...] = ()


#: example-robot-data models by name (files checked against example-robot-data 6.0.0).
ERD_MODELS: dict[str, ErdEntry] = {
    "talos": ErdEntry(
        "talos_data/robots/talos_reduced.urdf",
        "talos_data/srdf/talos.srdf",
        True,
        frames=(
            "left_sole_link",
            "right_sole_link",
            "gripper_left_base_link",
            "gripper_right_base_link",
        ),
    ),
    "talos_full": ErdEntry(
        "talos_data/robots/talos_full_v2.urdf",
        "talos_data/srdf/talos.srdf",
        True,
        frames=(
            "left_sole_link",
            "right_sole_link",
            "gripper_left_base_link",
            "gripper_right_base_link",
        ),
    ),
    "talos_arm": ErdEntry(
        "talos_data/robots/talos_left_arm.urdf", None, False, frames=("gripper_left_base_link",)
    ),
    "panda": ErdEntry(
        "panda_description/urdf/panda.urdf",
        "panda_description/srdf/panda.srdf",
        False,
        frames=("panda_hand_tcp",),
    ),
    "ur3": ErdEntry("ur_description/urdf/ur3_robot.urdf", None, False, frames=("tool0",)),
    "ur5": ErdEntry(
        "ur_description/urdf/ur5_robot.urdf",
        "ur_description/srdf/ur5.srdf",
        False,
        frames=("tool0",),
    ),
    "ur10": ErdEntry("ur_description/urdf/ur10_robot.urdf", None, False, frames=("tool0",)),
    "human_description": ErdEntry(
        "human_description/robots/human.urdf",
        None,
        True,
        frames=("middle_head", "left_hand", "right_hand"),
    ),
    "tiago": ErdEntry(
        "tiago_description/robots/tiago.urdf", None, False, frames=("arm_tool_link",)
    ),
    "tiago_dual": ErdEntry("tiago_description/robots/tiago_dual.urdf", None, False),
    "tiago_no_hand": ErdEntry(
        "tiago_description/robots/tiago_no_hand.urdf", None, False, frames=("arm_tool_link",)
    ),
    "kinova": ErdEntry(
        "kinova_description/robots/kinova.urdf",
        "kinova_description/srdf/kinova.srdf",
        False,
        frames=("j2s6s200_end_effector",),
    ),
    "double_pendulum": ErdEntry(
        "double_pendulum_description/urdf/double_pendulum.urdf", None, False, frames=("link2",)
    ),
    "solo8": ErdEntry("solo_description/robots/solo.urdf", "solo_description/srdf/solo.srdf", True),
    "solo12": ErdEntry(
        "solo_description/robots/solo12.urdf",
        "solo_description/srdf/solo.srdf",
        True,
        frames=("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
    ),
    "a1": ErdEntry("a1_description/urdf/a1.urdf", "a1_description/srdf/a1.srdf", True),
    "anymal": ErdEntry(
        "anymal_b_simple_description/robots/anymal.urdf",
        "anymal_b_simple_description/srdf/anymal.srdf",
        True,
    ),
    "go2": ErdEntry("go2_description/urdf/go2.urdf", "go2_description/srdf/go2.srdf", True),
    "hyq": ErdEntry(
        "hyq_description/robots/hyq_no_sensors.urdf", "hyq_description/srdf/hyq.srdf", True
    ),
    "bolt": ErdEntry("bolt_description/robots/bolt.urdf", "bolt_description/srdf/bolt.srdf", True),
    "romeo": ErdEntry(
        "romeo_description/urdf/romeo.urdf", "romeo_description/srdf/romeo.srdf", True
    ),
    "icub": ErdEntry("icub_description/robots/icub.urdf", "icub_description/srdf/icub.srdf", True),
    "pr2": ErdEntry("pr2_description/urdf/pr2.urdf", "pr2_description/srdf/pr2.srdf", False),
    "xarm7": ErdEntry(
        "xarm_description/urdf/xarm7.urdf", "xarm_description/srdf/xarm7.srdf", False
    ),
    "z1": ErdEntry("z1_description/urdf/z1.urdf", "z1_description/srdf/z1.srdf", False),
    "so100": ErdEntry("so_arm_description/urdf/so100.urdf", None, False),
    "g1": ErdEntry("g1_description/urdf/g1_29dof_rev_1_0.urdf", None, True),
    "finger_edu": ErdEntry(
        "finger_edu_description/robots/finger_edu.urdf",
        "finger_edu_description/srdf/finger_edu.srdf",
        False,
    ),
    "allegro_right_hand": ErdEntry(
        "allegro_hand_description/urdf/allegro_right_hand.urdf", None, False
    ),
    "simple_humanoid": ErdEntry(
        "simple_humanoid_description/urdf/simple_humanoid.urdf",
        "simple_humanoid_description/srdf/simple_humanoid.srdf",
        True,
    ),
}

_BASES = (None, "fixed", "free")


def erd_robots_dir() -> Path | None:
    """``<share>/example-robot-data/robots``, or ``None`` when example-robot-data is absent."""
    share = erd_share_dir()
    return None if share is None else share / "example-robot-data" / "robots"


def list_models(include_erd: bool = True) -> list[str]:
    """Names :func:`load_model` accepts: the bundled models, then (if ``include_erd``) the
    example-robot-data models whose files are installed."""
    names = list(BUNDLED_MODELS)
    robots = erd_robots_dir()
    if include_erd and robots is not None:
        names += [n for n, e in ERD_MODELS.items() if (robots / e.urdf).is_file()]
    return names


def _root(base: str | None, default_free: bool) -> pin.JointModel | None:
    free = default_free if base is None else base == "free"
    return pin.JointModelFreeFlyer() if free else None


def _check_base(base: str | None) -> None:
    if base not in _BASES:
        raise InvalidInputError(
            f"base={base!r} is not one of {list(_BASES)}: None (the model's default), 'fixed' "
            "(no root joint added) or 'free' (a free-flyer root joint named 'root')."
        )


def _load_manikin_free(name: str, geometry: bool) -> Model:
    """A bundled manikin with a free-flyer base, built by :mod:`manikin.model.humanoid`."""
    try:
        from manikin.model import humanoid
    except ImportError as exc:
        raise InvalidInputError(
            f"base='free' for {name!r} needs manikin.model.humanoid (the manikin generator), "
            "which is not available; load the checked-in planar-base manikin with base=None."
        ) from exc
    sex, pct = MANIKIN_PERCENTILES[name]
    params = humanoid.ManikinParameters.from_percentile(sex, pct)
    m = humanoid.build_manikin(params, base="free", name=name, capsules=geometry)
    m.metadata.setdefault("kind", "manikin")
    m.metadata.setdefault("bundled", True)
    return m


def _fuse_manikin_capsules(m: Model) -> None:
    """The manikin files spell each capsule as cylinder + two end spheres; fuse each triple
    into one coal capsule (:func:`manikin.model.humanoid.fuse_capsules`) and redo the pairs."""
    try:
        from manikin.model.humanoid import fuse_capsules
    except ImportError:  # the generator is not there: keep the exact 3-shape decomposition
        return
    coll = fuse_capsules(m.model, m.collision_model)
    coll.addAllCollisionPairs()
    remove_adjacent_pairs(m.model, coll)
    if m.srdf_path is not None:
        pin.removeCollisionPairs(m.model, coll, str(m.srdf_path))
    m.collision_model = coll


def load_model(
    name_or_path: str | os.PathLike,
    *,
    base: str | None = None,
    package_dirs: Iterable[str | os.PathLike] | None = None,
    geometry: bool = True,
) -> Model:
    """Load a model by bundled name, example-robot-data name, or URDF / MJCF path.

    * bundled: ``manikin_f05``, ``manikin_m50``, ``manikin_m95`` (planar base x, y, θ), ``arm``
      (fixed 7-DOF arm), ``mobile_arm`` (the arm on a planar base);
    * example-robot-data (offline, from the pip package's files): see :data:`ERD_MODELS`, e.g.
      ``talos``, ``panda``, ``ur5``, ``human_description``; floating robots get a free-flyer
      root joint named ``root``;
    * a path ending in ``.urdf`` (SRDF beside it with the same stem is used if present), or in
      ``.xml`` / ``.mjcf`` (MJCF).

    ``base``: ``None`` keeps the model's default; ``"fixed"`` adds no root joint; ``"free"``
    adds a free flyer named ``root`` (for a manikin, built by :mod:`manikin.model.humanoid`).

    Raises :class:`UnknownModelError` (unknown name; lists the known names and close matches),
    :class:`ModelFileError` (missing or malformed file), :class:`InvalidInputError` (bad base),
    :class:`InputTypeError` (``name_or_path`` neither a string nor a path).
    """
    _check_base(base)
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise InputTypeError(
            f"load_model needs a model name or a file path (str or os.PathLike), got "
            f"{type(name_or_path).__name__} {name_or_path!r}. Give e.g. 'manikin_m50', 'arm', "
            f"'panda' or the path of a .urdf / .xml file; see list_models()."
        )
    s = os.fspath(name_or_path)
    p = Path(s)
    suffix = p.suffix.lower()
    dirs = [os.fspath(d) for d in package_dirs or []]
    if suffix in (".urdf", ".xml", ".mjcf") or os.sep in s or "/" in s:
        if not p.is_file():
            raise ModelFileError(f"model file {s!r} does not exist; check the path.")
        if suffix in (".xml", ".mjcf"):
            if base == "free":
                # pin 3.8's buildModelFromMJCF ignores its root_joint argument.
                raise InvalidInputError(
                    f"base='free' is not supported for MJCF files ({s!r}): put a <freejoint/> "
                    "in the root <body> of the file instead."
                )
            return load_mjcf(p, geometry=geometry)
        if suffix != ".urdf":
            raise ModelFileError(
                f"cannot tell the format of {s!r} from its suffix {suffix!r}; "
                "use .urdf for URDF or .xml / .mjcf for MJCF."
            )
        srdf = p.with_suffix(".srdf")
        return load_urdf(
            p,
            srdf if srdf.is_file() else None,
            root_joint=_root(base, False),
            package_dirs=dirs,
            geometry=geometry,
        )
    if s in BUNDLED_MODELS:
        if s in MANIKIN_PERCENTILES and base == "free":
            return _load_manikin_free(s, geometry)
        if s == "mobile_arm" and base == "free":
            raise InvalidInputError(
                "mobile_arm already has a planar base (base_x, base_y, base_theta); for a "
                "free-flying arm load 'arm' with base='free'."
            )
        urdf_rel, srdf_rel = BUNDLED_MODELS[s]
        robots = repo_robots_dir()
        urdf, srdf = robots / urdf_rel, robots / srdf_rel
        if not urdf.is_file():
            how = (
                "regenerate the manikins (see docs/models.md)"
                if s in MANIKIN_PERCENTILES
                else "run `python robots/generate_arm.py`"
            )
            raise ModelFileError(
                f"bundled model {s!r}: file {str(urdf)!r} is missing; {how}, or set "
                "$MANIKIN_ROBOTS_DIR to a folder that has it."
            )
        m = load_urdf(
            urdf,
            srdf if srdf.is_file() else None,
            name=s,
            root_joint=_root(base, False),
            package_dirs=dirs,
            geometry=geometry,
        )
        if s in MANIKIN_PERCENTILES and geometry:
            _fuse_manikin_capsules(m)
        m.metadata.setdefault("kind", "manikin" if s in MANIKIN_PERCENTILES else "robot")
        m.metadata.setdefault("bundled", True)
        return m
    if s in ERD_MODELS:
        robots = erd_robots_dir()
        if robots is None:
            raise ModelFileError(
                f"{s!r} is an example-robot-data model but the example-robot-data package is "
                "not installed; `pip install example-robot-data`."
            )
        e = ERD_MODELS[s]
        m = load_urdf(
            robots / e.urdf,
            robots / e.srdf if e.srdf else None,
            name=s,
            root_joint=_root(base, e.free_flyer),
            package_dirs=dirs,
            geometry=geometry,
        )
        m.metadata.setdefault("source", "example-robot-data")
        extra = tuple(f for f in e.frames if m.model.existFrame(f))
        m.frames_of_interest = tuple(dict.fromkeys(m.frames_of_interest + extra))
        return m
    known = list_models()
    raise UnknownModelError(
        f"unknown model {s!r}. {_suggest(s, known)}Known models: {known}. Or give the path of "
        "a .urdf or MJCF (.xml, .mjcf) file."
    )


# -- checks and descriptions ---------------------------------------------------------------------
BASE_JOINT_NAMES = ("root", "base_x", "base_y", "base_z", "base_theta")
HEAD_JOINT_NAMES = ("head_alpha", "head_beta", "head_theta")
#: Frames each kind of bundled model must have.
EXPECTED_FRAMES = {
    "manikin": ("eyes", "head", "pelvis", "left_palm", "right_palm", "left_tool", "right_tool"),
    "robot": ("tool", "camera"),
}


def base_nv(model: pin.Model) -> int:
    """Velocity dimension of the base joints (:data:`BASE_JOINT_NAMES`, or a free-flyer /
    planar first joint), i.e. ``nv`` minus the joint DOF."""
    n = 0
    for jid in range(1, model.njoints):
        j = model.joints[jid]
        if model.names[jid] in BASE_JOINT_NAMES or (
            jid == 1 and j.shortname() in ("JointModelFreeFlyer", "JointModelPlanar")
        ):
            n += j.nv
    return n


def check_model(m: Model, expected_frames: Iterable[str] = ()) -> list[str]:
    """Problems found in ``m`` (empty list when fine): the neutral configuration outside the
    joint limits, missing expected frames, non-positive link masses, non-finite inertias or
    limits inverted, and self-collision pairs in contact at the neutral configuration."""
    problems: list[str] = []
    model = m.model
    q0 = pin.neutral(model)
    lo, hi = m.position_limits()
    bad = [
        model.names[j]
        for j in range(1, model.njoints)
        for k in range(model.joints[j].idx_q, model.joints[j].idx_q + model.joints[j].nq)
        if not (lo[k] - 1e-12 <= q0[k] <= hi[k] + 1e-12)
    ]
    if bad:
        problems.append(f"neutral configuration outside the limits of joints {sorted(set(bad))}")
    inverted = [
        model.names[j]
        for j in range(1, model.njoints)
        if model.joints[j].nq == 1 and lo[model.joints[j].idx_q] > hi[model.joints[j].idx_q]
    ]
    if inverted:
        problems.append(f"lower limit above upper limit for joints {inverted}")
    missing = [f for f in expected_frames if not model.existFrame(f)]
    if missing:
        problems.append(f"missing frames {missing}")
    for jid in range(1, model.njoints):
        inert = model.inertias[jid]
        if not np.all(np.isfinite(inert.matrix())) or inert.mass < 0:
            problems.append(f"joint {model.names[jid]!r}: invalid inertia")
    if m.collision_model.ngeoms and m.collision_model.collisionPairs:
        data, gdata = model.createData(), pin.GeometryData(m.collision_model)
        q = m.neutral()
        pin.computeCollisions(model, data, m.collision_model, gdata, q, False)
        hits = []
        for k, cp in enumerate(m.collision_model.collisionPairs):
            if gdata.collisionResults[k].isCollision():
                a = m.collision_model.geometryObjects[cp.first].name
                b = m.collision_model.geometryObjects[cp.second].name
                hits.append(f"{a}-{b}")
        if hits:
            problems.append(f"{len(hits)} self-collision pair(s) in contact at neutral: {hits[:6]}")
    return problems
