"""BVH reader and forward kinematics (a small numpy reader, cross-checked against pybvh and
bvhio in ``tests/test_mocap_readers.py``).

Why not a library: ``pybvh`` 0.9 is fast (0.17 s for the 2752-frame CMU file here) and agrees
with this reader, but refuses position channels on non-root joints ("does not model position
channels on non-root joints"), which the BVH format allows (6-channel joints);
``bvhio`` 1.5.4 reads them, but takes 1.5 s for the same file (``readAsBvh``; 17 s for
``readAsHierarchy``), three times the 0.5 s budget.  docs/mocap.md has the measurements.

Format handled: ``HIERARCHY`` with ``ROOT`` / ``JOINT`` / ``End Site`` blocks, ``OFFSET x y z``
and ``CHANNELS n c1 … cn`` with any of ``Xposition Yposition Zposition Xrotation Yrotation
Zrotation`` in any order on any joint (so every rotation order and 6-channel non-root joints);
``MOTION``, ``Frames: N``, ``Frame Time: dt``, then N lines of values.

Conventions (the format's): angles in degrees; a joint's local rotation is the product of its
rotation channels *in the listed order*, ``R = R_c1(θ1) R_c2(θ2) R_c3(θ3)`` (intrinsic
rotations, the first listed outermost); its local translation is ``OFFSET``, except the
components that have a position channel, which the channel's value *replaces* (as bvhio and
MotionBuilder read 6-channel joints; the root's OFFSET is 0 in the files seen here, so the
convention only matters for non-root position channels); the global placement is
``T_parent · (R, t)``.

Errors: :class:`MocapFormatError` (not a BVH: no ``HIERARCHY``), :class:`BvhChannelError`
(unknown channel, wrong channel count), :class:`MocapFileError` (truncated motion, non-finite
values, malformed hierarchy).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from manikin.inputs.mocap.errors import BvhChannelError, MocapFileError, MocapFormatError
from manikin.inputs.mocap.recording import Recording, Skeleton

__all__ = ["read_bvh", "bvh_fk", "axis_rotations", "CHANNELS"]

CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANON = {c.lower(): c for c in CHANNELS}


class _Hierarchy:
    """The HIERARCHY section's parser: one method per keyword, the joint stack as state
    (−2 on the stack marks an End Site block)."""

    def __init__(self, tokens: list[str], where: str) -> None:
        self.tokens, self.where, self.n = tokens, where, len(tokens)
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[np.ndarray] = []
        self.channels: list[list[str]] = []
        self.end_sites: list[np.ndarray | None] = []
        self.stack: list[int] = []
        self.pending: int | None = None
        self.done = False

    def num(self, k: int) -> float:
        try:
            return float(self.tokens[k])
        except (IndexError, ValueError):
            got = self.tokens[k] if k < self.n else "end of file"
            raise MocapFileError(
                f"{self.where}: expected a number after OFFSET, got {got!r}; the hierarchy is "
                "malformed."
            ) from None

    def joint(self, i: int) -> int:
        tok, where = self.tokens[i], self.where
        if i + 1 >= self.n:
            raise MocapFileError(f"{where}: {tok} without a name; the hierarchy is malformed.")
        self.names.append(self.tokens[i + 1])
        self.parents.append(self.stack[-1] if self.stack else -1)
        if tok == "ROOT" and self.stack:
            raise MocapFileError(f"{where}: a second ROOT inside a joint block.")
        self.offsets.append(np.zeros(3))
        self.channels.append([])
        self.end_sites.append(None)
        self.pending = len(self.names) - 1
        return i + 2

    def end_site(self, i: int) -> int:
        if i + 1 >= self.n or self.tokens[i + 1] != "Site" or not self.stack:
            raise MocapFileError(f"{self.where}: malformed 'End Site' block.")
        self.pending = -2
        return i + 2

    def open_block(self, i: int) -> int:
        if self.pending is None:
            raise MocapFileError(f"{self.where}: '{{' without a joint; the hierarchy is malformed.")
        self.stack.append(self.pending)
        self.pending = None
        return i + 1

    def close_block(self, i: int) -> int:
        if not self.stack:
            raise MocapFileError(f"{self.where}: unbalanced '}}' in the hierarchy.")
        self.stack.pop()
        self.done = not self.stack
        return i + 1

    def offset(self, i: int) -> int:
        off = np.array([self.num(i + 1), self.num(i + 2), self.num(i + 3)])
        st = self.stack
        if not st:
            raise MocapFileError(f"{self.where}: OFFSET outside a joint block.")
        if st[-1] == -2:
            self.end_sites[st[-2]] = off
        else:
            self.offsets[st[-1]] = off
        return i + 4

    def channel_list(self, i: int) -> int:
        where, tokens, n = self.where, self.tokens, self.n
        if not self.stack or self.stack[-1] == -2:
            raise MocapFileError(f"{where}: CHANNELS outside a joint block.")
        j = self.stack[-1]
        name = self.names[j]
        try:
            m = int(tokens[i + 1])
        except (IndexError, ValueError):
            raise BvhChannelError(
                f"{where}: joint {name!r}: CHANNELS needs a count, got "
                f"{tokens[i + 1] if i + 1 < n else 'end of file'!r}."
            ) from None
        got = tokens[i + 2 : i + 2 + m]
        bad = [c for c in got if c.lower() not in _CANON]
        if len(got) != m or bad or not 0 <= m <= 6:
            raise BvhChannelError(
                f"{where}: joint {name!r} declares {m} channels {got}; "
                f"{'unknown channel(s) ' + str(bad) if bad else 'wrong count'}. A BVH "
                f"channel is one of {list(CHANNELS)}; fix the file's CHANNELS line."
            )
        canon = [_CANON[c.lower()] for c in got]
        if len(set(canon)) != len(canon):
            raise BvhChannelError(
                f"{where}: joint {name!r} repeats a channel in {got}; each channel may "
                "appear once per joint."
            )
        self.channels[j] = canon
        return i + 2 + m

    def parse(self) -> Skeleton:
        handlers = {
            "ROOT": self.joint,
            "JOINT": self.joint,
            "End": self.end_site,
            "{": self.open_block,
            "}": self.close_block,
            "OFFSET": self.offset,
            "CHANNELS": self.channel_list,
        }
        i = 0
        while i < self.n and not self.done:
            fn = handlers.get(self.tokens[i])
            if fn is None:
                raise MocapFileError(
                    f"{self.where}: unexpected token {self.tokens[i]!r} in the hierarchy; "
                    "expected ROOT, JOINT, End Site, OFFSET, CHANNELS or braces."
                )
            i = fn(i)
        if self.stack or not self.names:
            raise MocapFileError(f"{self.where}: the hierarchy is incomplete (unbalanced braces).")
        idx, k = [], 0
        for ch in self.channels:
            idx.append(np.arange(k, k + len(ch)))
            k += len(ch)
        return Skeleton(
            self.names, self.parents, np.array(self.offsets), self.channels, idx, self.end_sites
        )


def _parse_hierarchy(tokens: list[str], where: str) -> Skeleton:
    return _Hierarchy(tokens, where).parse()


def read_bvh(path: str | os.PathLike, *, unit_scale: float | None = None) -> Recording:
    """Read a BVH file into a ``Recording`` (``kind="joints"``: ``skeleton`` and ``motion``,
    the (N, n_channels) values as written).  ``unit_scale`` [m per file unit] is recorded for
    the retargeting (None: unknown, the skeleton map says)."""
    p = Path(path)
    if not p.is_file():
        raise MocapFileError(f"BVH file {str(p)!r} does not exist; check the path.")
    where = f"BVH file {str(p)!r}"
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MocapFormatError(
            f"{str(p)!r} is not a BVH file (not text); give a .bvh, or a .c3d for markers."
        ) from None
    body = text.lstrip()
    if not body.startswith("HIERARCHY"):
        raise MocapFormatError(
            f"{str(p)!r} is not a BVH file (it does not start with HIERARCHY); give a .bvh "
            "file, or a .c3d for marker tracks."
        )
    k = body.find("MOTION")
    if k < 0:
        raise MocapFileError(f"{where} has no MOTION section; it is truncated. Export it again.")
    skel = _parse_hierarchy(body[len("HIERARCHY") : k].split(), where)
    lines = body[k + len("MOTION") :].split("\n", 3)
    try:
        frames_line, time_line = lines[1].strip(), lines[2].strip()
        if not frames_line.lower().startswith("frames:"):
            raise ValueError(frames_line)
        if not time_line.lower().startswith("frame time:"):
            raise ValueError(time_line)
        n_frames = int(frames_line.split(":", 1)[1])
        dt = float(time_line.split(":", 1)[1])
    except (IndexError, ValueError) as exc:
        raise MocapFileError(
            f"{where}: the MOTION header must be 'Frames: N' then 'Frame Time: dt' ({exc}); "
            "the file is truncated or malformed."
        ) from None
    if n_frames < 1 or not (np.isfinite(dt) and dt > 0):
        raise MocapFileError(f"{where}: Frames = {n_frames}, Frame Time = {dt}; need ≥ 1, > 0.")
    nch = int(sum(len(c) for c in skel.channels))
    rows = [ln for ln in (lines[3] if len(lines) > 3 else "").splitlines() if ln.strip()]
    if len(rows) < n_frames:
        raise MocapFileError(
            f"{where} is truncated: 'Frames: {n_frames}' but {len(rows)} motion lines; export "
            "it again or fix the Frames line."
        )
    if len(rows) > n_frames:
        raise MocapFileError(
            f"{where}: {len(rows)} motion lines for 'Frames: {n_frames}'; fix the Frames line."
        )
    try:
        motion = np.loadtxt(rows, dtype=float, ndmin=2)  # C parser: ~0.2 s for 2752 × 96
    except ValueError as exc:
        raise MocapFileError(
            f"{where}: a motion line is not {nch} numbers ({exc}); the file is truncated or "
            "its channel count does not match the hierarchy."
        ) from None
    if motion.shape != (n_frames, nch):
        raise MocapFileError(
            f"{where}: the motion lines hold {motion.shape[1]} values each, the hierarchy "
            f"declares {nch} channels; they must match."
        )
    bad = ~np.isfinite(motion)
    if bad.any():
        f, c = np.argwhere(bad)[0]
        raise MocapFileError(
            f"{where}: frame {f} channel {c} is not finite ({int(bad.sum())} values in all); "
            "fill or cut the gap before driving the manikin."
        )
    return Recording(
        source=str(p),
        kind="joints",
        rate=1.0 / dt,
        n_frames=n_frames,
        units="bvh",
        unit_scale=1.0 if unit_scale is None else float(unit_scale),
        skeleton=skel,
        motion=motion,
        metadata={"format": "bvh", "frame_time": dt, "unit_scale_known": unit_scale is not None},
    )


def axis_rotations(axis: str, angles_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about ``axis`` ("X", "Y" or "Z") by ``angles_rad`` (N,)."""
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    R = np.zeros((angles_rad.size, 3, 3))
    a = "XYZ".index(axis.upper())
    b, d = (a + 1) % 3, (a + 2) % 3
    R[:, a, a] = 1.0
    R[:, b, b] = c
    R[:, d, d] = c
    R[:, b, d] = -s
    R[:, d, b] = s
    return R


