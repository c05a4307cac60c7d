"""The passivity report: the bundled scenarios on the 50th-percentile manikin, as HTML + JSON.

``manikin report --out DIR`` (and ``make run``, which writes to ``out/``) runs the scenarios
below on ``manikin_m50`` with the first-order plant ``B_a v = Γ`` (eq. 1) and writes

* ``DIR/verdicts.json`` — one entry per architecture × scenario: ``verdict`` (``"passive"``,
  ``"not passive"`` or ``"not available"``), ``expected``, ``min_observer`` (J), ``beta2`` (J),
  ``min_eig`` (smallest eigenvalue of the symmetric power matrix, W/N²), ``energy_per_cycle``
  (J/cycle; negative = generated), and scenario-specific ``details``;
* ``DIR/report.html`` — self-contained (plots inline as base64 PNG, no external resource): the
  model and parameters, a summary table of all verdicts, one section per scenario.

Scenarios (each a function ``ctx -> Section``, see :data:`SCENARIOS`):

1. ``certificate`` — instantaneous certificate ``λ_min(sym M(q))`` on seeded random
   configurations (:func:`manikin.analysis.passivity.certify`), counterexample verified through the
   architecture's torque;
2. ``eq4`` — the paper's constructive counterexample (eq. 4) with real frames, held;
3. ``dynamic`` — damped springs with periodic targets on two ports: energy per cycle;
4. ``internal_potential`` — eqs. 7–8 and the three remedies;
5. ``linearised`` — KYP LMI and frequency sweep on the cases above;
6. ``drill`` — the drill-and-lamp experiment with virtual-mechanism guides (when available);
7. ``audit`` — black-box audits of placo and pink (when available);
8. ``contacts`` — the constraint stage on the lean-on-the-table run (when available).

Scenarios 6–8 run other modules' analyses (``analyses/drill_guide.py``,
:mod:`manikin.analysis.audit`,
``analyses/lean_on_table.py``); when one is missing or fails, its verdicts are "not available"
with the reason, and the rest of the report is still written.  See ``docs/report.md``.

Everything is deterministic for a given ``seed`` (configurations ``random_configuration(seed +
k)``); ``verdicts.json`` holds no timing, so two runs with one seed give identical files.
"""

from __future__ import annotations

import base64
import contextlib
import html
import importlib
import importlib.util
import io
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from manikin.errors import InvalidInputError

__all__ = [
    "REPORT_FILES",
    "ReportExistsError",
    "Verdict",
    "Figure",
    "Table",
    "Section",
    "ReportContext",
    "ReportResult",
    "BimanualSymmetryPotential",
    "SCENARIOS",
    "run_report",
    "render_html",
    "verdicts_document",
]

#: The files a report writes into its output folder.
REPORT_FILES = ("report.html", "verdicts.json")

PASSIVE = "passive"
NOT_PASSIVE = "not passive"
NOT_AVAILABLE = "not available"

_MEANING = {
    PASSIVE: "no input can draw more than the initially stored energy β² from the ports "
    "(certified, or the observer stayed above −β² on the runs shown)",
    NOT_PASSIVE: "a counterexample was found — inputs for which the ports deliver "
    "more energy than was stored, so the architecture can create energy",
    NOT_AVAILABLE: "the module this scenario needs is not installed or failed",
}


class ReportExistsError(InvalidInputError, FileExistsError):
    """The output folder already holds a report file (pass ``overwrite=True`` / --overwrite)."""


# ================================================================================================
# data
# ================================================================================================
@dataclass
class Verdict:
    """One architecture × scenario verdict (see the module docstring for the fields)."""

    architecture: str
    scenario: str
    verdict: str
    expected: str | None = None
    min_observer: float | None = None
    beta2: float | None = None
    min_eig: float | None = None
    energy_per_cycle: float | None = None
    meaning: str = ""
    details: dict = field(default_factory=dict)

    @property
    def as_expected(self) -> bool | None:
        if self.expected is None or self.verdict == NOT_AVAILABLE:
            return None
        return self.verdict == self.expected

    def to_json(self) -> dict:
        return {
            "architecture": self.architecture,
            "scenario": self.scenario,
            "verdict": self.verdict,
            "expected": self.expected,
            "as_expected": self.as_expected,
            "min_observer": _num(self.min_observer),
            "beta2": _num(self.beta2),
            "min_eig": _num(self.min_eig),
            "energy_per_cycle": _num(self.energy_per_cycle),
            "meaning": self.meaning,
            "details": _clean(self.details),
        }


@dataclass
class Figure:
    """A plot: PNG bytes and a caption."""

    caption: str
    png: bytes


@dataclass
class Table:
    caption: str
    header: list[str]
    rows: list[list[Any]]


@dataclass
class Section:
    """The result of one scenario: verdicts, and what the HTML shows about it."""

    key: str
    title: str
    verdicts: list[Verdict] = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    seconds: float = 0.0
    available: bool = True


@dataclass
class ReportContext:
    """Shared inputs of the scenarios.  ``store`` passes results between scenarios (e.g. the
    worst configurations of the certificate to the linearised check)."""

    model: Any
    B_a: np.ndarray
    seed: int = 0
    quick: bool = False
    n_configurations: int = 1000
    store: dict = field(default_factory=dict)

    @property
    def nv(self) -> int:
        return int(self.model.nv)


@dataclass
class ReportResult:
    """What :func:`run_report` produced: the sections, all verdicts, the JSON document and the
    written paths (``None`` when nothing was written)."""

    sections: list[Section]
    verdicts: list[Verdict]
    document: dict
    html_path: Path | None
    json_path: Path | None
    seconds: float


# ================================================================================================
# small helpers
# ================================================================================================
def _num(x: Any, digits: int = 12) -> float | None:
    """A JSON-safe float rounded to ``digits`` significant digits (None for None / non-finite)."""
    if x is None:
        return None
    x = float(x)
    if not math.isfinite(x):
        return None
    if x == 0.0:
        return 0.0
    return float(f"{x:.{digits}g}")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def _fmt(x: Any, prec: int = 4) -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return "−∞" if x < 0 else ("+∞" if x > 0 else "nan")
    if x != 0 and (abs(x) < 10 ** (-prec + 1) or abs(x) >= 1e5):
        return f"{x:.{prec - 1}e}"
    return f"{x:.{prec}g}"


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, metadata={"Software": None})
    _plt().close(fig)
    return buf.getvalue()


def _passive(flag: bool) -> str:
    return PASSIVE if flag else NOT_PASSIVE


def _frame_ports(model, spec: Sequence[tuple[str, str]]):
    """Jacobian functions for ``[(frame, "pos" | "6d"), …]``."""
    from manikin.analysis.passivity import frame_jacobian_fn

    return [frame_jacobian_fn(model, f, slice(0, 3) if kind == "pos" else None) for f, kind in spec]


def _port_label(spec: Sequence[tuple[str, str]]) -> str:
    return " > ".join(f"{f} ({'position' if k == 'pos' else '6D'})" for f, k in spec)


# ================================================================================================
# the bimanual symmetry potential (internal potential of scenario 4)
# ================================================================================================
class BimanualSymmetryPotential:
    """``U(q) = ½ h ‖x_r(q) − S x_l(q) − c‖²`` (J with h in N/m): keeps the left palm at the
    mirror image of the right palm (S = diag(1, −1, 1), the sagittal mirror y → −y; the manikin
    faces +x), ``c = x_r(q_ref) − S x_l(q_ref)`` so that U(q_ref) = 0 is its minimum.

    Gradient on the tangent space (LOCAL_WORLD_ALIGNED linear Jacobians):
    ``∂U/∂q = h (J_rᵀ e − J_lᵀ Sᵀ e)``, ``e = x_r − S x_l − c``.  Projected into the null space
    of the right palm's task (eq. 7), the first term vanishes (``Π_1ᵀ J_rᵀ = 0``): the left palm
    is pulled towards the mirror of the right one without any reaction on the right palm — the
    non-reciprocal coupling that lets port 2 draw energy from U over a cycle.
    """

    def __init__(
        self,
        model,
        h: float,
        q_ref: np.ndarray,
        frames: tuple[str, str] = ("right_palm", "left_palm"),
    ):
        from manikin.analysis.passivity import frame_jacobian_fn

        if not (np.isfinite(h) and h >= 0):
            raise InvalidInputError(f"h={h} must be finite and ≥ 0 (N/m).")
        self.model = getattr(model, "model", model)
        for f in frames:
            if not self.model.existFrame(f):
                raise InvalidInputError(f"model has no frame {f!r}.")
        self.h = float(h)
        self.S = np.diag([1.0, -1.0, 1.0])
        self._fids = [self.model.getFrameId(f) for f in frames]
        self._data = self.model.createData()
        self._last: tuple[bytes, np.ndarray] | None = None  # (q, e) of the last error()
        self._jr = frame_jacobian_fn(model, frames[0], slice(0, 3))
        self._jl = frame_jacobian_fn(model, frames[1], slice(0, 3))
        xr, xl = self._positions(q_ref)
        self.c = xr - self.S @ xl

    def _positions(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions of the two frames (m), one forward-kinematics pass for both."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.model, self._data, np.asarray(q, float))
        return tuple(self._data.oMf[f].translation.copy() for f in self._fids)

    def error(self, q: np.ndarray) -> np.ndarray:
        """``x_r − S x_l − c`` (m); the last one is kept (a step asks for the value and the
        gradient at the same q)."""
        key = np.asarray(q, float).tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1].copy()
        xr, xl = self._positions(q)
        e = xr - self.S @ xl - self.c
        self._last = (key, e.copy())
        return e

    def value(self, q: np.ndarray) -> float:
        e = self.error(q)
        return 0.5 * self.h * float(e @ e)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        e = self.error(q)
        return self.h * (self._jr(q).T @ e - self._jl(q).T @ (self.S.T @ e))


class _Sum:
    """U = Σ U_k for duck-typed potentials (value, gradient, model)."""

    def __init__(self, terms):
        self.terms = list(terms)
        self.model = self.terms[0].model

    def value(self, q):
        return float(sum(t.value(q) for t in self.terms))

    def gradient(self, q):
        return np.sum([t.gradient(q) for t in self.terms], axis=0)


def _hessian(model, grad: Callable[[np.ndarray], np.ndarray], q: np.ndarray, eps: float = 1e-6):
    """Central-difference Hessian of a tangent-space gradient through ``pin.integrate``."""
    import pinocchio as pin

    pm = getattr(model, "model", model)
    nv = pm.nv
    H = np.empty((nv, nv))
    for k in range(nv):
        d = np.zeros(nv)
        d[k] = eps
        H[:, k] = (grad(pin.integrate(pm, q, d)) - grad(pin.integrate(pm, q, -d))) / (2 * eps)
    return 0.5 * (H + H.T)


# ================================================================================================
# scenario 1: instantaneous certificates on random configurations
# ================================================================================================
PRIORITY_PAIRS = (
    (("right_tool", "pos"), ("right_palm", "pos")),
    (("right_palm", "pos"), ("eyes", "pos")),
    (("right_palm", "pos"), ("left_palm", "pos")),
)


def scenario_certificates(ctx: ReportContext) -> Section:
    from manikin.analysis.passivity import certify
    from manikin.control.architectures import (
        ExtendedProjection,
        PlainSum,
        Prioritized,
        internal_velocity,
    )
    from manikin.control.potentials import JointCentring

    sec = Section("certificate", "1. Instantaneous certificate on random configurations")
    m, B, n = ctx.model, ctx.B_a, ctx.n_configurations
    spec = PRIORITY_PAIRS[0]
    jacs = _frame_ports(m, spec)
    archs = {
        "plain sum": (PlainSum(), PASSIVE),
        "prioritized": (Prioritized(damping=0.0), NOT_PASSIVE),
        # the two points of one rigid body stack to a rank-5 task: damped projector
        "extended projection": (ExtendedProjection(alpha=1.0, damping=1e-10), PASSIVE),
    }
    results = {}
    for name, (arch, expected) in archs.items():
        r = certify(arch, m, None, jacs, B, n=n, seed=ctx.seed)
        results[name] = r
        details = {
            "ports": _port_label(spec),
            "n_configurations": int(r.min_eigs.size),
            "n_negative": int(r.n_negative),
            "share_negative": r.n_negative / r.min_eigs.size,
            "largest_min_eig": float(r.min_eigs.max()),
            "worst_configuration_seed": ctx.seed + int(r.worst_index),
            "verified_power": r.verified_power,
            "counterexample_verified": bool(r.verified),
        }
        if not r.passive:
            details["counterexample_wrenches"] = [w.tolist() for w in r.worst.eigvec]
        if name == "extended projection":
            # the potential channel must be invisible at every port: J_i v_int = 0
            U = JointCentring(m)
            worst = 0.0
            for q in r.configurations[::10]:
                Js = [f(q) for f in jacs]
                g = U.gradient(q)
                vi = internal_velocity(arch, Js, B, g)
                v0 = -arch.alpha * np.linalg.solve(B, g)  # the unprojected potential's motion
                rel = max(np.linalg.norm(J @ vi) for J in Js) / max(
                    max(np.linalg.norm(J @ v0) for J in Js), 1e-300
                )
                worst = max(worst, float(rel))
            details["potential"] = "joint centring (α = 1), checked on every 10th configuration"
            details["max_port_motion_of_potential_rel"] = worst
        passive = r.passive and (name != "extended projection" or worst < 1e-6)
        sec.verdicts.append(
            Verdict(
                name,
                "certificate",
                _passive(passive),
                expected,
                beta2=0.0,
                min_eig=float(r.min_eigs.min()),
                meaning=(
                    f"λ_min(sym M) ≥ 0 on all {r.min_eigs.size} configurations"
                    if passive
                    else f"sym M has a negative eigenvalue on {r.n_negative} of "
                    f"{r.min_eigs.size} configurations; its eigenvector, pushed through the "
                    f"architecture's torque and B_a v = Γ, supplies {r.verified_power:.4g} W"
                ),
                details=details,
            )
        )
    # the other priority pairs (the same certificate, a table)
    rows = []
    for pair in PRIORITY_PAIRS:
        if pair == spec:
            rp, rs = results["prioritized"], results["plain sum"]
        else:
            jp = _frame_ports(m, pair)
            rp = certify(Prioritized(damping=0.0), m, None, jp, B, n=n, seed=ctx.seed)
            rs = certify(PlainSum(), m, None, jp, B, n=n, seed=ctx.seed)
        rows.append(
            [
                _port_label(pair),
                _fmt(rp.min_eigs.min()),
                f"{rp.n_negative} / {rp.min_eigs.size}",
                _fmt(rp.verified_power),
                _fmt(rs.min_eigs.min()),
            ]
        )
        ctx.store.setdefault("prio_pairs", []).append(
            {"ports": _port_label(pair), "min_eig": rp.min_eigs.min(), "n_neg": rp.n_negative}
        )
    # for the linearised scenario (plain data: it may run in another process)
    ctx.store["certificate"] = {"spec": spec, "worst_q": results["prioritized"].worst_q}
    # virtual mechanism: its port map, when the guides module provides one
    vm = _vm_certificate(ctx)
    sec.verdicts.append(vm)

    sec.tables.append(
        Table(
            "Prioritized (dynamic projector, 2 levels, damping 0) on three port pairs, same "
            "configurations; plain sum alongside.",
            [
                "ports (priority order)",
                "prioritized min λ",
                "negative",
                "verified power (W)",
                "plain sum min λ",
            ],
            rows,
        )
    )
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.4))
    curves = [(name, r.min_eigs) for name, r in results.items()]
    if "vm_eigs" in ctx.store:
        curves.append(("virtual mechanism (drill + lamp guides)", ctx.store["vm_eigs"]))
    for name, e in curves:
        ax.plot(np.linspace(0, 100, e.size), np.sort(e), label=name, lw=1.5)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("share of configurations [%] (sorted)")
    ax.set_ylabel("λ_min(sym M(q))  [W/N²]")
    ax.set_title(f"{_port_label(spec)}, {n} seeded configurations", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Smallest eigenvalue of the symmetric port power matrix on each random "
            "configuration, sorted. Below zero the architecture can generate energy at that "
            "configuration; the plain sum, the extended projection and the virtual mechanism "
            "stay at 0 (their matrices are PSD and rank-deficient), to round-off.",
            _png(fig),
        )
    )
    sec.paragraphs += [
        f"Ports {_port_label(spec)}; first-order plant B_a v = Γ. For a memoryless architecture "
        "v = Σ N_j W_j the port power is Σ W_iᵀV_i = wᵀMw with M_ij = J_i N_j; it is passive at q "
        "iff sym(M) ⪰ 0, and the eigenvector of a negative eigenvalue is a counterexample wrench "
        "set. Configurations: model.random_configuration(seed + k), k < "
        f"{n}, seed = {ctx.seed}.",
        "Every counterexample is verified independently of the power matrix: the eigenvector "
        "wrenches go through the architecture's torque, v = B_a⁻¹Γ, V_i = J_i v, and the "
        "recomputed power must equal λ_min and be negative. The extended projection carries a "
        "joint-centring potential (α = 1); its port matrix is the plain sum's and its potential "
        "is checked invisible at every port: the port motion it leaves, max ‖J_i v_int‖ "
        "relative to the unprojected potential's, is below 1e-6 (damped projector, "
        "ε² = 1e-10, because the two points of one body stack to a rank-5 task).",
    ]
    return sec


