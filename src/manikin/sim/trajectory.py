"""The trajectory record of a simulation run and its energy balance.

Rows k = 0..N are the samples t_k.  Row k holds the configuration q_k, the velocity v_k applied
over [t_k, t_k+1] (Euler) or the field at (t_k, q_k) (RKMK4), the per-port quantities computed
with it, and the energies accumulated over [0, t_k] by the integrator itself (rectangle rule
for Euler, the RK4 weights for RKMK4).

Energy balance (docs/control.md)::

    supplied by the targets  =  ΔS + ΔT + ΔU_g + D_Ba + D_Bc + D_constraints  (+ residual)

* supplied: ∫ Σ W_iᵀ r_i dt (power the moving targets put in);
* S = Σ ½ e_iᵀ K_i e_i (springs), T = ½ vᵀ A v and U_g gravity (second-order plant only);
* D_Ba = ∫ vᵀ B_a v dt, D_Bc = ∫ Σ (r_i − J_i v)ᵀ B_c,i (r_i − J_i v) dt ≥ 0;
* D_constraints = ∫ −λᵀ J_c v dt (= λᵀ φ̃/h at complementarity): dissipated when the gaps are
  ≥ 0, *negative* (energy injected) when a penetration is pushed out — kept with its sign.

The residual is O(dt) with Euler and O(dt⁴) with RKMK4.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from manikin.errors import InvalidInputError, TrajectoryFileError

__all__ = [
    "Trajectory",
    "EnergyBalance",
    "energy_balance",
    "TrajectoryExistsError",
    "scene_metadata",
    "scene_hash",
]


class TrajectoryExistsError(InvalidInputError, FileExistsError):
    """:meth:`Trajectory.save` would replace an existing file (pass ``overwrite=True``)."""


_ARRAYS = (
    "t",
    "q",
    "v",
    "stored",
    "supplied_power",
    "port_power",
    "dissipation_Ba",
    "dissipation_Bc",
    "constraint_power",
    "constraint_power_phi",
    "kinetic",
    "potential",
    "E_supplied",
    "E_Ba",
    "E_Bc",
    "E_constraint",
    "lam",
    "lam_names",
    "lam_count",
    "min_distance",
    "complementarity",
    "qp_solved",
    "qp_iterations",
    "constraint_time_s",
    "constraint_status",
)
_PORT_DICTS = ("e", "W", "V", "r")
#: Format tag written in the header; :meth:`Trajectory.load` refuses other tags.
_FORMAT = "manikin.sim.trajectory/1"


@dataclass
class Trajectory:
    """A recorded run (all numpy arrays; n = number of ports, N + 1 rows).

    Attributes
    ----------
    t (N+1,) [s]; q (N+1, nq); v (N+1, nv).
    port_names, port_dims: the ports, in order.
    e, W, V, r: dicts port name → (N+1, m_i) error, wrench (eq. 5), twist J v, target rate.
    stored (N+1, n): S_i = ½ e_iᵀK_ie_i [J].
    supplied_power (N+1, n): W_iᵀ r_i [W], power supplied by each target.
    port_power (N+1, n): W_iᵀ V_i [W], power delivered to the manikin at each port.
    dissipation_Ba (N+1,): vᵀB_a v [W]; dissipation_Bc (N+1, n): (r−Jv)ᵀB_c(r−Jv) [W].
    constraint_power (N+1,): −λᵀJ_c v [W] (power absorbed by the constraint stage; < 0 when it
    injects energy); constraint_power_phi (N+1,): λᵀφ/h [W], as reported by the QP's gaps.
    kinetic, potential (N+1,): T and U_g [J] (zeros for the first-order plant).
    E_supplied (N+1, n), E_Ba (N+1,), E_Bc (N+1, n), E_constraint (N+1,): energies [J]
    accumulated by the integrator from t_0 to t_k.
    lam (N+1, m_max): constraint forces padded with 0, lam_names (N+1, m_max) padded with "",
    lam_count (N+1,): rows used; min_distance (N+1,) [m] (nan: no contact rows);
    complementarity (N+1,); qp_solved (N+1,) bool; qp_iterations (N+1,) int;
    constraint_time_s (N+1,) [s]; constraint_status (N+1,) str ("" without a stage, else the
    stage's status, e.g. "optimal" or "infeasible" for a stage that warns instead of raising).
    status: "ok" or "infeasible"; message: why the run stopped early (else "").
    metadata: model, scene, parameters, manikin version.
    channels: extra per-sample channels, name → array whose first axis has N+1 rows (an
    architecture's, a guide's or an analysis' own state: mechanism coordinates, a tank level,
    ergonomic scores …). Numeric or string arrays; saved and loaded with the file. Add one with
    :meth:`add_channel`.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    port_names: list[str]
    port_dims: list[int]
    e: dict[str, np.ndarray]
    W: dict[str, np.ndarray]
    V: dict[str, np.ndarray]
    r: dict[str, np.ndarray]
    stored: np.ndarray
    supplied_power: np.ndarray
    port_power: np.ndarray
    dissipation_Ba: np.ndarray
    dissipation_Bc: np.ndarray
    constraint_power: np.ndarray
    constraint_power_phi: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    E_supplied: np.ndarray
    E_Ba: np.ndarray
    E_Bc: np.ndarray
    E_constraint: np.ndarray
    lam: np.ndarray
    lam_names: np.ndarray
    lam_count: np.ndarray
    min_distance: np.ndarray
    complementarity: np.ndarray
    qp_solved: np.ndarray
    qp_iterations: np.ndarray
    constraint_time_s: np.ndarray
    constraint_status: np.ndarray
    status: str = "ok"
    message: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, np.ndarray] = field(default_factory=dict)

    def add_channel(self, name: str, values: Any, *, overwrite: bool = False) -> np.ndarray:
        """Record ``values`` (first axis: one row per sample, N+1 rows) as channel ``name``.

        Raises :class:`InvalidInputError` for an empty or non-string name, a row count that is
        not ``len(self)``, an object (pickled) array, or a name already used (unless
        ``overwrite=True``). Returns the stored array.
        """
        if not isinstance(name, str) or not name or "__" in name:
            raise InvalidInputError(
                f"a trajectory channel needs a non-empty string name without '__', got {name!r}."
            )
        if name in self.channels and not overwrite:
            raise InvalidInputError(
                f"the trajectory already has a channel {name!r}; pass overwrite=True to "
                "replace it or choose another name."
            )
        arr = np.asarray(values)
        if arr.dtype == object:
            raise InvalidInputError(
                f"channel {name!r} must be a numeric or string array, not Python objects."
            )
        if arr.ndim == 0 or arr.shape[0] != len(self):
            raise InvalidInputError(
                f"channel {name!r} has {arr.shape[0] if arr.ndim else 0} rows; the trajectory "
                f"has {len(self)} samples: give one row per sample."
            )
        self.channels[name] = arr
        return arr

    def __len__(self) -> int:
        return len(self.t)

    @property
    def passivity_observer(self) -> np.ndarray:
        """E(n) = Σ_{k<n} Δt_k Σ_i W_i(k)ᵀ V_i(k) [J] (rectangle rule on the samples).

        Raises :class:`InvalidInputError` when the port powers are not all known (NaN: a
        trajectory from :meth:`from_samples` without the ports' W and V)."""
        if not np.all(np.isfinite(self.port_power[:-1])):
            raise InvalidInputError(
                "the passivity observer needs every port's wrench W and twist V, and this "
                "trajectory lacks some (NaN port power); give ports={name: {'W': ..., 'V': ...}} "
                "to Trajectory.from_samples."
            )
        dt = np.diff(self.t)
        p = self.port_power.sum(axis=1)[:-1] * dt
        return np.concatenate([[0.0], np.cumsum(p)])

    def force(self, name: str) -> np.ndarray:
        """λ of constraint row ``name`` over time (0 where the row is absent)."""
        return np.where(self.lam_names == name, self.lam, 0.0).sum(axis=1)

    # -- building from a planner's own samples ----------------------------------------------
    @classmethod
    def from_samples(
        cls,
        model: Any,
        t: Any,
        q: Any,
        *,
        v: Any = None,
        ports: Mapping[str, Mapping[str, Any]] | None = None,
        stored: Any = None,
        dissipation_Ba: Any = None,
        dissipation_Bc: Any = None,
        constraint_power: Any = None,
        kinetic: Any = None,
        potential: Any = None,
        order: int = 1,
        scene: Any = None,
        channels: Mapping[str, Any] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> Trajectory:
        """A trajectory from samples a planner recorded in its own loop (N + 1 rows).

        ``model``: the :class:`manikin.Model` (its name is recorded, for
        ``manikin view``); ``t`` (N+1,) [s] strictly increasing; ``q`` (N+1, nq); ``v``
        (N+1, nv) [rad/s, m/s] (absent: NaN).  ``ports``: port name → ``{"e", "W", "V", "r"}``
        arrays of shape (N+1, m) (error, wrench, twist J v, target rate); a missing entry is
        NaN.  ``stored`` (N+1, n) [J]: the springs' S_i; ``dissipation_Ba`` (N+1,) [W]: vᵀB_a v;
        ``dissipation_Bc`` (N+1, n) [W]; ``constraint_power`` (N+1,) [W]: −λᵀJ_c v (pass zeros
        when there is no constraint stage); absent: NaN.  ``kinetic``, ``potential`` (N+1,)
        [J]: T and U_g; absent: 0 for a first-order plant (``order=1``, which has neither), NaN
        for ``order=2``.  Powers W_iᵀr_i and W_iᵀV_i are computed from the port arrays; the
        energies E_* are accumulated by the rectangle rule E(t_k) = Σ_{j<k} P_j (t_{j+1} − t_j)
        (the Euler integrator's rule).  Constraint rows are empty (no λ), ``min_distance`` NaN.

        NaN marks what was not given: :func:`energy_balance` and :attr:`passivity_observer`
        refuse (:class:`InvalidInputError`, naming the missing inputs) instead of answering.
        ``channels``: extra per-sample arrays (see :meth:`add_channel`); ``metadata``: merged
        into the recorded metadata.  Raises :class:`InvalidInputError` for wrong shapes,
        non-finite values given, or a non-increasing ``t``.
        """
        from manikin._version import __version__

        nq, nv = int(model.nq), int(model.nv)
        tt = _sample_times(t)
        rows = len(tt)
        qq = _samples("q", q, (rows, nq))
        vv = np.full((rows, nv), np.nan) if v is None else _samples("v", v, (rows, nv))
        ports = dict(ports or {})
        names = [str(n) for n in ports]
        per: dict[str, dict[str, np.ndarray]] = {d: {} for d in _PORT_DICTS}
        dims: list[int] = []
        for name, rec in ports.items():
            given, m = _port_arrays(name, rec, rows)
            dims.append(m)
            for d in _PORT_DICTS:
                per[d][str(name)] = given.get(d, np.full((rows, m), np.nan))
        n = len(names)

        def rowdot(a: str, b: str) -> np.ndarray:
            if not n:
                return np.zeros((rows, 0))
            return np.stack([np.sum(per[a][nm] * per[b][nm], axis=1) for nm in names], axis=1)

        def opt(name: str, x: Any, shape: tuple[int, ...], default: float) -> np.ndarray:
            return np.full(shape, default) if x is None else _samples(name, x, shape)

        if order not in (1, 2):
            raise InvalidInputError(f"order must be 1 (first-order plant) or 2, got {order!r}.")
        zero_if_first = 0.0 if order == 1 else np.nan
        supplied = rowdot("W", "r")
        p_Ba = opt("dissipation_Ba", dissipation_Ba, (rows,), np.nan)
        p_Bc = opt("dissipation_Bc", dissipation_Bc, (rows, n), np.nan)
        p_c = opt("constraint_power", constraint_power, (rows,), np.nan)
        dt = np.diff(tt)

        def accumulate(p: np.ndarray) -> np.ndarray:
            acc = np.cumsum(p[:-1] * (dt if p.ndim == 1 else dt[:, None]), axis=0)
            return np.concatenate([np.zeros((1, *p.shape[1:])), acc], axis=0)

        meta: dict[str, Any] = {
            "model": getattr(model, "name", None),
            **scene_metadata(scene),
            "manikin_version": __version__,
            "source": "Trajectory.from_samples",
            "parameters": {"order": order, "steps": rows - 1},
        }
        meta.update(dict(metadata or {}))
        traj = cls(
            t=tt,
            q=qq,
            v=vv,
            port_names=names,
            port_dims=dims,
            **per,
            stored=opt("stored", stored, (rows, n), np.nan),
            supplied_power=supplied,
            port_power=rowdot("W", "V"),
            dissipation_Ba=p_Ba,
            dissipation_Bc=p_Bc,
            constraint_power=p_c,
            constraint_power_phi=p_c.copy(),
            kinetic=opt("kinetic", kinetic, (rows,), zero_if_first),
            potential=opt("potential", potential, (rows,), zero_if_first),
            E_supplied=accumulate(supplied),
            E_Ba=accumulate(p_Ba),
            E_Bc=accumulate(p_Bc),
            E_constraint=accumulate(p_c),
            lam=np.zeros((rows, 0)),
            lam_names=np.zeros((rows, 0), dtype="<U1"),
            lam_count=np.zeros(rows, dtype=int),
            min_distance=np.full(rows, np.nan),
            complementarity=np.zeros(rows),
            qp_solved=np.zeros(rows, dtype=bool),
            qp_iterations=np.zeros(rows, dtype=int),
            constraint_time_s=np.zeros(rows),
            constraint_status=np.full(rows, "", dtype="<U1"),
            metadata=meta,
        )
        for cname, arr in (channels or {}).items():
            traj.add_channel(cname, arr)
        return traj

    # -- persistence -----------------------------------------------------------------------
    def save(self, path: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write an ``.npz`` (arrays + JSON metadata).  Refuses to replace an existing file
        unless ``overwrite=True``.  The write is atomic (a temporary file in the same folder,
        then ``os.replace``): if it fails midway, an existing file keeps its old content."""
        path = Path(path)
        if path.suffix != ".npz":
            path = (
                path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
            )
        if path.exists() and not overwrite:
            raise TrajectoryExistsError(
                f"{str(path)!r} exists; pass overwrite=True to replace it or choose another path."
            )
        if not path.parent.is_dir():
            raise InvalidInputError(
                f"cannot save the trajectory to {str(path)!r}: folder {str(path.parent)!r} does "
                "not exist; create it first or choose another path."
            )
        arrays: dict[str, np.ndarray] = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        for d in _PORT_DICTS:
            for i, name in enumerate(self.port_names):
                arrays[f"{d}__{i}"] = getattr(self, d)[name]
        for name, arr in self.channels.items():
            arrays[f"ch__{name}"] = np.asarray(arr)
        header = {
            "channels": list(self.channels),
            "port_names": self.port_names,
            "port_dims": self.port_dims,
            "status": self.status,
            "message": self.message,
            "metadata": self.metadata,
            "format": _FORMAT,
        }
        arrays["header_json"] = np.array(json.dumps(header, default=_jsonable))
        from manikin._atomic import write_atomic

        # temporary file beside ``path`` then os.replace: a failed write keeps the old file
        write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Trajectory:
        """Read a file written by :meth:`save`.

        Raises :class:`~manikin.errors.TrajectoryFileError` (an :class:`InvalidInputError`) for
        a missing file, a file that is not a readable ``.npz`` (empty, text, another binary
        format, corrupt, truncated, pickled data), or one that is not a complete manikin
        trajectory (no header, arrays missing: e.g. written by another version).
        """
        path = Path(path)
        if not path.is_file():
            raise TrajectoryFileError(
                f"trajectory file {str(path)!r} does not exist; check the path (a run is "
                "written by Trajectory.save)."
            )
        where = f"trajectory file {str(path)!r}"
        why = _not_an_archive(path)
        if why:
            raise TrajectoryFileError(
                f"{where} cannot be read as an .npz archive: {why}. Give the .npz file that "
                "Trajectory.save wrote, or re-run the simulation and save it."
            )
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            why = "pickled data, not loaded for safety" if "pickle" in str(exc) else str(exc)
            raise TrajectoryFileError(
                f"{where} cannot be read as an .npz archive ({why}); it is corrupt, truncated or "
                "not a trajectory. Re-run the simulation and save it with Trajectory.save."
            ) from exc
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise TrajectoryFileError(
                f"{where} holds a single array, not an .npz archive written by Trajectory.save."
            )
        with z:
            if "header_json" not in z:
                raise TrajectoryFileError(f"{str(path)!r} is not a manikin trajectory file.")
            try:
                header = json.loads(str(z["header_json"]))
                names = list(header["port_names"])
                dims = list(header["port_dims"])
                status, message, metadata = header["status"], header["message"], header["metadata"]
            except (ValueError, KeyError, TypeError) as exc:
                raise TrajectoryFileError(
                    f"{where} has a damaged header ({type(exc).__name__}: {exc}); re-run the "
                    "simulation and save it again."
                ) from exc
            fmt = header.get("format")
            if fmt != _FORMAT:
                raise TrajectoryFileError(
                    f"{where} has format {fmt!r}; this manikin reads {_FORMAT!r}. Load it with "
                    "the manikin version that wrote it, or re-run the simulation."
                )
            keys = list(_ARRAYS) + [f"{d}__{i}" for d in _PORT_DICTS for i in range(len(names))]
            missing = [k for k in keys if k not in z]
            if missing:
                raise TrajectoryFileError(
                    f"{where} lacks the arrays {missing[:8]}{' …' if len(missing) > 8 else ''} "
                    "(written by an older or newer manikin version?); re-run the simulation "
                    "and save it with this version."
                )
            try:
                kw: dict[str, Any] = {k: z[k] for k in _ARRAYS}
                for d in _PORT_DICTS:
                    kw[d] = {n: z[f"{d}__{i}"] for i, n in enumerate(names)}
                channel_names = list(header.get("channels", []))
                lost = [c for c in channel_names if f"ch__{c}" not in z]
                if lost:
                    raise TrajectoryFileError(
                        f"{where} lists channels {lost} that it does not hold; it is truncated "
                        "or was edited. Re-run the simulation and save it again."
                    )
                kw["channels"] = {c: z[f"ch__{c}"] for c in channel_names}
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise TrajectoryFileError(
                    f"{where} has an unreadable array ({exc}); it is corrupt or holds pickled "
                    "objects. Re-run the simulation and save it again."
                ) from exc
        return cls(
            port_names=names,
            port_dims=dims,
            status=status,
            message=message,
            metadata=metadata,
            **kw,
        )


def _samples(name: str, x: Any, shape: tuple[int, ...] | None) -> np.ndarray:
    """``x`` as a finite float array (of ``shape`` when given), else :class:`InvalidInputError`."""
    try:
        arr = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} is not a numeric array ({exc}).") from exc
    if shape is not None and arr.shape != shape:
        raise InvalidInputError(
            f"{name} has shape {arr.shape}; needs {shape} (one row per sample of t)."
        )
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(
            f"{name} contains NaN or inf; give finite values (leave an unknown quantity out "
            "instead: it is then recorded as NaN)."
        )
    return arr


def _sample_times(t: Any) -> np.ndarray:
    """``t`` as a 1-D array of N+1 ≥ 1 strictly increasing times [s]; raises
    :class:`InvalidInputError` naming the first non-increasing pair otherwise."""
    tt = _samples("t", t, None)
    if tt.ndim != 1 or len(tt) < 1:
        raise InvalidInputError(f"t must be a 1-D array of N+1 ≥ 1 times [s], got {tt.shape}.")
    if np.any(np.diff(tt) <= 0):
        k = int(np.argmax(np.diff(tt) <= 0))
        raise InvalidInputError(
            f"t must be strictly increasing; t[{k + 1}] = {tt[k + 1]} ≤ t[{k}] = {tt[k]}."
        )
    return tt


def _port_arrays(name: Any, rec: Any, rows: int) -> tuple[dict[str, np.ndarray], int]:
    """The arrays given for port ``name`` (a dict with some of e, W, V, r, each (rows, m),
    one m for all) and its dimension m; raises :class:`InvalidInputError` for anything else."""
    if not isinstance(rec, Mapping):
        raise InvalidInputError(
            f"ports[{name!r}] must be a dict with arrays 'e', 'W', 'V', 'r', got "
            f"{type(rec).__name__}."
        )
    bad = set(rec) - set(_PORT_DICTS)
    if bad:
        raise InvalidInputError(
            f"ports[{name!r}] has unknown keys {sorted(bad)}; allowed: e, W, V, r."
        )
    if not rec:
        raise InvalidInputError(f"ports[{name!r}] is empty; give at least one of e, W, V, r.")
    given = {k: _samples(f"ports[{name!r}][{k!r}]", a, None) for k, a in rec.items()}
    m = None
    for k, a in given.items():
        if a.ndim != 2 or a.shape[0] != rows or (m is not None and a.shape[1] != m):
            want = f"({rows}, m)" if m is None else f"({rows}, {m})"
            raise InvalidInputError(
                f"ports[{name!r}][{k!r}] has shape {a.shape}; needs {want} (one row per "
                "sample, the same port dimension m for e, W, V and r)."
            )
        m = a.shape[1]
    return given, int(m)


def _not_an_archive(path: Path) -> str:
    """Why ``path`` is certainly not an ``.npz`` / ``.npy`` file ("" when it may be one)."""
    with open(path, "rb") as fh:
        head = fh.read(256)
    if not head:
        return "the file is empty"
    if head.startswith((b"PK", b"\x93NUMPY")):
        return ""  # a zip (.npz) or .npy: np.load says more
    if head[:1] == b"\x80" and len(head) > 1 and head[1] <= 5:
        return "it holds pickled Python objects (not loaded, for safety), not numpy arrays"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is not None and all(c.isprintable() or c in "\t\r\n" for c in text.rstrip("\x00")):
        first = text.splitlines()[0][:40] if text.strip() else text[:40]
        return f"it is a text file (it starts with {first!r}), not a binary .npz archive"
    return f"it is not a zip archive (.npz files start with b'PK'; this one with {head[:8]!r})"


def scene_hash(description: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a scene description (:meth:`manikin.scene.description.Scene.to_dict`) in
    canonical
    JSON (sorted keys, no spaces): equal for two files that describe the same scene whatever
    their comments, layout or key order."""
    text = json.dumps(description, sort_keys=True, separators=(",", ":"), default=_jsonable)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def scene_metadata(scene: Any) -> dict[str, Any]:
    """What a trajectory records about the scene it ran in (metadata keys).

    ``scene``: its name (``None`` without a scene; ``str(scene)`` for an object without a
    name); for a :class:`manikin.scene.description.Scene`, also ``scene_description`` (its
    :meth:`~manikin.scene.description.Scene.to_dict`, from which
    :func:`manikin.scene.description.scene_from_dict`
    rebuilds it: the run is viewable without the file, from any folder, after the file moved
    or changed), ``scene_sha256`` (:func:`scene_hash` of the description, to tell whether a
    file given later describes the same scene) and ``scene_source`` (the file it was loaded
    from, for information; ``None`` for a scene built in code).
    """
    if scene is None:
        return {"scene": None}
    out: dict[str, Any] = {"scene": getattr(scene, "name", str(scene))}
    to_dict = getattr(scene, "to_dict", None)
    if callable(to_dict):
        desc = json.loads(json.dumps(to_dict(), default=_jsonable))
        src = getattr(scene, "source", None)
        out.update(
            scene_description=desc,
            scene_sha256=scene_hash(desc),
            scene_source=None if src is None else str(src),
        )
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


@dataclass(frozen=True)
class EnergyBalance:
    """supplied = Δstored + ΔT + ΔU_g + D_Ba + D_Bc + D_constraints + residual  [J], and, when
    the run recorded them (an architecture other than the plain sum, a potential, guides):

        supplied + internal + guide_supplied
            = Δstored + ΔT + ΔU_g + D_Ba + D_Bc + D_constraints + architecture
              + guide_delta_stored + guide_dissipated + residual

    (``architecture`` = ∫P_arch, P_arch = Σ W_iᵀJ_i v − vᵀΓ_arch(W); ``internal`` = ∫vᵀΓ_int).

    ``relative_residual = |residual| / (|supplied| + |Δstored| + |ΔT| + |ΔU_g| + D_Ba + D_Bc +
    |D_constraints|)`` (0 when every term is 0).  ``per_port`` maps a port name to its
    (supplied, Δstored, D_Bc).
    """

    supplied: float
    delta_stored: float
    delta_kinetic: float
    delta_potential: float
    dissipated_Ba: float
    dissipated_Bc: float
    dissipated_constraints: float
    residual: float
    relative_residual: float
    per_port: dict[str, tuple[float, float, float]]
    #: ∫P_arch [J]: energy absorbed by the architecture (negative: injected, e.g. by a
    #: prioritised projection); 0 without the channel
    architecture: float = 0.0
    #: ∫vᵀΓ_int [J]: energy the internal potential's channel delivered to the plant
    internal: float = 0.0
    #: the guides' (virtual mechanisms') supplied energy, stored-energy change, dissipation [J]
    guide_supplied: float = 0.0
    guide_delta_stored: float = 0.0
    guide_dissipated: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def energy_balance(traj: Trajectory) -> EnergyBalance:
    """The energy balance of a recorded run (see the module docstring)."""
    if not isinstance(traj, Trajectory):
        raise InvalidInputError(
            f"energy_balance needs a manikin.Trajectory, got {type(traj).__name__}."
        )
    if len(traj.t) < 1:
        raise InvalidInputError("the trajectory is empty.")
    needs = {  # quantity -> what to give Trajectory.from_samples
        "E_supplied": ("the supplied energy", "each port's W and r"),
        "stored": ("the springs' stored energy", "stored="),
        "kinetic": ("the kinetic energy", "kinetic="),
        "potential": ("the gravity potential", "potential="),
        "E_Ba": ("the B_a dissipation", "dissipation_Ba="),
        "E_Bc": ("the B_c dissipation", "dissipation_Bc="),
        "E_constraint": ("the constraint power", "constraint_power= (zeros without contacts)"),
    }
    lacking = [k for k in needs if not np.all(np.isfinite(np.asarray(getattr(traj, k))[[0, -1]]))]
    if lacking:
        what = "; ".join(f"{needs[k][0]} ({k}: give {needs[k][1]})" for k in lacking)
        raise InvalidInputError(
            f"cannot compute the energy balance: the trajectory lacks {what}. These are NaN "
            "(not recorded, or the run diverged); record them (Trajectory.from_samples "
            "arguments in brackets) or use a trajectory from manikin.simulate."
        )
    supplied = float(traj.E_supplied[-1].sum() - traj.E_supplied[0].sum())
    dS = float(traj.stored[-1].sum() - traj.stored[0].sum())
    dT = float(traj.kinetic[-1] - traj.kinetic[0])
    dU = float(traj.potential[-1] - traj.potential[0])
    dBa = float(traj.E_Ba[-1] - traj.E_Ba[0])
    dBc = float(traj.E_Bc[-1].sum() - traj.E_Bc[0].sum())
    dc = float(traj.E_constraint[-1] - traj.E_constraint[0])
    extra = {k: _channel_delta(traj, c) for k, c in _BALANCE_CHANNELS.items()}
    inflow = supplied + extra["internal"] + extra["guide_supplied"]
    outflow = extra["architecture"] + extra["guide_delta_stored"] + extra["guide_dissipated"]
    residual = inflow - (dS + dT + dU + dBa + dBc + dc + outflow)
    scale = abs(supplied) + abs(dS) + abs(dT) + abs(dU) + abs(dBa) + abs(dBc) + abs(dc)
    scale += sum(abs(x) for x in extra.values())
    per_port = {
        n: (
            float(traj.E_supplied[-1, i] - traj.E_supplied[0, i]),
            float(traj.stored[-1, i] - traj.stored[0, i]),
            float(traj.E_Bc[-1, i] - traj.E_Bc[0, i]),
        )
        for i, n in enumerate(traj.port_names)
    }
    return EnergyBalance(
        supplied=supplied,
        delta_stored=dS,
        delta_kinetic=dT,
        delta_potential=dU,
        dissipated_Ba=dBa,
        dissipated_Bc=dBc,
        dissipated_constraints=dc,
        residual=residual,
        relative_residual=abs(residual) / scale if scale > 0 else 0.0,
        per_port=per_port,
        **extra,
    )


#: EnergyBalance field ← the channel whose last − first row it is (when recorded)
_BALANCE_CHANNELS = {
    "architecture": "E_arch",
    "internal": "E_internal",
    "guide_supplied": "E_guide_supplied",
    "guide_delta_stored": "guide_stored",
    "guide_dissipated": "E_guide_dissipated",
}


def _channel_delta(traj: Trajectory, name: str) -> float:
    """Last minus first row of a scalar channel, 0 when the trajectory does not have it."""
    arr = traj.channels.get(name)
    if arr is None or len(arr) == 0:
        return 0.0
    return float(np.asarray(arr, dtype=float)[-1] - np.asarray(arr, dtype=float)[0])
