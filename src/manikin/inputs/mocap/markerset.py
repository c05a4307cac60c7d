"""Marker-set descriptions: which markers define which segment frame, which manikin body each
segment drives, the derived points (joint centres) and the lengths that scale the manikin.

A marker set is a TOML data file (Plug-in Gait is bundled: ``data/plug_in_gait.toml``); another
marker set is another file.  Sections:

``[[point]]`` derived points, ``name`` and ``method``:

* ``mean``: ``of = [names]`` → the mean of those points;
* ``offset``: ``marker`` moved by ``distance`` [m] (or ``distance_ratio`` × the distance
  between the two points ``ratio_of``) along the unit vector from the mean of ``direction[0]``
  to the mean of ``direction[1]``;
* ``harrington2007``: hip joint centre from the ASIS pair ``asis = [L, R]`` and PSIS pair
  ``psis``, ``side`` left/right (Harrington et al. 2007, J. Biomech. 40:595–602): in the pelvis
  frame (origin mid-ASIS, x anterior, y superior, z to the subject's right), with pelvis width
  PW = |LASI − RASI| and depth PD = |mid-ASIS − mid-PSIS| [mm],
  ``x = −0.24 PD − 9.9``, ``y = −0.30 PW − 10.9``, ``z = ±(0.33 PW + 7.3)``.

``[[segment]]``: ``name``, ``body`` (manikin link), ``origin`` (mean of points),
``primary = [axis, from, to]`` (that axis exactly along mean(to) − mean(from)),
``secondary = [axis, from, to]`` (orthogonalised against the primary), the third axis by the
right-hand rule; ``markers``: the markers attached to the body (tracked); ``flat = true``: the
primary axis is projected on the floor plane (a foot flat on the floor at the static pose).

``[[length]]``: ``between = [A, B]`` (each a name or a list whose mean is taken),
``model = [frame_a, frame_b]`` (the manikin's version of the distance at its neutral pose),
``scale = [joints]`` whose placement translations are scaled (``axes``, default ``"xyz"``),
``stature`` (bool: used to estimate the stature).

``[[placement]]``: ``parent`` (a segment), ``point`` (names, mean taken), ``joints`` (a chain
of manikin joints): the chain's offset from the parent body is set to the vector from the
parent segment's origin to ``point`` in the parent segment's frame, split over the joints in
proportion to their generated offsets.

``[[sole]]``: ``segment`` (a foot), ``frame`` (the manikin's sole frame): the segment origin's
height above the floor z = 0 at the static pose is taken as the ankle height; the foot's
geometry and sole frame are moved so that the manikin's sole is that far below its ankle.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from manikin.inputs.mocap.errors import EmptyMarkerError, MarkerSetError, MissingMarkerError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "MarkerSet",
    "Segment",
    "Length",
    "Placement",
    "load_markerset",
    "list_markersets",
    "data_dir",
]

_AXES = "xyz"
_METHODS = ("mean", "offset", "harrington2007")


def data_dir() -> Path:
    """Folder of the bundled marker sets, skeleton maps and the floor scene."""
    return Path(__file__).resolve().parent / "data"


def list_markersets() -> list[str]:
    return sorted(p.stem for p in data_dir().glob("*.toml") if _kind(p) == "markerset")


def _kind(p: Path) -> str:
    try:
        return "markerset" if "markerset" in tomllib.loads(p.read_text("utf-8")) else ""
    except (OSError, tomllib.TOMLDecodeError):
        return ""


def _names(x: Any, where: str) -> list[str]:
    if isinstance(x, str):
        return [x]
    if isinstance(x, list) and x and all(isinstance(s, str) for s in x):
        return list(x)
    raise MarkerSetError(f"{where}: expected a name or a non-empty list of names, got {x!r}.")


@dataclass
class Segment:
    name: str
    body: str
    origin: list[str]
    primary: tuple[str, list[str], list[str]]
    secondary: tuple[str, list[str], list[str]]
    markers: list[str]
    flat: bool = False


@dataclass
class Length:
    name: str
    a: list[str]
    b: list[str]
    model: tuple[str, str]
    scale: list[str]
    axes: str = "xyz"
    stature: bool = False


@dataclass
class Placement:
    name: str
    parent: str
    point: list[str]
    joints: list[str]


@dataclass
class MarkerSet:
    """A parsed marker set (see the module docstring)."""

    name: str
    source: str
    points: list[dict[str, Any]]
    segments: list[Segment]
    lengths: list[Length]
    description: str = ""
    derived: set[str] = field(default_factory=set)
    placements: list[Placement] = field(default_factory=list)
    soles: list[tuple[str, str]] = field(default_factory=list)  # (segment, manikin sole frame)

    @property
    def required_markers(self) -> list[str]:
        """Every recorded marker the set reads (sorted)."""
        used: set[str] = set()
        for p in self.points:
            for k in ("of", "asis", "psis", "ratio_of"):
                used |= set(p.get(k, []))
            if "marker" in p:
                used.add(p["marker"])
            for d in p.get("direction", []):
                used |= set(d)
        for s in self.segments:
            used |= set(s.origin) | set(s.primary[1]) | set(s.primary[2])
            used |= set(s.secondary[1]) | set(s.secondary[2]) | set(s.markers)
        for ln in self.lengths:
            used |= set(ln.a) | set(ln.b)
        for pl in self.placements:
            used |= set(pl.point)
        return sorted(used - self.derived)

    @property
    def tracked_markers(self) -> list[str]:
        return [m for s in self.segments for m in s.markers]

    def check(self, recording: Any, what: str = "recording") -> None:
        """Raise :class:`MissingMarkerError` (listing them) if the recording lacks required
        markers, :class:`EmptyMarkerError` if one of them is missing in every frame."""
        have = set(recording.markers)
        missing = [m for m in self.required_markers if m not in have]
        if missing:
            raise MissingMarkerError(
                f"{recording.source}: the marker set {self.name!r} ({self.source}) needs "
                f"markers {missing} that the {what} does not have (it has "
                f"{sorted(have)}); choose the matching marker set (--markerset) or relabel "
                "the markers in the capture software."
            )
        empty = [m for m in self.required_markers if not recording.visible(m).any()]
        if empty:
            raise EmptyMarkerError(
                f"{recording.source}: required marker(s) {empty} are missing in every frame of "
                f"the {what}; fill the gaps in the capture software or use another trial."
            )

    # -- geometry (vectorised over frames: every array (N, 3)) -----------------------------
    def compute_points(self, M: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The recorded markers plus every derived point, each (N, 3) [m]."""
        P = dict(M)

        def mean(names: list[str]) -> np.ndarray:
            return np.mean([P[n] for n in names], axis=0)

        for p in self.points:
            meth = p["method"]
            if meth == "mean":
                P[p["name"]] = mean(p["of"])
            elif meth == "offset":
                d = mean(p["direction"][1]) - mean(p["direction"][0])
                d = d / np.linalg.norm(d, axis=-1, keepdims=True)
                if "distance" in p:
                    dist = float(p["distance"])
                else:
                    a, b = p["ratio_of"]
                    dist = float(p["distance_ratio"]) * np.linalg.norm(P[a] - P[b], axis=-1)
                    dist = dist[..., None]
                P[p["name"]] = P[p["marker"]] + dist * d
            else:
                P[p["name"]] = harrington2007(
                    P[p["asis"][0]], P[p["asis"][1]], P[p["psis"][0]], P[p["psis"][1]], p["side"]
                )
        return P

    def segment_frames(self, P: dict[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per segment (R (N, 3, 3), origin (N, 3)) from the points ``P``."""
        out = {}
        for s in self.segments:
            o = np.mean([P[n] for n in s.origin], axis=0)
            a1, f1, t1 = s.primary
            a2, f2, t2 = s.secondary
            u = np.mean([P[n] for n in t1], axis=0) - np.mean([P[n] for n in f1], axis=0)
            w = np.mean([P[n] for n in t2], axis=0) - np.mean([P[n] for n in f2], axis=0)
            if s.flat:  # primary axis in the floor plane (z = 0 component removed)
                u = u * np.array([1.0, 1.0, 0.0])
            u = u / np.linalg.norm(u, axis=-1, keepdims=True)
            w = w - np.sum(w * u, axis=-1, keepdims=True) * u
            w = w / np.linalg.norm(w, axis=-1, keepdims=True)
            i1, i2 = _AXES.index(a1), _AXES.index(a2)
            i3 = 3 - i1 - i2
            third = np.cross(u, w) if (i2 - i1) % 3 == 1 else np.cross(w, u)
            R = np.zeros(o.shape[:-1] + (3, 3))
            R[..., :, i1] = u
            R[..., :, i2] = w
            R[..., :, i3] = third
            out[s.name] = (R, o)
        return out

    def length_values(self, P: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Each ``[[length]]`` measured on the points (N,) [m]."""
        return {
            ln.name: np.linalg.norm(
                np.mean([P[n] for n in ln.a], axis=0) - np.mean([P[n] for n in ln.b], axis=0),
                axis=-1,
            )
            for ln in self.lengths
        }


def harrington2007(
    lasi: np.ndarray, rasi: np.ndarray, lpsi: np.ndarray, rpsi: np.ndarray, side: str
) -> np.ndarray:
    """Hip joint centre (Harrington et al. 2007, PW/PD regression) [m], arrays (..., 3)."""
    mid_a = 0.5 * (lasi + rasi)
    mid_p = 0.5 * (lpsi + rpsi)
    zr = rasi - lasi  # to the right
    PW = np.linalg.norm(zr, axis=-1, keepdims=True)
    zr = zr / PW
    xa = mid_a - mid_p
    PD = np.linalg.norm(xa, axis=-1, keepdims=True)
    xa = xa - np.sum(xa * zr, axis=-1, keepdims=True) * zr
    xa = xa / np.linalg.norm(xa, axis=-1, keepdims=True)
    ys = np.cross(zr, xa)  # superior (x anterior, y superior, z right: right-handed)
    pw, pd = PW * 1e3, PD * 1e3
    x = (-0.24 * pd - 9.9) * 1e-3
    y = (-0.30 * pw - 10.9) * 1e-3
    z = (0.33 * pw + 7.3) * 1e-3 * (1.0 if side == "right" else -1.0)
    return mid_a + x * xa + y * ys + z * zr


def _resolve(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = data_dir() / f"{name_or_path}.toml"
        if not p.is_file():
            raise MarkerSetError(
                f"no bundled marker set {str(name_or_path)!r}; bundled: {list_markersets()}; or "
                "give the path of a marker-set TOML file."
            )
    if not p.is_file():
        raise MarkerSetError(f"marker-set file {str(p)!r} does not exist.")
    return p


def _point(pt: dict, w: str) -> str:
    """Check one [[point]] (a derived point) in place; returns its name."""
    if not isinstance(pt.get("name"), str):
        raise MarkerSetError(f"{w}: needs a name.")
    if pt.get("method") not in _METHODS:
        raise MarkerSetError(
            f"{w} ({pt.get('name')}): method {pt.get('method')!r} is not one of {_METHODS}."
        )
    m = pt["method"]
    need = {
        "mean": ("of",),
        "offset": ("marker", "direction"),
        "harrington2007": ("asis", "psis", "side"),
    }[m]
    lack = [k for k in need if k not in pt]
    if m == "offset" and "distance" not in pt and not ("distance_ratio" in pt and "ratio_of" in pt):
        lack.append("distance (or distance_ratio and ratio_of)")
    if lack:
        raise MarkerSetError(f"{w} ({pt['name']}): method {m!r} needs {lack}.")
    if m == "offset":
        dr = pt["direction"]
        if not (isinstance(dr, list) and len(dr) == 2):
            raise MarkerSetError(f"{w}: direction must be [from, to].")
        pt["direction"] = [_names(dr[0], w), _names(dr[1], w)]
    if m == "harrington2007" and pt["side"] not in ("left", "right"):
        raise MarkerSetError(f"{w}: side must be 'left' or 'right'.")
    return pt["name"]


def _segment(s: dict, w: str) -> Segment:
    try:
        a1, f1, t1 = s["primary"]
        a2, f2, t2 = s["secondary"]
        seg = Segment(
            name=str(s["name"]),
            body=str(s["body"]),
            origin=_names(s["origin"], w),
            primary=(a1, _names(f1, w), _names(t1, w)),
            secondary=(a2, _names(f2, w), _names(t2, w)),
            markers=_names(s["markers"], w),
            flat=bool(s.get("flat", False)),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise MarkerSetError(
            f"{w}: needs name, body, origin, primary = [axis, from, to], secondary, "
            f"markers ({type(exc).__name__}: {exc})."
        ) from None
    if a1 not in _AXES or a2 not in _AXES or a1 == a2:
        raise MarkerSetError(f"{w}: primary and secondary axes must be two of x, y, z.")
    return seg


def _length(ln: dict, w: str) -> Length:
    try:
        a, b = ln["between"]
        fa, fb = ln["model"]
        return Length(
            name=str(ln["name"]),
            a=_names(a, w),
            b=_names(b, w),
            model=(str(fa), str(fb)),
            scale=_names(ln["scale"], w),
            axes=str(ln.get("axes", "xyz")),
            stature=bool(ln.get("stature", False)),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise MarkerSetError(
            f"{w}: needs name, between = [A, B], model = [frame_a, frame_b], scale "
            f"({type(exc).__name__}: {exc})."
        ) from None


def _placement(pl: dict, w: str, seg_names: set[str]) -> Placement:
    try:
        out = Placement(
            name=str(pl["name"]),
            parent=str(pl["parent"]),
            point=_names(pl["point"], w),
            joints=_names(pl["joints"], w),
        )
    except (KeyError, TypeError) as exc:
        raise MarkerSetError(f"{w}: needs name, parent, point, joints ({exc}).") from None
    if out.parent not in seg_names:
        raise MarkerSetError(f"{w}: parent {pl['parent']!r} is not a segment of the set.")
    return out


def load_markerset(name_or_path: str | os.PathLike) -> MarkerSet:
    """A bundled marker set by name (``"plug_in_gait"``) or a TOML file by path."""
    p = _resolve(name_or_path)
    where = f"marker-set file {str(p)!r}"
    try:
        d = tomllib.loads(p.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise MarkerSetError(f"{where} is not valid TOML ({exc}); fix the file.") from exc
    if "markerset" not in d:
        raise MarkerSetError(f"{where} has no [markerset] table; it is not a marker set.")
    head = d["markerset"]
    points = list(d.get("point", []))
    derived = {_point(pt, f"{where}, point {i + 1}") for i, pt in enumerate(points)}
    segs = [
        _segment(s, f"{where}, segment {i + 1} ({s.get('name')})")
        for i, s in enumerate(d.get("segment", []))
    ]
    if not segs:
        raise MarkerSetError(f"{where} defines no [[segment]].")
    lengths = [
        _length(ln, f"{where}, length {i + 1} ({ln.get('name')})")
        for i, ln in enumerate(d.get("length", []))
    ]
    seg_names = {s.name for s in segs}
    placements = [
        _placement(pl, f"{where}, placement {i + 1} ({pl.get('name')})", seg_names)
        for i, pl in enumerate(d.get("placement", []))
    ]
    ms = MarkerSet(
        name=str(head.get("name", p.stem)),
        source=str(p),
        points=points,
        segments=segs,
        lengths=lengths,
        description=str(head.get("description", "")),
        derived=derived,
        placements=placements,
        soles=[(str(x["segment"]), str(x["frame"])) for x in d.get("sole", [])],
    )
    for seg, _fr in ms.soles:
        if seg not in seg_names:
            raise MarkerSetError(f"{where}: [[sole]] segment {seg!r} is not a segment of the set.")
    tracked = ms.tracked_markers
    dup = sorted({m for m in tracked if tracked.count(m) > 1})
    if dup:
        raise MarkerSetError(f"{where}: markers {dup} are attached to more than one segment.")
    return ms