def _drill_module():
    """:mod:`manikin.experiments.drill` (the drill-and-lamp experiment)."""
    from manikin.experiments import drill

    return drill


_DRILL = dict(duration=2.0, dt=2e-3, t_engage=0.5, t_settle=0.3)


def _drill_setup(ctx: ReportContext):
    """The drill experiment's setup (model with geometry, wall, operators), cached in ctx."""
    if "drill_setup" not in ctx.store:
        D = _drill_module()
        ctx.store["drill_setup"] = (
            None if D is None else D.build(ctx.seed, _DRILL["duration"], _DRILL["t_engage"])
        )
    return ctx.store["drill_setup"]


_VM_DATA: dict[int, tuple] = {}


def _vm_data(pm):
    """One ``pin.Data`` per model for :func:`vm_port_jacobians` (``createData`` costs ~1 ms on the
    38-DOF manikin, the kinematics ~10 µs; every field read is recomputed from q at each call)."""
    hit = _VM_DATA.get(id(pm))
    if hit is None or hit[0] is not pm:
        hit = (pm, pm.createData())
        _VM_DATA[id(pm)] = hit
    return hit[1]


def vm_port_jacobians(model, guides, q: np.ndarray, t: float, plant_B: np.ndarray, posture=True):
    """The virtual-mechanism architecture as a plain sum in the augmented coordinates
    ``(v, ṡ_1, …, ṡ_G)``: port Jacobians and the block-diagonal metric ``diag(B_a, B_vm,g)``.

    Every element is a port of a plain sum: the posture spring ``[I, 0]``, each engaged guide's
    virtual link ``[J_lm, −J_ls]`` (manikin frame minus mechanism end) and operator spring
    ``[0, J_os]``; a released guide's operator spring acts on the manikin, ``[J, 0]``.  The
    coupled block system of :mod:`manikin.control.guides` is exactly ``(B_aug + Σ J_pᵀB_pJ_p) [v;
    ṡ] =
    Σ J_pᵀ(K_p e_p + B_p r_p)`` — eq. 6 of the plain sum in these coordinates — so its power
    matrix is ``J B_aug⁻¹ Jᵀ``.  ``guides`` must be bound and hold their state s.
    Returns (Js, B_aug).
    """
    import pinocchio as pin

    pm = model.model
    data = _vm_data(pm)
    pin.framesForwardKinematics(pm, data, q)
    pin.computeJointJacobians(pm, data, q)
    nv = pm.nv
    sizes = [g.ns for g in guides if g.engaged]
    n_aug = nv + sum(sizes)
    Js = []
    if posture:
        Js.append(np.hstack([np.eye(nv), np.zeros((nv, n_aug - nv))]))
    blocks = [plant_B]
    off = nv
    for g in guides:
        ev = g.evaluate(pm, data, t)
        if not ev["engaged"]:
            Js.append(np.hstack([ev["J"], np.zeros((6, n_aug - nv))]))
            continue
        link = np.zeros((6, n_aug))
        link[:, :nv] = ev["J_lm"]
        link[:, off : off + g.ns] = -ev["J_ls"]
        op = np.zeros((6, n_aug))
        op[:, off : off + g.ns] = ev["J_os"]
        Js += [link, op]
        blocks.append(g.B_vm)
        off += g.ns
    B = np.zeros((n_aug, n_aug))
    i = 0
    for b in blocks:
        k = b.shape[0]
        B[i : i + k, i : i + k] = b
        i += k
    return Js, B


def _vm_certificate(ctx: ReportContext) -> Verdict:
    """The drill experiment's guides (engaged, s projected from the manikin) on the seeded
    random configurations."""
    from manikin.analysis.passivity import _draw_configurations, power_certificate, supplied_power
    from manikin.control.architectures import PlainSum, power_matrix

    setup = _drill_setup(ctx)
    if setup is None:
        why = "analyses/drill_guide.py (manikin.control.guides) is not available"
        return Verdict("virtual mechanism", "certificate", NOT_AVAILABLE, PASSIVE, meaning=why)
    try:
        D = _drill_module()
        _, drill, lamp = D.run(setup, False, _DRILL["dt"], _DRILL["dt"], _DRILL["t_engage"])
        guides = [drill, lamp]
        m = setup["model"]
        Bp = 0.1 * np.eye(m.nv)  # the drill experiment's plant: FirstOrderPlant(B_a=0.1)
        # m.random_configuration(seed + k) for k < n (the limit arithmetic done once; bitwise)
        rows = [(q, 0.0) for q in _draw_configurations(m, ctx.seed, ctx.n_configurations, 0.0)]
        plain = PlainSum()  # one instance: its Cholesky of B_aug is reused while B_aug repeats
        systems, Ms = [], []
        for q, t in rows:
            for g in guides:
                g.engage()  # s projected from the manikin frame at this configuration
            Js, B = vm_port_jacobians(m, guides, q, t, Bp)
            systems.append((Js, B))
            Ms.append(power_matrix(plain, Js, B))
        # λ_min of every sym M at once: the eigh (syevd) that power_certificate calls, stacked
        if len({M.shape for M in Ms}) == 1:
            S = np.array(Ms)
            eigs = np.linalg.eigh(0.5 * (S + S.transpose(0, 2, 1)))[0][:, 0].copy()
        else:  # guides released at some configurations: matrices of different sizes
            eigs = np.array([np.linalg.eigh(0.5 * (M + M.T))[0][0] for M in Ms])
        ctx.store["vm_eigs"] = eigs
        kw = int(np.argmin(eigs))
        Js, B = systems[kw]
        c = power_certificate(Ms[kw], [J.shape[0] for J in Js])
        p, _, _ = supplied_power(PlainSum(), Js, c.eigvec, B)
        n_neg = int(np.sum(eigs < -1e-10 * max(c.scale, 1.0)))
        return Verdict(
            "virtual mechanism",
            "certificate",
            _passive(n_neg == 0),
            PASSIVE,
            beta2=0.0,
            min_eig=float(eigs.min()),
            meaning=f"drill axis guide + lamp pointing guide engaged at each of the {eigs.size} "
            "configurations: the augmented power matrix J B_aug⁻¹ Jᵀ is PSD (λ_min "
            f"{eigs.min():.3g}; worst eigenvector through the augmented plant: {p:.3g} W)",
            details={
                "guides": ["drill (AxisGuide)", "lamp (PointingGuide)"],
                "ports": "posture, drill link, drill operator, lamp link, lamp operator",
                "plant": "B_a = 0.1·I (the drill experiment's), B_vm of each guide",
                "n_configurations": int(eigs.size),
                "n_negative": n_neg,
                "verified_power": p,
            },
        )
    except Exception as exc:  # noqa: BLE001 - another helper's module
        return Verdict(
            "virtual mechanism",
            "certificate",
            NOT_AVAILABLE,
            PASSIVE,
            meaning=f"guide certificate failed: {type(exc).__name__}: {exc}",
        )


# ================================================================================================
# scenario 2: eq. 4
# ================================================================================================
def scenario_eq4(ctx: ReportContext) -> Section:
    from manikin.analysis.passivity import (
        eq4_counterexample,
        frame_jacobian_fn,
        hold_eq4_inputs,
        supplied_power,
    )
    from manikin.control.architectures import PlainSum, Prioritized

    sec = Section("eq4", "2. Eq. 4: the constructive counterexample")
    m, B = ctx.model, ctx.B_a
    q = m.random_configuration(ctx.seed + 3, margin=0.1)
    jac1 = frame_jacobian_fn(m, "right_palm")
    jac2 = frame_jacobian_fn(m, "right_tool", slice(0, 3))
    prio = Prioritized(damping=0.0)
    ce = eq4_counterexample(jac1(q), B, J2=jac2(q), arch=prio)
    p_plain, _, _ = supplied_power(PlainSum(), [ce.J1, ce.J2], [ce.W1, ce.W2], B)
    T, dt, ps = (1.0, 0.02, 0.5) if ctx.quick else (2.0, 0.01, 0.5)
    runs = {}
    for name, arch, refresh in (
        ("prioritized (eq. 4 re-solved each step)", prio, True),
        ("prioritized (first wrenches held constant)", prio, False),
        ("plain sum (same inputs)", PlainSum(), True),
    ):
        obs, _ = hold_eq4_inputs(arch, m, q, jac1, jac2, B, T, dt, power_scale=ps, refresh=refresh)
        runs[name] = obs
    o_p = runs["prioritized (eq. 4 re-solved each step)"]
    o_s = runs["plain sum (same inputs)"]
    common = {
        "port_1": "right_palm (6D)",
        "port_2": "right_tool (position; same rigid body, so row(J2) ⊂ row(J1))",
        "configuration_seed": ctx.seed + 3,
        "J2_synthetic": bool(ce.J2_synthetic),
        "conditions": ce.conditions,
        "power_formula_W": ce.power_formula,
        "hold_T_s": T,
        "hold_dt_s": dt,
        "hold_power_scale_W": ps,
    }
    sec.verdicts.append(
        Verdict(
            "prioritized",
            "eq4",
            _passive(o_p.passive and ce.power >= 0),
            NOT_PASSIVE,
            min_observer=o_p.min_total,
            beta2=o_p.beta2,
            meaning=f"eq. 4 inputs supply {ce.power:.4g} W (−¼ gᵀB⁻¹g = "
            f"{ce.power_formula:.4g} W); held for {T:g} s the observer reaches "
            f"{o_p.min_total:.4g} J < −β² = 0",
            details={
                **common,
                "power_W": ce.power,
                "observer_constant_wrenches_min_J": runs[
                    "prioritized (first wrenches held constant)"
                ].min_total,
            },
        )
    )
    sec.verdicts.append(
        Verdict(
            "plain sum",
            "eq4",
            _passive(o_s.passive and p_plain >= -1e-12),
            PASSIVE,
            min_observer=o_s.min_total,
            beta2=o_s.beta2,
            meaning=f"the same wrenches through the plain sum supply {p_plain:.4g} W ≥ 0",
            details={**common, "power_W": p_plain},
        )
    )
    tank_run = _tank_eq4_row(sec, m, q, jac1, jac2, B, T, dt, ps, common)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, obs in runs.items():
        ax.plot(obs.t, obs.total, label=name)
    ax.plot(tank_run.t, tank_run.E, label="prioritized + energy tank (eq. 4 re-solved)")
    ax.axhline(0.0, color="k", lw=1, ls="--", label="−β² = 0")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("observer E(t) [J]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Passivity observer E(t) = ∫ Σ W_iᵀV_i dt with the eq. 4 inputs held on the "
            "moving manikin (Euler on the configuration group).",
            _png(fig),
        )
    )
    sec.tables.append(
        Table(
            "Eq. 4 at the configuration (seed + 3): the three conditions and the power.",
            ["quantity", "value"],
            [
                ["‖g‖ = ‖J₂ᵀW₂‖ (must be > 0)", _fmt(ce.conditions["norm_g"])],
                ["‖J₁ᵀW₁ + ½ g‖ (must be 0)", _fmt(ce.conditions["balance_residual"])],
                ["‖J₂ B⁻¹ Π₁ᵀ J₂ᵀ‖ (must be 0)", _fmt(ce.conditions["J2_B_Pi1T_J2T"])],
                ["power through Prioritized.torque (W)", _fmt(ce.power, 8)],
                ["−¼ gᵀ B⁻¹ g (W)", _fmt(ce.power_formula, 8)],
                ["power through PlainSum.torque, same wrenches (W)", _fmt(p_plain, 8)],
                [f"observer at T = {T:g} s, eq. 4 re-solved (J)", _fmt(o_p.total[-1], 8)],
            ],
        )
    )
    sec.paragraphs += [
        "Port 1 is the right palm (6D), port 2 the position of the right tool point, which sits "
        "on the same rigid body, so J₂ = [I, −[r]×] J₁ and row(J₂) ⊂ row(J₁): the third line of "
        "eq. 4 holds for a real frame, not a synthetic task. With J₁ᵀW₁ = −½ J₂ᵀW₂ the "
        "prioritised law supplies −¼ gᵀB⁻¹g < 0 at every instant.",
        "Held inputs: the adversary re-solves eq. 4 at every step for the current Jacobians "
        f"with ¼ gᵀB⁻¹g = {ps:g} W, so E(T) = −{ps:g}·T exactly (rectangle rule, exact for the "
        "Euler loop); the architecture is memoryless, β² = 0, and E sinks below any −β² for "
        "T > β²/0.5 s. Holding the first wrenches constant instead also drives E negative.",
    ]
    ctx.store["eq4"] = {"q": q, "J1": ce.J1, "J2": ce.J2}
    return sec