def local_transforms(skel: Skeleton, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per joint local rotations (N, J, 3, 3) and translations (N, J, 3) [file units]."""
    N = motion.shape[0]
    J = len(skel.names)
    R = np.tile(np.eye(3), (N, J, 1, 1))
    t = np.tile(skel.offsets, (N, 1, 1)).astype(float)
    for j in range(J):
        for c, col in zip(skel.channels[j], skel.channel_index[j], strict=True):
            v = motion[:, col]
            if c.endswith("position"):
                t[:, j, "XYZ".index(c[0])] = v
            else:
                R[:, j] = R[:, j] @ axis_rotations(c[0], np.radians(v))
    return R, t


def bvh_fk(skel: Skeleton, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global joint rotations (N, J, 3, 3) and positions (N, J, 3) [file units]."""
    Rl, tl = local_transforms(skel, np.atleast_2d(motion))
    Rg = np.empty_like(Rl)
    pg = np.empty_like(tl)
    for j, par in enumerate(skel.parents):
        if par < 0:
            Rg[:, j] = Rl[:, j]
            pg[:, j] = tl[:, j]
        else:
            Rg[:, j] = Rg[:, par] @ Rl[:, j]
            pg[:, j] = pg[:, par] + np.einsum("nij,nj->ni", Rg[:, par], tl[:, j])
    return Rg, pg
