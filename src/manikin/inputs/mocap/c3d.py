"""C3D reader, on ezc3d (https://github.com/pyomeca/ezc3d).

ezc3d is a maintained C++ reader with Python bindings that handles the three processor formats
(Intel, DEC, MIPS), integer and float data, ``POINT:SCALE`` and the parameter section.  This
module only turns its output into a :class:`~manikin.inputs.mocap.recording.Recording`:

* labels: ``POINT:LABELS`` followed by ``POINT:LABELS2``, ``LABELS3`` … (files with more than
  255 points continue the list there), trimmed; a subject prefix shared by every label
  (``Derrick:C7`` → subject ``Derrick``, marker ``C7``) is stripped and kept in
  ``Recording.subject``;
* units: ``POINT:UNITS`` ``mm`` / ``cm`` / ``m`` → tracks in metres (``unit_scale``);
* gaps: a point whose residual is negative (the C3D convention for "not seen"), or whose
  coordinates are not finite, is NaN;
* axes: kept as in the file when ``up="z"`` (the default); ``up="y"`` rotates a y-up file to
  z-up by +90° about x, ``(x, y, z) → (x, −z, y)``.

Errors (nothing is returned half-read): :class:`MocapFormatError` for a file that is not C3D
(byte 2 of a C3D file is 0x50), :class:`MocapFileError` for a missing, truncated or corrupt one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from manikin.inputs.mocap.errors import MocapFileError, MocapFormatError
from manikin.inputs.mocap.recording import Recording

__all__ = ["read_c3d", "UNIT_SCALE", "C3D_MAGIC"]

#: metres per unit of ``POINT:UNITS``.
UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}
#: byte 2 (index 1) of every C3D file.
C3D_MAGIC = 0x50


def _param(params: dict, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def _header_frames(head: bytes) -> int | None:
    """Frame count announced by the C3D header (words 4 and 5: first and last frame, 1-based),
    read independently of ezc3d (which silently shortens a truncated file).  Little endian
    (Intel, DEC) is tried first, then big endian (MIPS); None when neither gives a consistent
    pair or the header cannot say (≥ 65535 frames: the count is then in POINT:LONG_FRAMES)."""
    import struct

    if len(head) < 10:
        return None
    order = "<"
    first, last = struct.unpack(order + "HH", head[6:10])
    if last < first or last >= 65535:  # maybe big-endian, or a long file (POINT:LONG_FRAMES)
        first, last = struct.unpack(">HH", head[6:10])
        if last < first or last >= 65535:
            return None
    return int(last) - int(first) + 1


def _check_header(p: Path) -> bytes:
    """The first 512 bytes of a file that exists, is a C3D (magic byte) and is not truncated
    below a header and a parameter block."""
    if not p.is_file():
        raise MocapFileError(f"C3D file {str(p)!r} does not exist; check the path.")
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(512)
    if len(head) < 2 or head[1] != C3D_MAGIC:
        raise MocapFormatError(
            f"{str(p)!r} is not a C3D file (byte 2 is {head[1:2].hex() or 'missing'}, a C3D "
            "file has 0x50 there); give a .c3d file, or a .bvh for joint channels."
        )
    if size < 512 * 3:
        raise MocapFileError(
            f"C3D file {str(p)!r} is truncated ({size} bytes; a C3D file has at least a header "
            "and a parameter block); export it again from the capture software."
        )
    return head


def _labels(params: Any, n_pts: int) -> list[str]:
    """POINT:LABELS, then LABELS2 … LABELS9 (files with > 255 points), padded to n_pts."""
    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{i}" for i in range(2, 10)]:
        labels += [str(x).strip() for x in (_param(params, "POINT", key, []) or [])]
    if len(labels) < n_pts:
        labels += [f"point{i + 1}" for i in range(len(labels), n_pts)]
    return labels[:n_pts]


def _strip_subject(labels: list[str]) -> tuple[str, list[str]]:
    """(subject, names): a prefix ``Subject:`` shared by every label is removed."""
    if labels and all(":" in s for s in labels):
        prefixes = {s.split(":", 1)[0] for s in labels}
        if len(prefixes) == 1:
            return prefixes.pop(), [s.split(":", 1)[1] for s in labels]
    return "", labels


def read_c3d(path: str | os.PathLike, *, up: str = "z", strip_prefix: bool = True) -> Recording:
    """Read the marker tracks of a C3D file (see the module docstring).

    Returns a ``Recording`` with ``kind="markers"``, ``rate = POINT:RATE`` [Hz] and
    ``first_time = first_frame / rate`` with ezc3d's 0-based first frame index, so the first
    sample of a file starting at its frame 1 is at t = 0.
    """
    p = Path(path)
    if up not in ("z", "y"):
        raise MocapFileError(f"{str(p)!r}: up must be 'z' or 'y', got {up!r}.")
    head = _check_header(p)
    import ezc3d

    try:
        c = ezc3d.c3d(str(p))
    except Exception as exc:  # ezc3d raises RuntimeError / IOError variants
        raise MocapFileError(
            f"C3D file {str(p)!r} is corrupt or truncated (ezc3d: {exc}); export it again."
        ) from exc
    params = c["parameters"]
    pts = np.asarray(c["data"]["points"], dtype=float)  # (4, n_points, n_frames)
    n_pts = pts.shape[1]
    n_frames = pts.shape[2]
    header = c["header"]["points"]
    expected = _header_frames(head)
    if n_frames < 1 or (expected is not None and n_frames != expected):
        raise MocapFileError(
            f"C3D file {str(p)!r} is truncated: its header announces {expected} frames, the "
            f"data section holds {n_frames}; export it again from the capture software."
        )
    labels = _labels(params, n_pts)
    rate = float(np.atleast_1d(_param(params, "POINT", "RATE", [header["frame_rate"]]))[0])
    if not (np.isfinite(rate) and rate > 0):
        raise MocapFileError(f"C3D file {str(p)!r} has POINT:RATE = {rate}; it must be > 0 Hz.")
    units_raw = _param(params, "POINT", "UNITS", ["mm"]) or ["mm"]
    units = str(units_raw[0]).strip().lower()
    if units not in UNIT_SCALE:
        raise MocapFileError(
            f"C3D file {str(p)!r}: POINT:UNITS = {units!r} is not one of {sorted(UNIT_SCALE)}; "
            "fix the parameter in the capture software's export."
        )
    scale = UNIT_SCALE[units]
    xyz = np.transpose(pts[:3], (2, 1, 0)) * scale  # (n_frames, n_pts, 3)
    resid = c["data"]["meta_points"].get("residuals") if "meta_points" in c["data"] else None
    if resid is not None and np.size(resid):
        r = np.asarray(resid, dtype=float)[0].T  # (n_frames, n_pts)
        xyz[r < 0] = np.nan
    xyz[~np.all(np.isfinite(xyz), axis=2)] = np.nan
    if up == "y":
        xyz = np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)
    subject, names = _strip_subject(labels) if strip_prefix else ("", labels)
    markers: dict[str, np.ndarray] = {}
    for i, nm in enumerate(names):
        key, k = nm, 2
        while key in markers:  # duplicated labels keep every track
            key, k = f"{nm}#{k}", k + 1
        markers[key] = np.ascontiguousarray(xyz[:, i, :])
    first = int(header["first_frame"])
    return Recording(
        source=str(p),
        kind="markers",
        rate=rate,
        n_frames=n_frames,
        first_time=first / rate,
        markers=markers,
        units=units,
        unit_scale=scale,
        subject=subject,
        metadata={
            "format": "c3d",
            "labels": labels,
            "manufacturer": str(_param(params, "MANUFACTURER", "SOFTWARE", [""])),
            "up": up,
        },
    )