#: the energy tank of the report's "prioritised + energy tank" rows (J)
_REPORT_TANK = dict(T_init=0.2, T_min=0.02, T_max=0.5, fill_fraction=0.5)


def _tank_eq4_row(sec: Section, m, q, jac1, jac2, B, T: float, dt: float, ps: float, common):
    """The "prioritized + energy tank" row of the eq. 4 scenario (manikin.control.tanks): the same
    adversary against the tanked law; passive iff the observer stays ≥ −β² = −T(0)."""
    from manikin.analysis.tanks import hold_eq4_inputs_tank
    from manikin.control.tanks import TankedPrioritized

    arch = TankedPrioritized(damping=0.0, **_REPORT_TANK)
    run = hold_eq4_inputs_tank(arch, m, q, jac1, jac2, B, T, dt, power_scale=ps)
    beta2 = _REPORT_TANK["T_init"]
    _res, rel = run.balance_residual()
    tol = 1e-9 * (beta2 + float(np.sum(np.abs(run.P[:-1])) * dt))
    passive = bool(run.E.min() >= -beta2 - tol and run.T.min() >= 0.0)
    kept = float(np.mean(run.gamma[:-1] == 0.0))
    sec.verdicts.append(
        Verdict(
            "prioritized + energy tank",
            "eq4",
            _passive(passive),
            PASSIVE,
            min_observer=float(run.E.min()),
            beta2=beta2,
            meaning=f"the same re-solved eq. 4 inputs draw the tank (T(0) = {beta2:g} J) instead "
            f"of the environment: observer ≥ {run.E.min():.4g} J ≥ −T(0); strict priority kept "
            f"{100 * kept:.0f} % of the steps, then γ → {run.gamma[-1]:.2f} (Γ = (γ − ½) g: the "
            "inputs stop moving the plant)",
            details={
                **common,
                "tank": dict(_REPORT_TANK),
                "strict_priority_kept_fraction": kept,
                "final_gate": float(run.gamma[-1]),
                "min_tank_J": float(run.T.min()),
                "final_tank_J": float(run.T[-1]),
                "balance_relative_residual": rel,
            },
        )
    )
    sec.paragraphs.append(
        "Energy tank (manikin.control.tanks, docs/passivity.md §9): the projection's injected "
        "power is drawn from a tank filled by half the plant's dissipation; near T_min the law is "
        "blended toward the plain sum. Against the same adversary the observer stays above "
        "−T(0): the augmented storage is never below −β²."
    )
    return run


# ================================================================================================
# scenario 3: periodic targets on two ports
# ================================================================================================
def scenario_dynamic(ctx: ReportContext) -> Section:
    from manikin.analysis.passivity import periodic_position_ports
    from manikin.control.architectures import PlainSum, Prioritized

    sec = Section("dynamic", "3. Dynamic counterexample: periodic targets on two ports")
    m, B = ctx.model, ctx.B_a
    frames = ["right_palm", "right_tool"]
    q0 = m.neutral()
    ncyc = 3 if ctx.quick else 4
    kw = dict(radius=0.1, period=2.0, K=20.0, B_c=0.0, ncycles=ncyc, dt=4e-3)
    runs = {}
    for name, arch, expected in (
        ("plain sum", PlainSum(), PASSIVE),
        ("prioritized", Prioritized(damping=0.0), NOT_PASSIVE),
    ):
        cr = periodic_position_ports(arch, m, q0, frames, B, **kw)
        runs[name] = cr
        obs = cr.run.observer
        passive = bool(obs.passive and np.all(cr.per_cycle >= 0))
        sec.verdicts.append(
            Verdict(
                name,
                "dynamic",
                _passive(passive),
                expected,
                min_observer=obs.min_total,
                beta2=obs.beta2,
                energy_per_cycle=cr.mean_per_cycle,
                meaning=(
                    f"energy per cycle {', '.join(f'{e:+.3f}' for e in cr.per_cycle)} J: "
                    + (
                        "the observer grows cycle after cycle (dissipation)"
                        if passive
                        else "negative on a periodic orbit — every state storage returns to its "
                        "value after a period, so the ports deliver net energy: not passive"
                    )
                ),
                details={
                    "ports": "right_palm (position) > right_tool (position)",
                    "targets": "circles r = 0.1 m in the y–z plane through the initial "
                    "positions, period 2 s, phases 0 and 5π/4",
                    "K_N_per_m": 20.0,
                    "B_c": 0.0,
                    "dt_s": 4e-3,
                    "ncycles": ncyc,
                    "energy_per_cycle_J": cr.per_cycle.tolist(),
                },
            )
        )
    tank_cr = _tank_dynamic_row(sec, m, q0, frames, B, kw, runs)
    vm, vm_run = _vm_dynamic(ctx)
    sec.verdicts.append(vm)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, cr in runs.items():
        ax.plot(cr.run.t, cr.run.observer.total, label=name)
    ax.plot(tank_cr.run.t, tank_cr.run.observer.total, label="prioritized + energy tank")
    if vm_run is not None:
        ax.plot(
            vm_run.t,
            vm_run.E_supplied + vm_run.E_switch,
            label="virtual mechanism (plane guides on both palms)",
        )
    for k in range(1, ncyc):
        ax.axvline(k * 2.0, color="0.8", lw=0.8)
    ax.axhline(0.0, color="k", lw=1, ls="--")
    ax.set_xlabel("t [s]  (grey: cycle boundaries)")
    ax.set_ylabel("observer E(t) [J]")
    ax.legend()
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Observer along the periodic run. The prioritised law drifts down cycle after "
            "cycle; the plain sum and the virtual mechanism stay bounded below (they rise by "
            "their dissipation).",
            _png(fig),
        )
    )
    sec.figures.append(_tank_figure(tank_cr))
    sec.paragraphs += [
        "Damped springs (K = 20 N/m, no port damping) pull the right palm and the right tool "
        "point towards targets running on 0.1 m circles (period 2 s, phase offset 5π/4), "
        "starting from the neutral posture; first-order plant, explicit Euler, dt = 4 ms. "
        "After the first (transient) cycle the run is on a periodic orbit, where any storage "
        "function of the state returns to its value: a negative energy per cycle proves "
        "non-passivity. The virtual-mechanism row routes the same kind of targets (on the two "
        "palms, so that the mechanisms sit on different bodies) through a plane guide each: "
        "the operator springs pull the mechanisms, which pull the palms through 6D "
        "spring-dampers (manikin.control.guides)."
    ]
    return sec


def _task1_rms(cr, period: float) -> float:
    """RMS of the task-1 (first port) position error after the first cycle (m)."""
    tr = cr.run.trajectory
    e = tr.e[tr.port_names[0]]
    keep = tr.t >= period
    return float(np.sqrt(np.mean(np.sum(e[keep] ** 2, axis=1))))


def _tank_dynamic_row(sec: Section, m, q0, frames, B, kw: dict, runs: dict):
    """The "prioritized + energy tank" row of the periodic scenario (manikin.control.tanks): passive
    iff the port observer stays ≥ −β² = −T(0) (B_c = 0: the tank fills from the plant's
    dissipation only, so the port-side bound holds); with the fraction of steps the strict
    priority was kept and the task-1 tracking error beside the prioritised and plain runs."""
    from manikin.analysis.passivity import periodic_position_ports
    from manikin.analysis.tanks import tank_balance
    from manikin.control.tanks import TankedPrioritized

    arch = TankedPrioritized(damping=0.0, **_REPORT_TANK)
    cr = periodic_position_ports(arch, m, q0, frames, B, **kw)
    tb = tank_balance(cr.run.trajectory)
    obs = cr.run.observer
    beta2 = _REPORT_TANK["T_init"]
    tol = float(obs.tol)
    passive = bool(obs.min_total >= -beta2 - tol and tb.min_T >= 0.0)
    period = float(kw["period"])
    rms = {name: _task1_rms(c, period) for name, c in runs.items()}
    rms_tank = _task1_rms(cr, period)
    sec.verdicts.append(
        Verdict(
            "prioritized + energy tank",
            "dynamic",
            _passive(passive),
            PASSIVE,
            min_observer=obs.min_total,
            beta2=beta2,
            energy_per_cycle=cr.mean_per_cycle,
            meaning=f"observer ≥ {obs.min_total:.4g} J ≥ −T(0) = −{beta2:g} J (the augmented "
            f"storage ½eᵀKe + T never below −β²); strict priority kept {100 * tb.kept_fraction:.0f}"
            f" % of the steps; task-1 RMS error {1e3 * rms_tank:.1f} mm (prioritised "
            f"{1e3 * rms.get('prioritized', float('nan')):.1f} mm, plain sum "
            f"{1e3 * rms.get('plain sum', float('nan')):.1f} mm)",
            details={
                "tank": dict(_REPORT_TANK),
                "strict_priority_kept_fraction": tb.kept_fraction,
                "min_tank_J": tb.min_T,
                "task1_rms_error_m": {**rms, "prioritized + energy tank": rms_tank},
                "energy_per_cycle_J": cr.per_cycle.tolist(),
                "port_balance_relative_residual": tb.port_relative_residual,
                "targets_balance_relative_residual": tb.relative_residual,
                "min_augmented_margin_J": tb.min_margin,
            },
        )
    )
    return cr


def _tank_figure(cr) -> Figure:
    """Tank level, gate and drawn power along the tanked periodic run."""
    ch = cr.run.trajectory.channels
    t = cr.run.t
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(8, 4.6), sharex=True)
    axs[0].plot(t, ch["tank_T"])
    axs[0].axhline(_REPORT_TANK["T_min"], color="0.5", lw=0.8, ls="--")
    axs[0].set_ylabel("tank T [J]")
    axs[1].plot(t, ch["tank_gamma"])
    axs[1].set_ylabel("gate γ")
    axs[2].plot(t, ch["P_tank_drawn"], label="drawn (−P_arch)")
    axs[2].plot(t, ch["P_tank_fill"], label="fill")
    axs[2].set_ylabel("power [W]")
    axs[2].set_xlabel("t [s]")
    axs[2].legend(fontsize=8)
    fig.tight_layout()
    return Figure(
        "Energy tank along the periodic run (prioritised + tank): level T (dashed: T_min), "
        "gate γ (0: strict priority, 1: plain sum), the power the projection draws and the "
        "fill from the plant's dissipation.",
        _png(fig),
    )


def _vm_dynamic(ctx: ReportContext):
    """The same two circle targets routed through virtual mechanisms: a plane guide on each palm
    (right_palm phase 0, left_palm phase 5π/4), operator springs on the mechanisms, plant B_a.
    Returns (verdict, run or None)."""
    from manikin.analysis.passivity import circle_target, energy_per_cycle, power_certificate
    from manikin.control.architectures import PlainSum, power_matrix

    gmod = _optional("manikin.control.guides")
    pmod = _optional("manikin.control.plant")
    if gmod is None or pmod is None or not hasattr(gmod, "PlaneGuide"):
        why = "manikin.control.guides is not available"
        return Verdict("virtual mechanism", "dynamic", NOT_AVAILABLE, PASSIVE, meaning=why), None
    import pinocchio as pin

    m = ctx.model
    pm = m.model
    q0 = m.neutral()
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, q0)
    period, ncyc = 2.0, (3 if ctx.quick else 4)
    guides = []
    for f, ph in (("right_palm", 0.0), ("left_palm", 5 * np.pi / 4)):
        X0 = data.oMf[pm.getFrameId(f)]
        R0, p0 = X0.rotation.copy(), X0.translation.copy()
        circ = circle_target(p0, 0.1, period, ph, plane=(1, 2))

        def target(t, circ=circ, R0=R0):
            return pin.SE3(R0, circ(t)[0])

        guides.append(
            gmod.PlaneGuide(
                p0,
                (1.0, 0.0, 0.0),
                frame=f,
                orientation=R0,
                operator=target,
                K_o=(20.0, 20.0, 20.0, 2.0, 2.0, 2.0),  # the plain/prioritised runs' K = 20 N/m
                B_o=0.0,
                name=f"plane:{f}",
            )
        )
    try:
        run = gmod.simulate_guided(
            m,
            [],
            guides,
            dt=4e-3,
            duration=ncyc * period,
            plant=pmod.FirstOrderPlant(B_a=ctx.B_a),
            q0=q0,
        )
    except Exception as exc:  # noqa: BLE001 - another helper's module
        why = f"guided periodic run failed: {type(exc).__name__}: {exc}"
        return Verdict("virtual mechanism", "dynamic", NOT_AVAILABLE, PASSIVE, meaning=why), None
    E = run.E_supplied + run.E_switch
    beta2 = float(run.stored[0])
    e = energy_per_cycle(run.t, E, period, skip=1)
    eb = run.energy_balance()
    eigs = []
    for k in range(0, len(run.t), max(1, len(run.t) // 50)):
        for g in guides:
            g.s = run.s[g.name][k].copy()
        Js, B = vm_port_jacobians(m, guides, run.q[k], float(run.t[k]), ctx.B_a, posture=False)
        eigs.append(
            power_certificate(power_matrix(PlainSum(), Js, B), [J.shape[0] for J in Js]).min_eig
        )
    eigs = np.array(eigs)
    # structure check against manikin.control.guides itself: the recorded manikin velocity must be
    # the
    # plain sum's eq. 6 in (v, ṡ) (implicit springs: dampers B + hK, operator twist at t + h/2)
    struct = _vm_structure_error(m, guides, run, ctx.B_a, 4e-3)
    ok = bool(np.all(e >= 0) and E.min() >= -beta2 - 2 * abs(eb.residual) - 1e-9)
    ok = ok and bool(eigs.min() >= -1e-10 * max(1.0, float(np.abs(eigs).max())))
    ok = ok and struct < 1e-8
    v = Verdict(
        "virtual mechanism",
        "dynamic",
        _passive(ok),
        PASSIVE,
        min_observer=float(E.min()),
        beta2=beta2,
        min_eig=float(eigs.min()),
        energy_per_cycle=float(e.mean()),
        meaning=(
            f"the same circle targets through a plane guide on each palm: energy per cycle "
            f"{', '.join(f'{x:+.3f}' for x in e)} J, observer ≥ −β²; power matrix PSD along "
            f"the run (λ_min {eigs.min():.2g}); energy balance residual "
            f"{eb.relative_residual:.2g} relative; the run's velocities are the plain sum's "
            f"eq. 6 in (v, ṡ) to {struct:.1g} relative"
        ),
        details={
            "guides": "PlaneGuide (normal x) on right_palm and on left_palm, operator springs "
            "K_o = 20 N/m, 2 N·m/rad, B_o = 0; default virtual links",
            "targets": "circles r = 0.1 m in the y–z plane, period 2 s, phases 0 and 5π/4",
            "plant": "B_a = I",
            "dt_s": 4e-3,
            "ncycles": ncyc,
            "energy_per_cycle_J": e.tolist(),
            "energy_balance": eb.as_dict(),
            "structure_check_max_rel_error": struct,
        },
    )
    return v, run


def _vm_structure_error(
    model,
    guides,
    run,
    B_a: np.ndarray,
    h: float,
    n: int = 10,
    posture: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    rows: np.ndarray | None = None,
) -> float:
    """max over ``n`` rows of ``‖v_run − v_aug‖ / ‖v_run‖``, v_aug the manikin part of
    :func:`manikin.control.architectures.closed_loop_velocity` (PlainSum) in the augmented
    coordinates
    (v, ṡ) with every element as a port: each engaged guide's link ``[J_lm, −J_ls]`` (force
    K_l e_l, damper B_l + hK_l of the linearly implicit spring, rate 0) and operator spring
    ``[0, J_os]`` (K_o e_o, B_o + hK_o, rate r_o at t + h/2, as
    :class:`manikin.control.guides.GuidedStep`), its internal potential as a spring ``[0, I]``
    (force
    −∂U/∂s, damper h·H_U); a released guide's operator spring on the manikin ``[J, 0]``; the
    posture spring ``[I, 0]`` (``posture = (q_d, K, B_c)`` per joint, explicit).  Rows without
    active constraints only (the caller picks them).  This checks the claim that the virtual
    mechanism *is* a plain sum in (v, ṡ) against the guided step's own numbers."""
    import pinocchio as pin

    from manikin.control.architectures import PlainSum, closed_loop_velocity

    pm = model.model
    data = pm.createData()
    nv = pm.nv
    worst = 0.0
    if rows is None:
        rows = np.linspace(1, len(run.t) - 2, n).astype(int)
    for k in rows:
        q, t = run.q[k], float(run.t[k])
        pin.framesForwardKinematics(pm, data, q)
        pin.computeJointJacobians(pm, data, q)
        for g in guides:
            g.engaged = bool(run.engaged[g.name][k])
            if g.engaged:
                g.s = run.s[g.name][k].copy()
        n_aug = nv + sum(g.ns for g in guides if g.engaged)
        items: list[tuple] = []  # (J, force, damper, rate) per port
        blocks = [B_a]
        port = _Appender(items)
        if posture is not None:
            qd, Kp, Bp = posture
            port(
                np.hstack([np.eye(nv), np.zeros((nv, n_aug - nv))]),
                Kp * pin.difference(pm, q, qd),
                np.diag(Bp),
                np.zeros(nv),
            )
        off = nv
        for g in guides:
            ev = g.evaluate(pm, data, t, t + 0.5 * h)
            if not ev["engaged"]:
                Jm = np.hstack([ev["J"], np.zeros((6, n_aug - nv))])
                port(Jm, g.K_release @ ev["e"], g.B_release + h * g.K_release, ev["r"])
                continue
            link = np.zeros((6, n_aug))
            link[:, :nv] = ev["J_lm"]
            link[:, off : off + g.ns] = -ev["J_ls"]
            op = np.zeros((6, n_aug))
            op[:, off : off + g.ns] = ev["J_os"]
            port(link, g.K_l @ ev["e_l"], g.B_l + h * g.K_l, np.zeros(6))
            port(op, g.K_o @ ev["e_o"], g.B_o + h * g.K_o, ev["r_o"])
            if np.any(ev["grad_U"]) or np.any(ev["hess_U"]):
                Ju = np.zeros((g.ns, n_aug))
                Ju[:, off : off + g.ns] = np.eye(g.ns)
                port(Ju, -ev["grad_U"], h * ev["hess_U"], np.zeros(g.ns))
            blocks.append(g.B_vm)
            off += g.ns
        B = np.zeros((n_aug, n_aug))
        i = 0
        for b in blocks:
            B[i : i + b.shape[0], i : i + b.shape[0]] = b
            i += b.shape[0]
        Js, f, Bc, r = (list(c) for c in zip(*items, strict=True))
        x, _ = closed_loop_velocity(PlainSum(), Js, B, f, Bc, r)
        vr = run.v[k]
        worst = max(worst, float(np.linalg.norm(x[:nv] - vr) / max(np.linalg.norm(vr), 1e-300)))
    return worst


class _Appender:
    """``port(J, force, damper, rate)`` appends one port's tuple to a list."""

    def __init__(self, items: list):
        self.items = items

    def __call__(self, J, force, damper, rate) -> None:
        self.items.append((J, force, damper, rate))


# ================================================================================================
# scenario 4: internal potential, eqs. 7–8, and the remedies
# ================================================================================================
_IP = dict(h=40.0, alpha=1.0, K=20.0, radius=0.1, period=8.0, phase=-np.pi / 2, dt=0.01)


def _ip_start(m) -> np.ndarray:
    """Start of the internal-potential runs: neutral with the head turned and the knees bent
    (so that the joint-centring part of U acts on joints no port moves)."""
    pm = m.model
    q = m.neutral().copy()
    for j, val in (
        ("head_alpha", 0.3),
        ("left_knee_flexion", 0.4),
        ("right_knee_flexion", 0.4),
        ("left_hip_flexion", 0.2),
    ):
        if pm.existJointName(j):
            jid = pm.getJointId(j)
            iq = pm.joints[jid].idx_q
            lo, hi = pm.lowerPositionLimit[iq], pm.upperPositionLimit[iq]
            q[iq] = float(np.clip(val, lo + 1e-3, hi - 1e-3))
    return q


def _ip_run(ctx, arch, U, *, ncycles, alone=False, q0=None, dt=None):
    from manikin.analysis.passivity import (
        PortSpring,
        circle_target,
        frame_jacobian_fn,
        frame_position_fn,
        simulate_ports,
    )

    m = ctx.model
    p = _IP
    q0 = _ip_start(m) if q0 is None else q0
    springs = []
    frames = [("right_palm", 0.0), ("left_palm", p["phase"])]
    for f, ph in frames[:1] if alone else frames:
        pos = frame_position_fn(m, f)
        springs.append(
            PortSpring(
                pos,
                frame_jacobian_fn(m, f, slice(0, 3)),
                circle_target(pos(q0), p["radius"], p["period"], ph, plane=(0, 2)),
                p["K"] * np.eye(3),
                np.zeros((3, 3)),
            )
        )
    T = ncycles * p["period"]
    step = p["dt"] if dt is None else dt
    return simulate_ports(arch, m, q0, springs, ctx.B_a, T, step, grad_U=U.gradient, U=U.value)


def _balance(run, alpha: float, kappa: float) -> np.ndarray:
    """Observer minus the storage κ α (U − U₀): non-decreasing for a passive architecture."""
    return run.observer.total - kappa * alpha * (run.internal_energy - run.internal_energy[0])


def _ip_potential(m, q_ref: np.ndarray) -> _Sum:
    """The internal potential of scenario 4: the bimanual symmetry spring (h = ``_IP["h"]``) plus
    joint centring, both about ``q_ref``."""
    from manikin.control.potentials import JointCentring

    return _Sum([BimanualSymmetryPotential(m, _IP["h"], q_ref), JointCentring(m, center=q_ref)])


def scenario_internal_potential(ctx: ReportContext) -> Section:
    from manikin.analysis.passivity import energy_per_cycle, frame_jacobian_fn
    from manikin.control.architectures import (
        ExtendedProjection,
        OperatingPoint,
        PlainSum,
        ProjectedPotential,
        largest_passive_alpha,
        worst_case_dissipation,
    )
    from manikin.control.potentials import SelfProjectivePotential

    sec = Section("internal_potential", "4. Internal potential (eqs. 7–8) and the three remedies")
    m, B = ctx.model, ctx.B_a
    p = _IP
    alpha = p["alpha"]
    q_ref = m.neutral()
    U = _ip_potential(m, q_ref)
    ctx.store["ip"] = {"q_ref": q_ref}  # plain data: the linearised scenario rebuilds U from it
    n_main = 2 if ctx.quick else 3
    n_rem = 2
    period = p["period"]
    jr = frame_jacobian_fn(m, "right_palm", slice(0, 3))
    jl = frame_jacobian_fn(m, "left_palm", slice(0, 3))

    def per_cycle(run, a, kappa):
        return energy_per_cycle(run.t, _balance(run, a, kappa), period, skip=1)

    def worst_D(arch, run, kappa, pot, every=25):
        """min over sampled run configurations of the worst-case dissipation over all wrenches,
        normalised by α² gᵀB⁻¹g (−inf: unbounded below)."""
        worst = np.inf
        for q in run.q[::every]:
            g = pot.gradient(q)
            s = arch.alpha**2 * float(g @ np.linalg.solve(B, g))
            if s <= 1e-14:
                continue
            d, _ = worst_case_dissipation(arch, [jr(q), jl(q)], B, g, kappa)
            worst = min(worst, d / s)
        return worst

    # eq. 7 projected into port 1's null space: port 1 alone, then with port 2
    proj = ProjectedPotential(alpha=alpha, projected_ports=(0,), damping=0.0)
    r_alone = _ip_run(ctx, proj, U, ncycles=1, alone=True)
    r_proj = _ip_run(ctx, proj, U, ncycles=n_main)
    e_proj = per_cycle(r_proj, alpha, 1.0)
    e_port1 = energy_per_cycle(r_proj.t, r_proj.observer.energy[:, 0], period, skip=1)
    p1_min = float(r_alone.observer.power[:, 0].min())
    D_proj = worst_D(proj, r_proj, 1.0, U)
    bal_proj = _balance(r_proj, alpha, 1.0)
    common = {
        "potential": f"bimanual symmetry h = {p['h']:g} N/m + joint centring about neutral",
        "alpha": alpha,
        "ports": "port 1 right_palm (position, projected task), port 2 left_palm (position)",
        "targets": f"circles r = {p['radius']} m in the x–z plane, period {period:g} s, "
        f"phases 0 and {p['phase']:+.4f} rad, K = {p['K']:g} N/m, B_c = 0",
        "dt_s": p["dt"],
    }
    sec.verdicts.append(
        Verdict(
            "projected potential (eq. 7)",
            "internal_potential",
            _passive(bool(np.all(e_proj >= 0))),
            NOT_PASSIVE,
            min_observer=float(r_proj.observer.total.min()),
            beta2=alpha * float(r_proj.internal_energy[0]),
            energy_per_cycle=float(e_proj.mean()),
            meaning=(
                f"port 1 alone: power ≥ {p1_min:.3g} W at every sample (eq. 8 holds); with a "
                f"second port the whole system delivers {-e_proj.mean():.3g} J per cycle on a "
                "periodic orbit (observer minus αΔU): U is no longer a storage function; the "
                f"observer reaches {r_proj.observer.total.min():.3g} J vs −β² = −αU(0) = "
                f"{-alpha * float(r_proj.internal_energy[0]):.3g} J"
            ),
            details={
                **common,
                "port1_alone_min_power_W": p1_min,
                "port1_energy_per_cycle_J": e_port1.tolist(),
                "system_energy_per_cycle_J": e_proj.tolist(),
                "worst_case_dissipation_over_all_wrenches": D_proj,
                "ncycles": n_main,
            },
        )
    )
    # remedy 1: the largest passive alpha
    pts = [OperatingPoint([jr(q), jl(q)], B, U.gradient(q)) for q in r_proj.q[::100]]
    rec = [
        OperatingPoint([jr(q), jl(q)], B, U.gradient(q), Ws=[w1, w2])
        for q, w1, w2 in zip(r_proj.q[::50], r_proj.W[0][::50], r_proj.W[1][::50], strict=True)
    ]

    def factory(a):
        return ProjectedPotential(alpha=a, projected_ports=(0,), damping=0.0)

    a_all = largest_passive_alpha(factory, pts, alpha_max=alpha, grid=4, tol=1e-2)
    a_rec = largest_passive_alpha(factory, rec, alpha_max=alpha, grid=8, tol=1e-2)
    scan = []
    alphas = [] if ctx.quick else [0.2 * alpha]
    for a in alphas:
        ra = _ip_run(ctx, factory(a), U, ncycles=n_rem)
        scan.append((a, float(per_cycle(ra, a, 1.0).mean())))
    scan.append((alpha, float(e_proj.mean())))
    sec.verdicts.append(
        Verdict(
            "remedy 1: reduced α",
            "internal_potential",
            _passive(a_all > 0),
            None,
            energy_per_cycle=scan[0][1],
            meaning=(
                f"against all wrenches no α > 0 is certified (largest passive α = {a_all:.3g}: "
                "the worst-case dissipation scales as α², its sign does not depend on α); on "
                f"the wrenches recorded along the run, α ≤ {a_rec:.3g}; per-cycle energy "
                + ", ".join(f"{e:+.3f} J at α = {a:g}" for a, e in scan)
            ),
            details={
                **common,
                "largest_alpha_all_wrenches": a_all,
                "largest_alpha_recorded_wrenches": a_rec,
                "energy_per_cycle_vs_alpha": [[a, e] for a, e in scan],
            },
        )
    )
    # remedy 2: self-projective potential (U restricted to joints no port moves)
    Usp = SelfProjectivePotential(U, m, ["right_palm", "left_palm"])
    r_sp = _ip_run(ctx, proj, Usp, ncycles=n_rem)
    e_sp = per_cycle(r_sp, alpha, 1.0)
    bal_sp = _balance(r_sp, alpha, 1.0)
    res_sp = max(Usp.residual([jr(q), jl(q)], B, q) for q in r_sp.q[:: max(1, len(r_sp.q) // 20)])
    D_sp = worst_D(proj, r_sp, 1.0, Usp)
    ok_sp = bool(np.all(np.diff(bal_sp) >= -1e-9) and res_sp < 1e-8)
    sec.verdicts.append(
        Verdict(
            "remedy 2: self-projective potential",
            "internal_potential",
            _passive(ok_sp),
            PASSIVE,
            min_observer=float(r_sp.observer.total.min()),
            beta2=alpha * float(r_sp.internal_energy[0]),
            energy_per_cycle=float(e_sp.mean()),
            meaning=(
                f"U kept on the {Usp.free.size} tangent coordinates that move no port (legs, "
                f"head): max ‖J_i B⁻¹∂U/∂q‖ = {res_sp:.2g}, observer − αΔU non-decreasing — "
                "passive with storage αU (the bimanual part of U is lost)"
            ),
            details={
                **common,
                "potential": "SelfProjectivePotential of the same U for right_palm, left_palm",
                "self_projection_residual": res_sp,
                "worst_case_dissipation_over_all_wrenches": D_sp,
                "energy_per_cycle_J": e_sp.tolist(),
            },
        )
    )
    # remedy 3: extended projection (null space of every port)
    ext = ExtendedProjection(alpha=alpha, damping=0.0)
    r_ext = _ip_run(ctx, ext, U, ncycles=n_rem)
    e_ext = per_cycle(r_ext, alpha, 0.0)
    bal_ext = _balance(r_ext, alpha, 0.0)
    D_ext = worst_D(ext, r_ext, 0.0, U)
    sec.verdicts.append(
        Verdict(
            "extended projection",
            "internal_potential",
            _passive(bool(np.all(np.diff(bal_ext) >= -1e-9)) and D_ext >= -1e-9),
            PASSIVE,
            min_observer=float(r_ext.observer.total.min()),
            beta2=0.0,
            energy_per_cycle=float(e_ext.mean()),
            meaning=(
                "the potential is projected into the null space of both ports: its motion is "
                "invisible at the ports, the port power is wᵀJB⁻¹Jᵀw ≥ 0 and the observer never "
                "decreases (zero storage)"
            ),
            details={
                **common,
                "worst_case_dissipation_over_all_wrenches": D_ext,
                "energy_per_cycle_J": e_ext.tolist(),
            },
        )
    )
    # reference: the unprojected potential (plain sum): instantaneous, D = vᵀB_a v for every
    # wrench, and a run (half the step: unprojected, U is stiffer for explicit Euler)
    plain = PlainSum(alpha=alpha)
    D_pl = worst_D(plain, r_proj, 1.0, U)
    r_pl = _ip_run(ctx, plain, U, ncycles=n_rem, dt=0.5 * p["dt"])
    e_pl = per_cycle(r_pl, alpha, 1.0)
    bal_pl = _balance(r_pl, alpha, 1.0)
    ok_pl = bool(D_pl >= -1e-9 and np.all(np.diff(bal_pl) >= -1e-9) and np.all(e_pl >= 0))
    sec.verdicts.append(
        Verdict(
            "plain sum",
            "internal_potential",
            _passive(ok_pl),
            PASSIVE,
            min_observer=float(r_pl.observer.total.min()),
            beta2=alpha * float(r_pl.internal_energy[0]),
            energy_per_cycle=float(e_pl.mean()),
            meaning="the unprojected potential is a storage: Σ W·V − αU̇ = vᵀB_a v ≥ 0 for every "
            f"wrench (worst-case dissipation / α²gᵀB⁻¹g = {D_pl:.3g} at the sampled "
            "configurations of the projected run); on the same targets (dt halved) the observer "
            "− αΔU never decreases",
            details={
                **common,
                "dt_s": 0.5 * p["dt"],
                "worst_case_dissipation_over_all_wrenches": D_pl,
                "energy_per_cycle_J": e_pl.tolist(),
            },
        )
    )
    ctx.store["ip"].update(
        {"proj_passive": False if np.any(e_proj < 0) else True, "e_proj": e_proj}
    )

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [2.2, 1]})
    ax = axes[0]
    ax.plot(r_proj.t, bal_proj, label="projected (eq. 7), 2 ports: E − αΔU")
    kk = np.searchsorted(r_proj.t, period * np.arange(n_main + 1) - 1e-9)
    kk = kk[kk < len(r_proj.t)]
    ax.plot(r_proj.t[kk], bal_proj[kk], "o", color="tab:blue", label="   … at cycle boundaries")
    ax.plot(r_proj.t, r_proj.observer.energy[:, 0], label="   … its port 1 share E₁", ls=":")
    ax.plot(r_alone.t, r_alone.observer.total, label="projected, port 1 alone: E", ls="--")
    ax.plot(r_ext.t, bal_ext, label="extended projection: E")
    ax.plot(r_pl.t, bal_pl, label="plain sum (unprojected): E − αΔU")
    ax.plot(r_sp.t, bal_sp, label="self-projective U: E − αΔU")
    for k in range(1, n_main):
        ax.axvline(k * period, color="0.8", lw=0.8)
    ax.axhline(0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[J]")
    ax.legend(fontsize=7, loc="lower left", ncol=2)
    ax = axes[1]
    ax.plot([a for a, _ in scan], [e for _, e in scan], "o-")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("α")
    ax.set_ylabel("energy per cycle [J]")
    ax.set_title("remedy 1 on this input")
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Left: observer minus the storage κ·αΔU (κ = 1 when U is counted as stored energy, 0 "
            "for the extended projection); grey lines are cycle boundaries. Right: energy per "
            "cycle of the projected potential against α, same targets.",
            _png(fig),
        )
    )
    sec.paragraphs += [
        "Internal potential U = ½h‖x_r − S x_l − c‖² (a bimanual symmetry spring keeping the "
        f"left palm at the mirror image of the right palm, h = {p['h']:g} N/m) plus joint "
        "centring about the neutral posture, with gain α = "
        f"{alpha:g}. Eq. 7 projects its torque into the null space of port 1 (right palm): "
        "Γ_int = −αΠ₁ᵀ∂U/∂q. Alone, port 1 sees W₁ᵀV₁ = W₁ᵀJ₁B⁻¹J₁ᵀW₁ ≥ 0 (eq. 8). With a second "
        "port (left palm) the projection removes the potential's reaction on the right palm "
        "but not its pull on the left one: a non-reciprocal force field, whose work around a "
        "loop does not vanish.",
        "Targets: circles in the x–z plane, a quarter period apart, period "
        f"{period:g} s (slow, so that the plant's dissipation, ∝ ω, is small). The balance "
        "observer − αΔU is the energy the ports deliver beyond the potential's own; over a "
        "periodic cycle ΔU = 0, so a negative per-cycle value proves non-passivity.",
        "Remedies. (1) Reducing α: the worst-case dissipation over all wrenches is −∞ at every "
        "sampled configuration for any α > 0 (it scales as α²), so α > 0 is never certified; on "
        "one fixed input a small α can make the per-cycle energy positive (right plot), which "
        "is a property of that input only. (2) A self-projective potential (here U restricted "
        "to the joints that move no port) keeps U a storage. (3) The extended projection into "
        "the null space of all ports removes the potential from the port power entirely.",
    ]
    return sec


# ================================================================================================
# scenario 5: linearised KYP / frequency check
# ================================================================================================
def _controllable_part(sys_):
    """The controllable part of ``sys_`` (orthonormal block-Krylov basis V of the reachable
    subspace; ``(VᵀAV, VᵀB, CV, D)`` has the same transfer matrix and the same port behaviour
    from rest).  Keeps the KYP LMI small: the internal-potential systems have nv states, most
    of them unreachable from the ports."""
    from manikin.analysis.lti import StateSpace

    A, Bm = sys_.A, sys_.B
    n = A.shape[0]
    scale = max(float(np.linalg.norm(Bm, 2)), 1e-300)
    V = np.zeros((n, 0))
    new = Bm
    while V.shape[1] < n:
        for _ in range(2):  # re-orthogonalise
            new = new - V @ (V.T @ new)
        u, sv, _ = np.linalg.svd(new, full_matrices=False)
        k = int(np.sum(sv > 1e-10 * scale))
        if k == 0:
            break
        V = np.hstack([V, u[:, :k]])
        new = A @ u[:, :k]
        scale = max(scale, float(np.linalg.norm(new, 2)))
    return StateSpace(V.T @ A @ V, V.T @ Bm, sys_.C @ V, sys_.D)


#: KYP verdict tolerance on the LMI's largest eigenvalue relative to the scale of its entries.
KYP_RTOL = 1e-7


def _kyp(sys_):
    """:func:`manikin.analysis.lti.kyp_passive`, with the verdict's tolerance relative to the scale
    of
    the LMI's entries, ``(1 + ‖[A B; C D]‖₂)(1 + ‖P‖₂)`` (the LMI is linear in P: an interior
    point solver's residual is relative to that; a storage with large entries, as for a stiff
    internal potential, otherwise fails an absolute tolerance by solver round-off).  Returns
    ``(result, relative LMI eigenvalue or None)``; a result whose ``P`` passes the relative
    tolerance is turned into ``status="passive"`` (the reason says so).  An ``"undecided"``
    result stays undecided: :func:`scenario_linearised` lets another check decide."""
    import dataclasses

    from manikin.analysis.lti import KYP_PASSIVE, kyp_passive

    k = kyp_passive(sys_)
    if k.P is None or k.lmi_max_eig is None or not np.isfinite(k.lmi_max_eig):
        return k, None
    scale = 1.0 + float(np.linalg.norm(np.block([[sys_.A, sys_.B], [sys_.C, sys_.D]]), 2))
    pn = 0.0 if k.P.size == 0 else float(np.linalg.norm(k.P, 2))
    rel = float(k.lmi_max_eig) / (scale * (1.0 + pn))
    if k.status != KYP_PASSIVE and rel <= KYP_RTOL:
        why = (
            f"{k.reason}; the report's tolerance relative to the LMI's entries: "
            f"λ_max / ((1 + ‖[A B; C D]‖)(1 + ‖P‖)) = {rel:.2e} ≤ {KYP_RTOL:g}"
        )
        k = dataclasses.replace(k, passive=True, status=KYP_PASSIVE, reason=why)
    return k, rel


def _figure_or_reason(x, reason: str, prec: int = 4) -> str:
    """A number for a table cell, or the stated reason when it is missing or not finite."""
    if x is None or not np.isfinite(x):
        return reason
    return _fmt(x, prec)


def _linearised_cases(ctx: ReportContext) -> list[tuple]:
    """The linearised systems ``[(architecture, case label, system, certificate or None)]``
    from what the certificate, eq. 4 and internal-potential scenarios exported."""
    from manikin.analysis.lti import internal_potential_system, spring_port_system
    from manikin.analysis.passivity import frame_jacobian_fn, power_certificate
    from manikin.control.architectures import (
        ExtendedProjection,
        PlainSum,
        Prioritized,
        ProjectedPotential,
    )
    from manikin.control.architectures import power_matrix as pmat

    m, B = ctx.model, ctx.B_a
    cases = []  # (architecture, case label, system, certificate verdict)
    springs = []  # (case label, port Jacobians)
    cert = ctx.store.get("certificate")
    if cert is not None:
        spec, q = cert["spec"], cert["worst_q"]
        Js = [f(q) for f in _frame_ports(m, spec)]
        springs.append(("springs at the worst certificate configuration", Js))
    eq4 = ctx.store.get("eq4")
    if eq4 is not None:
        springs.append(("springs at the eq. 4 configuration (6D + 3D)", [eq4["J1"], eq4["J2"]]))
    for label, Js in springs:
        for name, arch in (("plain sum", PlainSum()), ("prioritized", Prioritized(damping=0.0))):
            M = pmat(arch, Js, B)
            c = power_certificate(M, [J.shape[0] for J in Js])
            sys_ = spring_port_system(M, 20.0 * np.eye(M.shape[0]))
            cases.append((name, label, sys_, c))
    ip = ctx.store.get("ip")
    if ip is not None:
        q = ip["q_ref"]
        H = _hessian(m, _ip_potential(m, q).gradient, q)
        Js = [
            frame_jacobian_fn(m, "right_palm", slice(0, 3))(q),
            frame_jacobian_fn(m, "left_palm", slice(0, 3))(q),
        ]
        alpha = _IP["alpha"]
        for name, arch in (
            ("plain sum", PlainSum(alpha=alpha)),
            (
                "projected potential (eq. 7)",
                ProjectedPotential(alpha=alpha, projected_ports=(0,), damping=0.0),
            ),
            ("extended projection", ExtendedProjection(alpha=alpha, damping=0.0)),
        ):
            P = arch.internal_map(Js, B)
            G = -alpha * np.linalg.solve(B, P.T @ H)
            sys_ = _controllable_part(internal_potential_system(Js, arch.port_maps(Js, B), G))
            cases.append((name, "internal potential linearised at its minimum", sys_, None))
    return cases


def _linearised_decision(name: str, k, f, c, ip) -> tuple[str, str, bool, str]:
    """Which check decides a linearised case: the KYP LMI when it decided; else the certificate
    (exact for springs on a memoryless architecture, K ≻ 0); else the frequency sweep.  Returns
    (case verdict, decided by, the independent verdict, its description)."""
    if c is not None:
        other = c.passive
        other_txt = f"certificate λ_min = {_fmt(c.min_eig)}"
    else:
        other = {
            "plain sum": True,
            "extended projection": True,
            "projected potential (eq. 7)": bool(ip.get("proj_passive", False)),
        }[name]
        other_txt = "time-domain verdict of scenario 4: " + (PASSIVE if other else NOT_PASSIVE)
    if k.decided:
        case_verdict, decided_by = k.status, "KYP LMI"
    elif c is not None:
        case_verdict = _passive(c.passive)
        decided_by = "power certificate (KYP undecided; exact here: passive iff sym(M) ⪰ 0)"
    else:
        case_verdict = _passive(f.passive)
        decided_by = "frequency sweep (KYP undecided; " + (
            "a necessary test: G(jω) + G(jω)ᴴ ⪰ 0 on 400 frequencies and ω = ∞)"
            if f.passive
            else "counterexample: G(jω) + G(jω)ᴴ has a negative eigenvalue or a pole is unstable)"
        )
    return case_verdict, decided_by, other, other_txt


def scenario_linearised(ctx: ReportContext) -> Section:
    from manikin.analysis.lti import frequency_passive

    sec = Section("linearised", "5. Linearised check: KYP LMI and frequency sweep")
    ip = ctx.store.get("ip")
    cases = _linearised_cases(ctx)
    rows = []
    merged: dict[str, Verdict] = {}
    for name, label, sys_, c in cases:
        k, k_rel = _kyp(sys_)
        f = frequency_passive(sys_, tol=1e-6)
        case_verdict, decided_by, other, other_txt = _linearised_decision(name, k, f, c, ip)
        decided = [f.passive, other] + ([k.passive] if k.decided else [])
        agree = bool(all(d == decided[0] for d in decided))
        kyp_cell = k.status if k.decided else f"undecided → {case_verdict} by {decided_by}"
        rows.append(
            [
                name,
                label,
                kyp_cell,
                (
                    f"{_fmt(k.lmi_max_eig)} ({_fmt(k_rel, 2)})"
                    if k_rel is not None
                    else "no storage from any solver: " + k.reason
                ),
                _passive(f.passive),
                _figure_or_reason(f.worst, "no frequency off the poles"),
                other_txt,
                "yes" if agree else "NO",
            ]
        )
        case = {
            "case": label,
            "verdict": case_verdict,
            "decided_by": decided_by,
            "kyp": k.status,
            "kyp_reason": k.reason,
            "kyp_lmi_max_eig": k.lmi_max_eig,
            "kyp_lmi_max_eig_relative": k_rel,
            "kyp_tol": k.tol,
            "kyp_solver": k.solver,
            "kyp_status": k.solver_status,
            "kyp_epsilon": k.epsilon,
            "kyp_attempts": [
                {
                    "solver": a.solver,
                    "epsilon": a.epsilon,
                    "status": a.solver_status,
                    "t": a.t,
                    "lmi_max_eig": a.lmi_max_eig,
                    "outcome": a.outcome,
                }
                for a in k.attempts
            ],
            "frequency": _passive(f.passive),
            "frequency_min_eig": f.worst,
            "frequency_omega_worst": f.omega_worst,
            "max_real_pole": f.max_real_pole,
            "compared_with": other_txt,
            "agree": agree,
            "n_states": int(sys_.A.shape[0]),
        }
        mv = merged.get(name)
        if mv is None:
            mv = merged[name] = Verdict(name, "linearised", PASSIVE, PASSIVE, details={"cases": []})
        if case_verdict == NOT_PASSIVE:
            mv.verdict = NOT_PASSIVE
        if not other:
            mv.expected = NOT_PASSIVE
        mv.details["cases"].append(case)
        ctx.store.setdefault("freq", []).append((f"{name}: {label}", f))
    for mv in merged.values():
        cs = mv.details["cases"]
        mv.details["all_agree"] = all(c["agree"] for c in cs)
        mv.meaning = "; ".join(
            f"{c['case']}: "
            + (
                f"KYP {c['kyp']}"
                if c["kyp"] != "undecided"
                else f"KYP undecided ({c['kyp_reason']}), {c['verdict']} by {c['decided_by']}"
            )
            + f", sweep {c['frequency']}, {c['compared_with']}"
            + ("" if c["agree"] else " — DISAGREE")
            for c in cs
        )
    sec.verdicts = list(merged.values())
    sec.tables.append(
        Table(
            "Each linearised case: KYP LMI (cvxpy: CLARABEL, then SCS; the plain LMI, then the "
            "ε-regularised one), frequency sweep of G(jω) + G(jω)ᴴ, and the independent verdict "
            "it must agree with. An undecided KYP is no verdict: the column says which check "
            "decided instead, and why KYP did not.",
            [
                "architecture",
                "case",
                "KYP",
                "LMI max eig (relative)",
                "sweep",
                "min eig(G+Gᴴ)",
                "compared with",
                "agree",
            ],
            rows,
        )
    )
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.0))
    for label, f in ctx.store.get("freq", []):
        ok = np.isfinite(f.min_eig)
        ax.semilogx(f.omega[ok], f.min_eig[ok], label=label)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("ω [rad/s]")
    ax.set_ylabel("λ_min(G(jω) + G(jω)ᴴ)")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Frequency sweep: smallest eigenvalue of the Hermitian part of the port "
            "transfer matrix. Below zero at some ω: not positive real, not passive.",
            _png(fig),
        )
    )
    sec.paragraphs += [
        "Springs on a frozen architecture: state e = x_d − x, input the targets' velocities, "
        "output the spring wrenches (manikin.analysis.lti.spring_port_system, K = 20 I, B_c = 0); "
        "with K ≻ 0 it is passive iff sym(M) ⪰ 0, so the KYP verdict must equal the "
        "certificate. Internal potential: v = ΣN_jW_j + Gδq linearised at the minimum of U "
        "(G = −αB⁻¹PᵀH, H the Hessian of U by central differences through pin.integrate; P = I "
        "unprojected, Π₁ projected, Π_all extended); input the wrenches, output the port "
        "twists, reduced to its controllable part (the port map from rest is unchanged). The "
        "KYP storage P ⪰ 0 is searched by cvxpy (CLARABEL, then SCS; for each the plain LMI, "
        "then the LMI of G(s + σ) + σI, σ = ε(1 + ‖[A B; C D]‖), ε = 1e-3, 1e-5, 1e-7: a "
        "relaxation that gives lossless systems, such as springs without dampers on a "
        "rank-deficient port pair, an interior; the plain LMI is re-checked at its P); the "
        "sweep is a necessary test. KYP is passive, not passive or undecided (solvers failed, "
        "inaccurate, or the case marginal); an undecided case is decided by the certificate, else "
        "by the sweep, and says so. KYP verdict: "
        "the LMI's largest eigenvalue at the solver's P below 1e-7·(1 + ‖[A B; C D]‖)(1 + ‖P‖), "
        "the scale of its entries (the stiff potential's storage has ‖P‖ ~ 2e3). Sweep "
        "verdict: tolerance 1e-6·(1 + ‖[A B; C D]‖) (the spring systems of a rank-5 port "
        "pair have a pole at ω = 0, near which the sweep loses ~1e-6)."
    ]
    return sec


# ================================================================================================
# scenario 6: drill and lamp (virtual-mechanism guides)
# ================================================================================================
def _optional(name: str):
    """Import a module if it exists (``None`` if it does not, or fails to import)."""
    try:
        if importlib.util.find_spec(name) is None:
            return None
        return importlib.import_module(name)
    except Exception:  # noqa: BLE001 - an optional module another helper is writing
        return None


def _analysis_module(stem: str):
    """The experiment module ``manikin.experiments.<stem>`` (installed with the package)."""
    return importlib.import_module(f"manikin.experiments.{stem}")


def scenario_drill(ctx: ReportContext) -> Section:
    """6. Drill and lamp with virtual-mechanism guides (paper Fig. 17)."""
    from manikin.analysis.passivity import power_certificate
    from manikin.control.architectures import PlainSum, power_matrix

    sec = Section("drill", "6. Drill and lamp with virtual-mechanism guides (paper Fig. 17)")
    D = _drill_module()
    setup = _drill_setup(ctx) if D is not None else None
    if setup is None:
        why = "analyses/drill_guide.py (manikin.control.guides) is not available"
        sec.available = False
        sec.paragraphs.append(f"Not available: {why}.")
        sec.verdicts.append(
            Verdict("virtual mechanism", "drill", NOT_AVAILABLE, PASSIVE, meaning=why)
        )
        return sec
    p = _DRILL
    dur = 1.5 if ctx.quick else p["duration"]
    dt = 4e-3 if ctx.quick else p["dt"]
    hole = setup["hole"]
    g_run, drill, lamp = D.run(setup, True, dur, dt, p["t_engage"])
    u_run, _, _ = D.run(setup, False, dur, dt, p["t_engage"])
    window = g_run.t >= p["t_engage"] + p["t_settle"] - 1e-12
    mg = D.metrics(g_run, hole, window)
    mu = D.metrics(u_run, hole, window)
    eb = g_run.energy_balance()
    ebu = u_run.energy_balance()
    # observer at the external ports (operator targets, posture target): supplied + switch
    # (engaging a guide creates springs: their energy enters as E_switch); β² = S(0)
    E = g_run.E_supplied + g_run.E_switch
    beta2 = float(g_run.stored[0])
    tol = 2.0 * abs(eb.residual) + 1e-9
    obs_ok = bool(E.min() >= -beta2 - tol)
    # the VM architecture certified along the guided run (each row's q and s)
    m = setup["model"]
    Bp = 0.1 * np.eye(m.nv)
    guides = [drill, lamp]
    every = max(1, len(g_run.t) // (40 if ctx.quick else 200))
    eigs, ts = [], []
    for k in range(0, len(g_run.t), every):
        for g in guides:
            eng = bool(g_run.engaged[g.name][k])
            g.engaged = eng
            if eng:
                g.s = g_run.s[g.name][k].copy()
        Js, B = vm_port_jacobians(m, guides, g_run.q[k], float(g_run.t[k]), Bp)
        c = power_certificate(power_matrix(PlainSum(), Js, B), [J.shape[0] for J in Js])
        eigs.append(c.min_eig)
        ts.append(float(g_run.t[k]))
    eigs = np.array(eigs)
    cert_ok = bool(np.all(eigs >= -1e-10 * max(1.0, float(np.abs(eigs).max()))))
    # the run's velocities, at rows without active constraints, are the augmented plain sum's
    free = np.flatnonzero(g_run.lam_max[:-1] <= 0.0)
    free = free[free >= 1]
    struct = None
    K_post = getattr(D, "_posture_gains", None)
    if free.size and K_post is not None:
        try:
            Kp = np.asarray(K_post(m), dtype=float)
            rows = free[np.linspace(0, free.size - 1, min(10, free.size)).astype(int)]
            struct = _vm_structure_error(
                m, guides, g_run, Bp, dt, posture=(setup["q0"], Kp, 0.1 * Kp), rows=rows
            )
        except Exception:  # noqa: BLE001 - depends on the analysis script's internals
            struct = None
    ok = obs_ok and cert_ok and (struct is None or struct < 1e-8)
    sec.verdicts.append(
        Verdict(
            "virtual mechanism",
            "drill",
            _passive(ok),
            PASSIVE,
            min_observer=float(E.min()),
            beta2=beta2,
            min_eig=float(eigs.min()),
            meaning=(
                f"guided run: observer (supplied + switch) min {E.min():.3g} J ≥ −β² = "
                f"{-beta2:.3g} J; power matrix PSD at all {eigs.size} certified rows "
                f"(λ_min {eigs.min():.2g}); energy balance residual {eb.relative_residual:.2g} "
                "relative"
                + (
                    ""
                    if struct is None
                    else f"; the run's velocities are the augmented plain sum's to {struct:.1g}"
                )
            ),
            details={
                "duration_s": dur,
                "dt_s": dt,
                "t_engage_s": p["t_engage"],
                "metrics_window_s": [p["t_engage"] + p["t_settle"], dur],
                **D.compare(mg, mu),
                "energy_balance": eb.as_dict(),
                "energy_balance_without_guide": ebu.as_dict(),
                "certified_rows": int(eigs.size),
                "structure_check_max_rel_error": struct,
                "observer_tol_J": tol,
            },
        )
    )
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.3))
    ax = axes[0]
    ax.plot(u_run.t, mu["angle"], color="tab:green", label="(a) without guide")
    ax.plot(g_run.t, mg["angle"], color="tab:orange", label="(b) with guide")
    ax.axvline(p["t_engage"], color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("drill axis angle [deg]")
    ax.set_title("Fig. 17: ideal vs actual drill axis")
    ax.legend(fontsize=8)
    ax = axes[1]
    ax.plot(u_run.t, mu["lamp"], color="tab:green", label="without guide")
    ax.plot(g_run.t, mg["lamp"], color="tab:orange", label="with guide")
    ax.axvline(p["t_engage"], color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("lamp pointing error [deg]")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.plot(g_run.t, E, label="observer: supplied + switch")
    ax.plot(g_run.t, g_run.stored - g_run.stored[0], label="ΔS stored")
    ax.plot(g_run.t, g_run.E_dissipated + g_run.E_constraint, label="dissipated")
    ax.axhline(-beta2, color="k", lw=0.8, ls="--", label="−β²")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[J]")
    ax.set_title("guided run: energy")
    ax.legend(fontsize=7)
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Left: angle between the ideal (hole) axis and the drill axis, without (a) and with "
            "(b) the axis guide, engaged at the dashed line (paper Fig. 17). Middle: the lamp's "
            "pointing error. Right: energy at the external ports of the guided run — observer, "
            "stored and dissipated energy (balance: supplied + switch = ΔS + dissipated).",
            _png(fig),
        )
    )
    fig, ax = plt.subplots(figsize=(8, 2.6))
    ax.plot(ts, eigs, ".", ms=3)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("λ_min(sym M)")
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Certificate along the guided run: smallest eigenvalue of the virtual-mechanism "
            "architecture's power matrix at every certified row (≥ 0 up to round-off).",
            _png(fig),
        )
    )
    sec.tables.append(
        Table(
            f"Drill-and-lamp metrics after engagement (t ≥ {p['t_engage'] + p['t_settle']:g} s).",
            ["quantity", "without guide", "with guide"],
            [
                [
                    "drill axis angle, max (deg)",
                    _fmt(mu["angle_stats"]["max"]),
                    _fmt(mg["angle_stats"]["max"]),
                ],
                [
                    "drill axis angle, RMS (deg)",
                    _fmt(mu["angle_stats"]["rms"]),
                    _fmt(mg["angle_stats"]["rms"]),
                ],
                [
                    "drill tip distance from axis, max (m)",
                    _fmt(mu["dist_stats"]["max"]),
                    _fmt(mg["dist_stats"]["max"]),
                ],
                [
                    "lamp pointing error, max (deg)",
                    _fmt(mu["lamp_stats"]["max"]),
                    _fmt(mg["lamp_stats"]["max"]),
                ],
                [
                    "energy balance relative residual",
                    _fmt(ebu.relative_residual),
                    _fmt(eb.relative_residual),
                ],
            ],
        )
    )
    sec.paragraphs += [
        "The manikin drills a hole in the bundled wall with the drill in its right hand while "
        "lighting the hole with a lamp in its left; a scripted operator (seeded tremor and "
        "drift) brings the drill onto the hole's axis and pushes it to the wall "
        "(analyses/drill_guide.py, manikin.control.guides). With guides, the operator's springs "
        "act on virtual mechanisms — a prismatic joint on the hole axis with fixed orientation, a "
        "lamp whose direction is driven at the hole — coupled to the hands by 6D "
        "spring-dampers; without, they act on the hands directly. Joint limits, the drill tip "
        "against the wall face and the hands against the wall are constraints. "
        f"Duration {dur:g} s, dt = {dt:g} s, guides engaged at {p['t_engage']:g} s.",
        "Passivity: the virtual mechanism is a plain sum in the augmented coordinates (v, ṡ) "
        "(its block system is eq. 6 there), so its power matrix J B_aug⁻¹ Jᵀ is PSD; it is "
        "evaluated at the recorded (q, s) of the guided run, and the observer of the external "
        "ports must stay above −β² (β² = the springs' energy at t = 0; engaging a guide adds "
        "its springs' energy, counted as E_switch).",
    ]
    return sec


# ================================================================================================
# scenario 7: black-box audits
# ================================================================================================
def scenario_audit(ctx: ReportContext) -> Section:
    """7. Black-box audits: placo and pink."""
    sec = Section("audit", "7. Black-box audits: placo and pink")
    mod = _optional("manikin.analysis.audit")
    names = ("placo (hard priorities)", "placo (soft priorities)", "pink")
    if mod is None:
        why = "manikin.analysis.audit is not available"
        sec.available = False
        sec.paragraphs.append(f"Not available: {why}.")
        for a in names:
            sec.verdicts.append(Verdict(a, "audit", NOT_AVAILABLE, None, meaning=why))
        return sec
    import warnings

    m = ctx.model
    frames, kinds = ("right_tool", "right_palm"), ("pose", "position")
    n = 20 if ctx.quick else 100
    Q = np.array([m.random_configuration(ctx.seed + k, margin=0.05) for k in range(n)])
    makers = {
        names[0]: lambda: mod.placo_controller(
            m, frames, "hard", weights=(1.0, 0.25), kinds=kinds, dt=0.01
        ),
        names[1]: lambda: mod.placo_controller(
            m, frames, "soft", weights=(1.0, 0.25), kinds=kinds, dt=0.01
        ),
        names[2]: lambda: mod.pink_controller(m, frames, costs=(1.0, 0.5), kinds=kinds, dt=0.01),
    }
    rows = []
    for name, make in makers.items():
        try:
            box = make()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = mod.audit(box, Q, seed=ctx.seed, delta=1e-4, time_steps=10)
            summ = r.summary()
        except Exception as exc:  # noqa: BLE001 - a peer library may be missing or fail
            sec.verdicts.append(
                Verdict(name, "audit", NOT_AVAILABLE, None, meaning=f"audit failed: {exc}")
            )
            continue
        verdict = {"passive": PASSIVE, "not passive": NOT_PASSIVE}.get(
            summ["verdict"], NOT_AVAILABLE
        )
        ce = summ.get("counterexample", {})
        td = summ.get("time_domain") or {}
        meaning = (
            f"{summ['n_identifiable']}/{summ['n_configurations']} configurations identified "
            f"as linear; negative eigenvalue on {summ['n_negative']}"
        )
        if verdict == NOT_PASSIVE:
            meaning += (
                f"; counterexample measured on the real solver: {ce.get('measured_power', 0):.3g}"
                f" W (predicted {ce.get('predicted_power', 0):.3g} W), held for "
                f"{td.get('steps', 0)} steps: E = {td.get('final_energy', 0):.3g} J"
            )
        sec.verdicts.append(
            Verdict(
                name,
                "audit",
                verdict,
                None,
                min_observer=td.get("min_energy"),
                beta2=0.0 if td else None,
                min_eig=summ.get("min_eig"),
                meaning=meaning,
                details=summ,
            )
        )
        rows.append(
            [
                name,
                summ["verdict"],
                f"{summ['n_identifiable']}/{summ['n_configurations']}",
                summ["n_negative"],
                _fmt(summ.get("min_eig")),
                _fmt(ce.get("measured_power")),
            ]
        )
    sec.tables.append(
        Table(
            "Black-box audits (manikin.analysis.audit): each solver seen as port inputs → joint "
            "velocities, identified by finite differences at every configuration.",
            [
                "controller",
                "verdict",
                "identified",
                "negative",
                "min λ",
                "counterexample power (W)",
            ],
            rows,
        )
    )
    sec.paragraphs.append(
        "placo's KinematicsSolver (hard priority on the first task, or soft weights 1 / 0.25) "
        "and pink's solve_ik (costs 1 / 0.5) on manikin_m50 with ports right_tool (pose) and "
        f"right_palm (position), {n} configurations random_configuration(seed + k, margin = "
        "0.05). The audit identifies v = v₀ + Σ N_j u_j by finite differences, certifies "
        "sym(M) and verifies any counterexample by calling the solver itself (docs/audit.md)."
    )
    return sec


# ================================================================================================
# scenario 8: contacts (the constraint stage) — leaning on a table
# ================================================================================================
def scenario_contacts(ctx: ReportContext) -> Section:
    """8. Constraint stage: reaching for and leaning on a table (Fig. 19)."""
    from manikin.analysis.passivity import observer_from_trajectory
    from manikin.sim.trajectory import energy_balance

    sec = Section("contacts", "8. Constraint stage: reaching for and leaning on a table (Fig. 19)")
    L = _analysis_module("lean_on_table")
    if L is None or not hasattr(L, "run"):
        why = "analyses/lean_on_table.py is not available"
        sec.available = False
        sec.paragraphs.append(f"Not available: {why}.")
        sec.verdicts.append(
            Verdict("plain sum + contacts", "contacts", NOT_AVAILABLE, PASSIVE, meaning=why)
        )
        return sec
    dt = 4e-3 if ctx.quick else 2e-3
    res = L.run(dt=dt, seed=ctx.seed)
    traj, js, ser = res["traj"], res["json"], res["series"]
    obs = observer_from_trajectory(traj)
    eb = energy_balance(traj)
    e_c = float(traj.E_constraint[-1] - traj.E_constraint[0])
    ok = bool(obs.passive)
    sec.verdicts.append(
        Verdict(
            "plain sum + contacts",
            "contacts",
            _passive(ok),
            PASSIVE,
            min_observer=obs.min_total,
            beta2=obs.beta2,
            meaning=(
                f"observer at the ports min {obs.min_total:.3g} J ≥ −β² = 0 (tolerance "
                f"{obs.tol:.2g} J); port balance Σ W·V = vᵀB_a v − λᵀJ_c v closes to "
                f"{obs.max_balance_residual:.2g} J; the constraint stage dissipated {e_c:.3g} J "
                "(energy injected by penetration correction would be negative)"
            ),
            details={
                "dt_s": dt,
                "observer": obs.summary(),
                "energy_balance_relative_residual": eb.relative_residual,
                "constraint_energy_J": e_c,
                "min_hand_clearance_m": js.get("min_hand_clearance_m"),
                "min_hand_table_distance_m": js.get("min_hand_table_distance_m"),
                "mean_contact_force_N": js.get("mean_contact_force_n"),
            },
        )
    )
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.3))
    ax = axes[0]
    ax.plot(ser["t"], ser["hand_z"], label="hand (lowest point of the capsule)")
    ax.plot(ser["t"], ser["table_z"], "k--", label="table top")
    ax.plot(ser["t"], ser["target_z"], ":", label="hand target")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("height [m]")
    ax.set_title("Fig. 19: the hand never goes below the table", fontsize=9)
    ax.legend(fontsize=8)
    ax = axes[1]
    ax.plot(obs.t, obs.total, label="observer E(t) (all ports)")
    ax.plot(traj.t, traj.E_constraint - traj.E_constraint[0], label="dissipated by contacts")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[J]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    sec.figures.append(
        Figure(
            "Left: the right hand's height and the table top (the hand target goes 3 cm below "
            "the surface; the contact stops the hand). Right: the passivity observer at the "
            "ports and the energy taken by the contact forces.",
            _png(fig),
        )
    )
    sec.paragraphs.append(
        "analyses/lean_on_table.py: a position port pulls the right palm over and then 3 cm "
        "into the table; pose ports hold the feet, a weak posture spring the rest. Joint "
        "limits and contacts (hand–table, self-collision) are the constraint stage's LCP, "
        "solved as a QP. The stage is passive when λᵀJ_c v ≤ 0; a penetration correction "
        f"would inject energy and would show here. dt = {dt:g} s. Min hand clearance "
        f"{_fmt(js.get('min_hand_clearance_m'))} m over the table."
    )
    return sec


#: Scenarios that run another module's analysis (drill_guide, audit, lean_on_table): an error
#: there makes the scenario "not available" (with the message) instead of stopping the report.
OPTIONAL_SCENARIOS = frozenset({"drill", "audit", "contacts"})

_SCENARIO_ARCHS = {
    "drill": ["virtual mechanism"],
    "audit": ["placo (hard priorities)", "placo (soft priorities)", "pink"],
    "contacts": ["plain sum + contacts"],
}


def _failed_section(key: str, fn, exc: Exception) -> Section:
    why = f"{type(exc).__name__}: {exc}"
    print(
        f"warning: report scenario {key!r} failed and is marked not available: {why}",
        file=sys.stderr,
    )
    doc = (fn.__doc__ or key).strip().splitlines()[0]
    sec = Section(key, doc, available=False)
    sec.paragraphs.append(f"Not available: the scenario failed ({why}).")
    for a in _SCENARIO_ARCHS.get(key, [key]):
        sec.verdicts.append(Verdict(a, key, NOT_AVAILABLE, None, meaning=f"failed: {why}"))
    return sec


#: The scenarios, in report order: (key, function).
SCENARIOS: list[tuple[str, Callable[[ReportContext], Section]]] = [
    ("certificate", scenario_certificates),
    ("eq4", scenario_eq4),
    ("dynamic", scenario_dynamic),
    ("internal_potential", scenario_internal_potential),
    ("linearised", scenario_linearised),
    ("drill", scenario_drill),
    ("audit", scenario_audit),
    ("contacts", scenario_contacts),
]


#: What a scenario leaves in ``ctx.store`` for a later one (plain data: it may go to another
#: process): scenario key → the store entries it exports.
SCENARIO_EXPORTS: dict[str, tuple[str, ...]] = {
    "certificate": ("certificate",),
    "eq4": ("eq4",),
    "internal_potential": ("ip",),
}

#: The scenarios whose exports a scenario reads; when they are chosen, it runs after them.
SCENARIO_NEEDS: dict[str, tuple[str, ...]] = {
    "linearised": ("certificate", "eq4", "internal_potential"),
}


def run_scenario(key: str, fn: Callable[[ReportContext], Section], ctx: ReportContext) -> Section:
    """One scenario, timed; an optional one that raises is "not available" with the reason."""
    t0 = time.perf_counter()
    if key in OPTIONAL_SCENARIOS:
        try:
            sec = fn(ctx)
        except Exception as exc:  # noqa: BLE001 - another helper's analysis module
            sec = _failed_section(key, fn, exc)
    else:
        sec = fn(ctx)
    sec.seconds = time.perf_counter() - t0
    return sec


# ================================================================================================
# the run
# ================================================================================================
def default_damping(model) -> tuple[np.ndarray, str]:
    """The plant damping of the report: ``B_a = I`` (1 N·s/m on the base translations, 1 N·m·s/rad
    on the base rotation and every joint)."""
    return np.eye(model.nv), (
        "B_a = I (diagonal: 1 N·s/m on base_x, base_y; 1 N·m·s/rad on base_theta and on every "
        "joint)"
    )


def verdicts_document(
    sections: Sequence[Section],
    *,
    seed: int,
    quick: bool,
    n_configurations: int,
    B_desc: str,
    nv: int | None = None,
) -> dict:
    """The ``verdicts.json`` document (no timings, so it is reproducible byte for byte)."""
    from manikin._version import __version__

    verdicts = [v for s in sections for v in s.verdicts]
    return {
        "schema": 1,
        "generator": f"manikin {__version__} report",
        "model": "manikin_m50",
        "nv": None if nv is None else int(nv),
        "plant": {"order": 1, "equation": "B_a v = Γ", "B_a": B_desc},
        "seed": int(seed),
        "quick": bool(quick),
        "n_configurations": int(n_configurations),
        "scenarios": [{"key": s.key, "title": s.title, "available": s.available} for s in sections],
        "verdicts": [v.to_json() for v in verdicts],
    }


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuse, before any work, an ``--out`` that is a file, cannot be created or written
    (:class:`~manikin.errors.OutputPathError`), or holds report files and not ``overwrite``."""
    from manikin._atomic import check_writable_dir

    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out} exists and is not a folder; give a folder path.")
    check_writable_dir(out, "--out folder")
    existing = [out / f for f in REPORT_FILES if (out / f).exists()]
    if existing and not overwrite:
        raise ReportExistsError(
            f"{', '.join(str(p) for p in existing)} already exist(s); refusing to overwrite. "
            "Pass --overwrite (overwrite=True) or choose another --out folder."
        )


def _effective_jobs(jobs: int, chosen: Sequence[tuple[str, Callable]]) -> int:
    """``jobs`` capped at the number of scenarios; 1 when a scenario function cannot be pickled
    (a local function: a worker process could not import it)."""
    import pickle

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InvalidInputError(f"jobs={jobs!r} must be an integer ≥ 1 (1: no worker processes).")
    jobs = min(jobs, len(chosen))
    if jobs > 1:
        try:
            pickle.dumps([fn for _, fn in chosen])
        except (pickle.PicklingError, AttributeError, TypeError):
            return 1
    return jobs


def run_report(
    out: str | Path | None,
    *,
    seed: int = 0,
    quick: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    scenarios: Sequence[str] | None = None,
    n_configurations: int | None = None,
    jobs: int = 1,
) -> ReportResult:
    """Run the scenarios and write ``out/report.html`` and ``out/verdicts.json``.

    ``seed``: configurations are ``random_configuration(seed + k)``.  ``quick``: 100
    configurations and shorter runs (for tests).  ``overwrite``: replace existing report files
    (otherwise :class:`ReportExistsError`, raised before any work; an ``out`` that cannot be
    created or written is :class:`~manikin.errors.OutputPathError`, also before any work; the
    two files are written atomically, both or neither: see :mod:`manikin._atomic`).
    ``progress``: a tqdm bar on stderr.  ``scenarios``: a subset of the keys of
    :data:`SCENARIOS`.  ``out=None`` writes nothing (the documents are still returned).
    ``jobs``: worker processes (:mod:`manikin.report.jobs`; 1 = all in this process, the
    default); the documents are the same for every value.  Scenario functions that cannot be
    sent to a worker (not module-level) make the run serial.
    """
    from tqdm import tqdm

    from manikin.model.loading import load_model

    t_start = time.perf_counter()
    keys = [k for k, _ in SCENARIOS]
    if scenarios is not None:
        bad = [s for s in scenarios if s not in keys]
        if bad or not scenarios:
            raise InvalidInputError(f"unknown scenarios {bad}; choose from {keys}.")
    out_path = None if out is None else Path(out)
    if out_path is not None:
        _check_out(out_path, overwrite)
    chosen = [(k, f) for k, f in SCENARIOS if scenarios is None or k in scenarios]
    jobs = _effective_jobs(jobs, chosen)
    n = int(n_configurations) if n_configurations else (100 if quick else 1000)
    if n < 1:
        raise InvalidInputError(f"n_configurations={n} must be ≥ 1.")
    model = load_model("manikin_m50", geometry=False)
    B, B_desc = default_damping(model)
    ctx = ReportContext(model, B, seed=int(seed), quick=bool(quick), n_configurations=n)
    sections = []
    with contextlib.ExitStack() as stack:
        try:  # the matrices are small (nv = 38): one BLAS thread is faster, and kind to others
            from threadpoolctl import threadpool_limits

            stack.enter_context(threadpool_limits(limits=1, user_api="blas"))
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            pass
        bar = tqdm(
            total=len(chosen),
            desc="manikin report",
            unit="scenario",
            disable=not progress,
            file=sys.stderr,
        )
        if jobs > 1:
            from manikin.report.jobs import run_in_workers

            sections = run_in_workers(
                chosen, jobs, seed=ctx.seed, quick=ctx.quick, n_configurations=n, bar=bar
            )
        else:
            for key, fn in chosen:
                bar.set_postfix_str(key)
                sections.append(run_scenario(key, fn, ctx))
                bar.update(1)
        bar.close()
    doc = verdicts_document(
        sections, seed=seed, quick=quick, n_configurations=n, B_desc=B_desc, nv=model.nv
    )
    seconds = time.perf_counter() - t_start
    html_path = json_path = None
    if out_path is not None:
        from manikin._atomic import write_group

        json_path = out_path / "verdicts.json"
        html_path = out_path / "report.html"
        text = json.dumps(doc, indent=1, ensure_ascii=False) + "\n"
        page = render_html(sections, doc, seconds=seconds)
        out_path.mkdir(parents=True, exist_ok=True)
        # both files or neither: temporaries beside them, then os.replace (see manikin._atomic)
        write_group({json_path: text.encode("utf-8"), html_path: page.encode("utf-8")})
    return ReportResult(
        sections=sections,
        verdicts=[v for s in sections for v in s.verdicts],
        document=doc,
        html_path=html_path,
        json_path=json_path,
        seconds=seconds,
    )


# ================================================================================================
# HTML
# ================================================================================================
_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;max-width:1100px;
margin:1.5em auto;padding:0 1em;color:#222;line-height:1.45}
h1{margin-bottom:.2em} h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .55em;text-align:left;vertical-align:top}
th{background:#f3f3f3}
td.passive{background:#d7f2d7} td.notpassive{background:#f7d4d4} td.na{background:#eee;color:#777}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.legend span{display:inline-block;padding:.1em .5em;margin-right:.6em;border:1px solid #ccc}
figure{margin:1em 0} figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.88em;color:#555}
.meta{color:#555;font-size:.9em} code{background:#f5f5f5;padding:0 .2em}
.verdict-list li{margin:.25em 0}
"""


def _cls(verdict: str) -> str:
    return {PASSIVE: "passive", NOT_PASSIVE: "notpassive"}.get(verdict, "na")


def _cell(v: Verdict | None) -> str:
    if v is None:
        return '<td class="na">—</td>'
    mark = ""
    if v.as_expected is True:
        mark = " ✓"
    elif v.as_expected is False:
        mark = " ✗ unexpected"
    label = {PASSIVE: "passive", NOT_PASSIVE: "NOT passive"}.get(v.verdict, "n/a")
    title = html.escape(v.meaning, quote=True)
    return f'<td class="{_cls(v.verdict)}" title="{title}">{label}{mark}</td>'


def _key_findings(by: dict) -> list[str]:
    """A few sentences with the headline numbers (only for the verdicts present)."""
    out = []

    def get(a, sc):
        v = by.get((a, sc))
        return v if v is not None and v.verdict != NOT_AVAILABLE else None

    c = get("prioritized", "certificate")
    if c is not None:
        d = c.details
        out.append(
            f"Prioritised projection (eq. 2): the power matrix has a negative eigenvalue on "
            f"{d.get('n_negative')} of {d.get('n_configurations')} random configurations "
            f"(min {c.min_eig:.3f} W/N², the counterexample verified through the torque); "
            "the plain sum, the extended projection and the virtual mechanism are certified "
            "on the same configurations."
        )
    e4 = get("prioritized", "eq4")
    if e4 is not None and e4.min_observer is not None:
        out.append(
            f"Eq. 4 with real frames: the held inputs drive the observer to "
            f"{e4.min_observer:.3g} J (β² = 0) and further down at a constant rate."
        )
    dy = get("prioritized", "dynamic")
    if dy is not None and dy.energy_per_cycle is not None:
        vm = get("virtual mechanism", "dynamic")
        ps = get("plain sum", "dynamic")
        txt = f"Periodic targets: the prioritised law generates {-dy.energy_per_cycle:.3g} J per "
        txt += "cycle"
        if ps is not None and ps.energy_per_cycle is not None:
            txt += f"; the plain sum dissipates {ps.energy_per_cycle:.3g} J"
        if vm is not None and vm.energy_per_cycle is not None:
            txt += f", the virtual mechanism {vm.energy_per_cycle:.3g} J"
        out.append(txt + ".")
    ip = get("projected potential (eq. 7)", "internal_potential")
    if ip is not None and ip.energy_per_cycle is not None:
        out.append(
            "Internal potential projected into port 1's null space (eq. 7): port 1 alone stays "
            f"passive (eq. 8), yet with a second port the system generates "
            f"{-ip.energy_per_cycle:.3g} J per cycle; the self-projective potential and the "
            "extended projection repair it, reducing α does not (for all inputs)."
        )
    dr = get("virtual mechanism", "drill")
    if dr is not None:
        a = dr.details.get("drill_axis_angle_deg", {})
        lp = dr.details.get("lamp_pointing_error_deg", {})
        try:
            out.append(
                f"Drill and lamp: drill axis within {a['with_guide']['max']:.2g}° of the hole "
                f"axis with the guide ({a['without_guide']['max']:.2g}° without), lamp error "
                f"{lp['with_guide']['max']:.2g}° ({lp['without_guide']['max']:.2g}° without); "
                "the guided architecture is certified along the run."
            )
        except (KeyError, TypeError):
            pass
    au = [get(n, "audit") for n in ("placo (hard priorities)", "placo (soft priorities)", "pink")]
    if all(v is not None for v in au):
        out.append(
            "Black-box audits: placo with hard priorities is "
            f"{au[0].verdict}; placo with soft priorities is {au[1].verdict}; pink is "
            f"{au[2].verdict}."
        )
    return out


def render_html(sections: Sequence[Section], doc: dict, *, seconds: float | None = None) -> str:
    """The self-contained report page (inline CSS and base64 PNG plots, no external link)."""
    esc = html.escape
    verdicts = [v for s in sections for v in s.verdicts]
    archs: list[str] = []
    for v in verdicts:
        if v.architecture not in archs:
            archs.append(v.architecture)
    scen = [s for s in sections]
    by = {(v.architecture, v.scenario): v for v in verdicts}
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>manikin passivity report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>Passivity report — manikin_m50</h1>",
        "<p class='meta'>",
        esc(doc["generator"]),
        f" · seed {doc['seed']} · {doc['n_configurations']} random configurations",
        " · quick mode" if doc["quick"] else "",
        f" · computed in {seconds:.1f} s" if seconds is not None else "",
        "</p>",
        "<p>This report checks numerically, on the bundled 50th-percentile male manikin, which "
        "whole-body control architectures are <b>passive</b> at their external ports (paper "
        "eq. 3: ∫₀ᵗ Σ W_iᵀV_i dt ≥ −β² for every input) and which can <b>create energy</b>: "
        "prioritised projections (eqs. 2, 4), internal potentials projected into a task's null "
        "space (eqs. 7–8) and their remedies, and the virtual-mechanism guides. A verdict "
        "<i>not passive</i> always comes with a counterexample that was checked "
        "independently.</p>",
        "<h2>Model and parameters</h2><ul>",
        "<li>Model: <code>manikin_m50</code> (generated anthropometric manikin, planar base "
        f"x, y, θ; {doc.get('nv') or '?'} DOF), loaded with "
        "<code>load_model('manikin_m50')</code>.</li>",
        f"<li>Plant: first order, <code>B_a v = Γ</code> (eq. 1), {esc(doc['plant']['B_a'])}.</li>",
        "<li>Jacobians in LOCAL_WORLD_ALIGNED; prioritised projector: B_a-consistent "
        "(dynamic), exact (damping 0).</li>",
        f"<li>Seed {doc['seed']}: configuration k is "
        "<code>model.random_configuration(seed + k)</code> (inside the joint limits).</li>",
        "<li>Observer: rectangle rule (exact for the explicit Euler runs), tolerance tied to "
        "the quadrature error.</li></ul>",
        "<h2>Summary of verdicts</h2>",
        "<p class='legend'><span style='background:#d7f2d7'>passive</span>"
        "<span style='background:#f7d4d4'>NOT passive (counterexample)</span>"
        "<span style='background:#eee'>n/a: not available</span> ✓ = the expected "
        "verdict (paper / theory); hover a cell for its one-line explanation.</p>",
        "<table><tr><th>architecture</th>",
    ]
    for s in scen:
        parts.append(f"<th>{esc(s.title.split('. ', 1)[-1].split(':')[0])}</th>")
    parts.append("</tr>")
    for a in archs:
        parts.append(f"<tr><th>{esc(a)}</th>")
        for s in scen:
            parts.append(_cell(by.get((a, s.key))))
        parts.append("</tr>")
    parts.append("</table>")
    n_unexp = sum(1 for v in verdicts if v.as_expected is False)
    n_na = sum(1 for v in verdicts if v.verdict == NOT_AVAILABLE)
    parts.append(
        f"<p>{len(verdicts)} verdicts; {n_unexp} differ from the expected one; {n_na} not "
        "available. Every verdict is also in <code>verdicts.json</code> with its numbers.</p>"
    )
    parts.append(
        "<p class='meta'>What a verdict means: "
        + "; ".join(f"<b>{esc(k)}</b> — {esc(v)}" for k, v in _MEANING.items())
        + ".</p>"
    )
    parts.append(
        "<p><b>Sections:</b> "
        + " · ".join(f"<a href='#{esc(s.key)}'>{esc(s.title)}</a>" for s in sections)
        + "</p>"
    )
    findings = _key_findings(by)
    if findings:
        parts.append("<h3>Key findings</h3><ul>")
        parts += [f"<li>{esc(f)}</li>" for f in findings]
        parts.append("</ul>")
    for s in sections:
        parts.append(f"<h2 id='{esc(s.key)}'>{esc(s.title)}</h2>")
        for ptxt in s.paragraphs:
            parts.append(f"<p>{esc(ptxt)}</p>")
        for fig in s.figures:
            b64 = base64.b64encode(fig.png).decode("ascii")
            parts.append(
                f"<figure><img alt='{esc(fig.caption, quote=True)}' "
                f"src='data:image/png;base64,{b64}'><figcaption>{esc(fig.caption)}"
                "</figcaption></figure>"
            )
        for t in s.tables:
            parts.append(f"<table><caption>{esc(t.caption)}</caption><tr>")
            parts += [f"<th>{esc(h)}</th>" for h in t.header]
            parts.append("</tr>")
            for row in t.rows:
                parts.append("<tr>" + "".join(f"<td>{esc(_fmt(c))}</td>" for c in row) + "</tr>")
            parts.append("</table>")
        if s.verdicts:
            parts.append(
                "<table><tr><th>architecture</th><th>verdict</th><th>min observer (J)</th>"
                "<th>β² (J)</th><th>min eig</th><th>energy / cycle (J)</th>"
                "<th>what it means</th></tr>"
            )
            for v in s.verdicts:
                parts.append(
                    f"<tr><td>{esc(v.architecture)}</td>{_cell(v)}"
                    f"<td class='num'>{_fmt(v.min_observer)}</td>"
                    f"<td class='num'>{_fmt(v.beta2)}</td>"
                    f"<td class='num'>{_fmt(v.min_eig)}</td>"
                    f"<td class='num'>{_fmt(v.energy_per_cycle)}</td>"
                    f"<td>{esc(v.meaning)}</td></tr>"
                )
            parts.append("</table>")
        parts.append(f"<p class='meta'>({s.seconds:.1f} s)</p>")
    parts.append("</body></html>\n")
    return "".join(parts)
