"""The velocity QP of the constraint stage, and the object that carries its solution.

The problem solved here is

.. math::

    \\min_v \\; \\tfrac12 (v - v_f)^\\top B (v - v_f) \\quad \\text{s.t.} \\quad J v \\ge b ,

with ``B`` (nv × nv) symmetric positive (semi-)definite, ``J`` (m × nv) and ``b`` (m,).  Its KKT
conditions are the linear complementarity problem

.. math::

    B v = B v_f + J^\\top \\lambda, \\qquad 0 \\le \\lambda \\perp J v - b \\ge 0 ,

so the multipliers ``λ`` of the inequalities are the constraint forces (units of ``B v``: N·m
or N when B is a damping).  The constraint stage (:mod:`manikin.constraints.stage`) passes
``b = −φ/h`` (signed distances φ over the step h), making ``J v − b = J v + φ/h``; every residual
reported below is therefore the one of the LCP ``0 ≤ λ ⟂ J_c v + φ/h ≥ 0``.

Solvers
-------
``"proxsuite"`` (default) keeps persistent ``proxsuite.proxqp.dense.QP`` objects alive between
calls and warm-starts them with ``WARM_START_WITH_PREVIOUS_RESULT``; ``qpsolvers.solve_problem(...,
solver="proxqp")`` instead builds a new object and starts cold at every call (≈ 5× slower here).
Two equivalent formulations (``formulation=``):

* ``"dual"`` (default): with ``B = L Lᵀ`` and the Delassus matrix ``W = J B⁻¹ Jᵀ``, the LCP is
  ``0 ≤ λ ⟂ W λ + (J v_f − b) ≥ 0``, the KKT system of the box QP
  ``min ½ λᵀWλ + λᵀ(J v_f − b) s.t. λ ≥ 0`` (m variables, bounds only); then
  ``v = v_f + B⁻¹Jᵀλ``.  One persistent object per row count m.  Falls back to the primal
  when B is not positive definite.
* ``"primal"``: the QP above (nv variables, m rows).  Rows are padded to a capacity that only
  grows: unused rows are ``0·v ≥ −∞`` dummies, so a change of the number of rows does not
  rebuild the solver, and rows with the same *key* keep their slot from one call to the next
  so that the warm start is meaningful.

Any solver of :data:`qpsolvers.available_solvers` can be selected by name instead (``"daqp"``,
``"osqp"``, ``"clarabel"``, ``"scs"``, ``"highs"``, ``"proxqp"``, ``"quadprog"`` when
installed); each is called with tight tolerances by default (see :data:`DEFAULT_SETTINGS`).

After any solver, when a residual (primal, dual or complementarity) exceeds
``polish_threshold``, an active-set *polish* solves the equality-constrained KKT system on the
detected active set and keeps the result if it is better (exact up to round-off when the active
set is right).

Then every answer is checked on the LCP itself, whatever the solver said: ``"optimal"`` only
when the primal (``J v ≥ b``), dual (``B(v − v_f) = Jᵀλ``, λ ≥ 0) and complementarity residuals
are below ``verify_tol``; otherwise ``"infeasible"`` only with a Farkas certificate checked
here (:func:`farkas_check`), and ``"undecided"``, ``"max_iter"`` or ``"error"`` with the reason
in ``extras["reason"]`` when the answer is no solution of a feasible set (qpsolvers' proxqp, for
one, says "primal infeasible" on some feasible sets whose rows must hold with equality).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from manikin.errors import InvalidInputError, SolverNotFoundError

#: Name of the built-in persistent proxsuite path.
PROXSUITE = "proxsuite"

#: Tight default settings passed to each qpsolvers backend (user settings override them).
DEFAULT_SETTINGS: dict[str, dict] = {
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 200_000},
    "clarabel": {"tol_feas": 1e-10, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10},
    "scs": {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 200_000},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "daqp": {},
    "quadprog": {},
    "highs": {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
}

#: Status strings of :class:`QPSolution` (see :meth:`VelocityQP.solve` for what each means).
STATUSES = ("optimal", "infeasible", "max_iter", "undecided", "error")

#: Each backend's own status words (as qpsolvers passes them on) → the claim they make in the
#: vocabulary of :data:`STATUSES`.  A claim is not the final status: :meth:`VelocityQP.solve`
#: checks "optimal" on the LCP and "infeasible" by a Farkas certificate.  "Almost"/"inaccurate"
#: words make the same claim as the exact ones (the check decides); "dual infeasible" (an
#: unbounded objective) cannot happen with B ⪰ 0 and is an error.
BACKEND_STATUS: dict[str, dict] = {
    "proxqp": {
        "PROXQP_SOLVED": "optimal",
        "PROXQP_MAX_ITER_REACHED": "max_iter",
        "PROXQP_PRIMAL_INFEASIBLE": "infeasible",
        "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE": "infeasible",
        "PROXQP_DUAL_INFEASIBLE": "error",
        "PROXQP_NOT_RUN": "error",
    },
    "osqp": {  # info.status_val (osqp 1.x SolverStatus)
        1: "optimal",  # OSQP_SOLVED
        2: "optimal",  # OSQP_SOLVED_INACCURATE
        3: "infeasible",  # OSQP_PRIMAL_INFEASIBLE
        4: "infeasible",  # OSQP_PRIMAL_INFEASIBLE_INACCURATE
        5: "error",  # OSQP_DUAL_INFEASIBLE
        6: "error",  # OSQP_DUAL_INFEASIBLE_INACCURATE
        7: "max_iter",  # OSQP_MAX_ITER_REACHED
        8: "max_iter",  # OSQP_TIME_LIMIT_REACHED
        9: "error",  # OSQP_NON_CVX
        10: "error",  # OSQP_SIGINT
        11: "error",  # OSQP_UNSOLVED
    },
    "clarabel": {  # str(result.status)
        "Solved": "optimal",
        "AlmostSolved": "optimal",
        "PrimalInfeasible": "infeasible",
        "AlmostPrimalInfeasible": "infeasible",
        "DualInfeasible": "error",
        "AlmostDualInfeasible": "error",
        "MaxIterations": "max_iter",
        "MaxTime": "max_iter",
        "NumericalError": "error",
        "InsufficientProgress": "error",
        "CallbackTerminated": "error",
        "Unsolved": "error",
    },
    "scs": {  # info["status_val"]
        1: "optimal",  # SOLVED
        2: "optimal",  # SOLVED_INACCURATE (also what a reached max_iters gives)
        -2: "infeasible",  # INFEASIBLE
        -7: "infeasible",  # INFEASIBLE_INACCURATE
        -1: "error",  # UNBOUNDED
        -6: "error",  # UNBOUNDED_INACCURATE
        -3: "error",  # INDETERMINATE
        -4: "error",  # FAILED
        -5: "error",  # SIGINT
        0: "error",  # UNFINISHED
    },
    # cvxpy's Problem.status words (the reference of the tests)
    "cvxpy": {
        "optimal": "optimal",
        "optimal_inaccurate": "optimal",
        "infeasible": "infeasible",
        "infeasible_inaccurate": "infeasible",
        "unbounded": "error",
        "unbounded_inaccurate": "error",
        "user_limit": "max_iter",
        "solver_error": "error",
    },
}


def backend_claim(name: str, sol: Any) -> tuple[str, str]:
    """(claim, backend word) of a qpsolvers ``Solution`` from backend ``name``.

    The word is read where qpsolvers stores it (:data:`BACKEND_STATUS`).  Backends for which
    qpsolvers keeps no status (daqp, highs, quadprog, …) only say ``found``: their claim is
    ``"optimal"`` or ``"error"`` and the LCP check / Farkas test of :meth:`VelocityQP.solve`
    decides.  An unknown word is an ``"error"`` claim.
    """
    extras = sol.extras if isinstance(getattr(sol, "extras", None), dict) else {}
    word: Any = None
    if name == "proxqp" and extras.get("info") is not None:
        word = str(extras["info"].status).rsplit(".", 1)[-1]
    elif name == "osqp" and extras.get("info") is not None:
        word = int(extras["info"].status_val)
    elif name == "clarabel" and extras.get("status") is not None:
        word = str(extras["status"]).rsplit(".", 1)[-1]
    elif name == "scs" and "status_val" in extras:
        word = int(extras["status_val"])
    if word is None:
        found = bool(getattr(sol, "found", False))
        return ("optimal" if found else "error"), ("found" if found else "not found")
    return BACKEND_STATUS[name].get(word, "error"), str(word)


@dataclass
class FarkasCheck:
    """Outcome of :func:`farkas_check` on ``J v ≥ b``.

    ``verdict``: ``"infeasible"`` (a verified certificate ``y``), ``"feasible"`` (the LP proves
    none exists with ``bᵀy > tol``) or ``"unknown"`` (the LP failed; ``message`` says how).
    ``value`` = ``bᵀy`` with ``Σy = 1`` (units of b), ``stationarity`` = ``‖Jᵀy‖∞``.
    """

    verdict: str
    y: np.ndarray | None
    value: float
    stationarity: float
    message: str


def farkas_check(J: np.ndarray, b: np.ndarray, *, tol: float = 1e-9) -> FarkasCheck:
    """Decide whether ``J v ≥ b`` is infeasible by a checked Farkas certificate.

    ``J v ≥ b`` has no solution iff some ``y ≥ 0`` has ``Jᵀy = 0`` and ``bᵀy > 0``.  The LP
    ``max bᵀy s.t. Jᵀy = 0, Σy = 1, y ≥ 0`` (HiGHS dual simplex: y is a vertex, so Jᵀy = 0
    holds to round-off) is solved and its answer re-checked here:
    infeasible when ``bᵀy > tol·max(1, ‖b‖∞)`` and ``‖Jᵀy‖∞ ≤ 1e-9·max(1, ‖J‖max)``;
    feasible when the LP has no point (Gordan: some v has J v > 0) or its optimum is
    ``≤ tol·max(1, ‖b‖∞)`` (then the rows are feasible, or infeasible by less than that).
    """
    from scipy.optimize import linprog

    J = np.asarray(J, float)
    b = np.asarray(b, float)
    m, nv = J.shape
    if m == 0:
        return FarkasCheck("feasible", None, 0.0, 0.0, "no rows")
    bscale = max(1.0, float(np.max(np.abs(b))))
    jscale = max(1.0, float(np.max(np.abs(J))))
    A_eq = np.vstack([J.T, np.ones((1, m))])
    b_eq = np.concatenate([np.zeros(nv), [1.0]])
    try:
        res = linprog(-b, A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs-ds")
    except Exception as exc:  # scipy/HiGHS failure: no verdict
        return FarkasCheck("unknown", None, np.nan, np.nan, f"Farkas LP raised {exc!r}")
    if res.status == 2:  # no y ≥ 0, Σy = 1 with Jᵀy = 0
        return FarkasCheck("feasible", None, -np.inf, np.nan, "Farkas LP infeasible (Gordan)")
    if res.status != 0 or res.x is None:
        return FarkasCheck(
            "unknown", None, np.nan, np.nan, f"Farkas LP status {res.status}: {res.message}"
        )
    y = np.maximum(np.asarray(res.x, float), 0.0)
    y /= y.sum()
    value = float(b @ y)
    stat = float(np.max(np.abs(J.T @ y)))
    if value <= tol * bscale:
        return FarkasCheck("feasible", None, value, stat, f"max bᵀy = {value:.3g} ≤ tol")
    if stat > 1e-9 * jscale:
        return FarkasCheck(
            "unknown", y, value, stat, f"Farkas LP vertex has ‖Jᵀy‖∞ = {stat:.3g} (not ≈ 0)"
        )
    return FarkasCheck("infeasible", y, value, stat, f"bᵀy = {value:.3g} > 0 with Jᵀy ≈ 0")


def _iteration_caps(max_iter: int, inner: int) -> tuple[int, int]:
    """(outer, inner) proxsuite caps whose product bounds the *total* iteration count.

    proxsuite's ``max_iter`` bounds the outer (BCL / proximal) loops only; each runs up to
    ``max_iter_in`` semi-smooth Newton steps and adds at most ``max_iter_in + 1`` to
    ``info.iter``.  With the defaults (max_iter_in = 1500) ``max_iter = 1000`` allowed 1.5 M
    steps; here ``outer · (inner + 1) ≤ max_iter``, so ``info.iter ≤ max_iter``.
    """
    inner = max(0, min(inner, max_iter - 1))
    return max(1, max_iter // (inner + 1)), inner


def available_solvers() -> list[str]:
    """Names accepted by :class:`VelocityQP`: ``"proxsuite"`` plus qpsolvers' installed backends."""
    import qpsolvers

    return [PROXSUITE] + sorted(qpsolvers.available_solvers)


def check_solver(name: str) -> str:
    """Return ``name`` if it is an installed solver, else raise :class:`SolverNotFoundError`."""
    names = available_solvers()
    if not isinstance(name, str) or name not in names:
        raise SolverNotFoundError(
            f"unknown or uninstalled QP solver {name!r}. Available here: {names}. "
            "Pick one of them, or pip-install the backend (e.g. `pip install quadprog`)."
        )
    return name


@dataclass
class QPSolution:
    """Solution of ``min ½(v−v_f)ᵀB(v−v_f) s.t. J v ≥ b`` (modelled on qpsolvers' Solution).

    Attributes
    ----------
    status:
        One of :data:`STATUSES`, after the checks of :meth:`VelocityQP.solve`:
        ``"optimal"`` (``(x, z)`` verified on the LCP), ``"infeasible"`` (verified Farkas
        certificate in ``extras["farkas_y"]``), ``"max_iter"`` (iteration cap reached, rows
        feasible), ``"undecided"`` (the backend's claim was refuted, or could not be checked)
        or ``"error"`` (the backend failed).  Unless optimal, ``extras["reason"]`` says why;
        ``extras["claim"]`` / ``extras["backend_status"]`` hold what the backend said.
    x:
        The velocity v (nv,).  Best available iterate when not optimal (may be v_f).
    z:
        Multipliers λ ≥ 0 of the rows ``J v ≥ b`` (m,), with ``B v = B v_f + Jᵀ λ``.
    active:
        Boolean mask (m,): rows holding with equality (slack ``J v − b ≤ active_tol``).
    primal_residual:
        ``‖max(0, b − J v)‖∞`` (m/s for the constraint stage).
    dual_residual:
        ``‖B(v − v_f) − Jᵀλ‖∞``.
    complementarity:
        ``‖min(λ, J v − b)‖∞``: zero exactly when ``0 ≤ λ ⟂ J v − b ≥ 0`` holds.
    iterations:
        Solver iterations (``-1`` when the backend does not report them).
    solve_time_s:
        Wall time of the whole call (set-up, solve, read-back, polish), in seconds.
    solver:
        Name of the solver used.
    polished:
        Whether the active-set polish replaced the solver's answer.
    """

    status: str
    x: np.ndarray
    z: np.ndarray
    active: np.ndarray
    primal_residual: float
    dual_residual: float
    complementarity: float
    iterations: int
    solve_time_s: float
    solver: str
    polished: bool = False
    extras: dict = field(default_factory=dict)

    @property
    def found(self) -> bool:
        """True when the status is ``"optimal"``."""
        return self.status == "optimal"


def residuals(
    B: np.ndarray, v_free: np.ndarray, J: np.ndarray, b: np.ndarray, v: np.ndarray, lam: np.ndarray
) -> tuple[float, float, float]:
    """(primal, dual, complementarity) residuals of ``(v, λ)`` for the LCP ⇔ QP pair above."""
    r = B @ (v - v_free)
    if J.shape[0] == 0:
        return 0.0, float(np.abs(r).max()), 0.0
    s = J @ v - b
    r -= J.T @ lam
    primal = max(0.0, -float(s.min()))
    comp = float(np.abs(np.minimum(lam, s)).max())
    return primal, float(np.abs(r).max()), comp


def _residuals_s(
    B: np.ndarray, v_free: np.ndarray, J: np.ndarray, s: np.ndarray, v: np.ndarray, lam: np.ndarray
) -> tuple[float, float, float]:
    """:func:`residuals` with the slack ``s = J v − b`` already computed."""
    r = B @ (v - v_free)
    if J.shape[0] == 0:
        return 0.0, float(np.abs(r).max()), 0.0
    r -= J.T @ lam
    primal = max(0.0, -float(s.min()))
    comp = float(np.abs(np.minimum(lam, s)).max())
    return primal, float(np.abs(r).max()), comp


def _polish(
    B: np.ndarray,
    v_free: np.ndarray,
    J: np.ndarray,
    b: np.ndarray,
    v: np.ndarray,
    lam: np.ndarray,
    tol: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Solve the KKT system on the active set guessed from ``(v, λ)``.

    Active set A = {k : λ_k > tol or J_k v − b_k < tol}; then
    ``[[B, J_Aᵀ], [J_A, 0]] [v; −λ_A] = [B v_f; b_A]`` (least squares when singular).
    """
    nv = B.shape[0]
    s = J @ v - b
    A = (lam > tol) | (s < tol)
    if not np.any(A):
        return v_free.copy(), np.zeros_like(lam)
    JA = J[A]
    na = JA.shape[0]
    K = np.zeros((nv + na, nv + na))
    K[:nv, :nv] = B
    K[:nv, nv:] = JA.T
    K[nv:, :nv] = JA
    rhs = np.concatenate([B @ v_free, b[A]])
    try:
        sol = np.linalg.solve(K, rhs)
        if not np.all(np.isfinite(sol)):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    v_new = sol[:nv]
    lam_new = np.zeros_like(lam)
    lam_new[A] = -sol[nv:]
    return v_new, lam_new


class VelocityQP:
    """Persistent solver of ``min ½(v−v_f)ᵀB(v−v_f) s.t. J v ≥ b`` (see module docstring).

    Parameters
    ----------
    nv:
        Dimension of v.
    solver:
        ``"proxsuite"`` (persistent, warm-started) or any name of ``qpsolvers.available_solvers``.
    eps_abs:
        Absolute tolerance of the proxsuite path (1e-10 keeps complementarity ≲ 1e-10).
    max_iter:
        Cap on the total (inner, semi-smooth Newton) iterations of the proxsuite path, the
        ``iterations`` reported: ``max_iter // 20`` outer loops of ≤ 19 inner steps (primal;
        dual: ``min(100, max_iter // 21)`` of ≤ 20).  proxsuite 0.8 does not detect primal
        infeasibility on these problems: an infeasible set ends at this cap, and is then
        reported ``"infeasible"`` by the Farkas test of :meth:`solve`.
    warm_start:
        proxsuite path: warm-start from the previous result (``False``: cold start each call,
        ``NO_INITIAL_GUESS``).
    polish:
        Run the active-set polish when a residual (primal, dual, complementarity) exceeds
        ``polish_threshold``.
    settings:
        Extra keyword settings for the qpsolvers backend (override :data:`DEFAULT_SETTINGS`).
    formulation:
        proxsuite path: ``"dual"`` (default; box QP in λ with the Delassus matrix, one object
        per row count) or ``"primal"`` (QP in v, padded rows); see the module docstring.
    guess_active_set:
        Dual path, with ``warm_start``: first try the previous call's active set (by row key
        when given) with one small Cholesky solve; keep it when it satisfies the LCP to
        ``polish_threshold``, else run the QP.  ``iterations`` is 0 and
        ``extras["active_set_guess"]`` True when it did.
    verify_tol:
        Every answer is checked on the LCP: it is ``"optimal"`` only when the primal, dual and
        complementarity residuals are all ``≤ verify_tol · max(1, ‖b‖∞, ‖B v_f‖∞)``, whatever
        the backend said (see :meth:`solve`).
    dense_backend:
        proxsuite factorisation: ``"auto"`` (proxsuite's choice), ``"primal"`` (PrimalLDLT,
        an nv × nv factorisation) or ``"primal_dual"`` (PrimalDualLDLT, (nv + m) square).
    """

    def __init__(
        self,
        nv: int,
        *,
        solver: str = PROXSUITE,
        eps_abs: float = 1e-10,
        max_iter: int = 1000,
        warm_start: bool = True,
        polish: bool = True,
        polish_threshold: float = 1e-9,
        active_tol: float = 1e-8,
        settings: dict | None = None,
        dense_backend: str = "auto",
        formulation: str = "dual",
        guess_active_set: bool = True,
        verify_tol: float = 1e-7,
    ) -> None:
        self.guess_active_set = bool(guess_active_set) and bool(warm_start)
        self._last_active: tuple | None = None
        if formulation not in ("primal", "dual"):
            raise InvalidInputError(f"formulation must be 'primal' or 'dual', got {formulation!r}.")
        self.formulation = formulation
        if dense_backend not in ("auto", "primal", "primal_dual"):
            raise InvalidInputError(
                f"dense_backend must be 'auto', 'primal' or 'primal_dual', got {dense_backend!r}."
            )
        self.dense_backend = dense_backend
        if not isinstance(nv, int | np.integer) or nv < 1:
            raise InvalidInputError(f"nv must be a positive integer, got {nv!r}.")
        self.nv = int(nv)
        self.solver = check_solver(solver)
        for key, val in (
            ("eps_abs", eps_abs),
            ("polish_threshold", polish_threshold),
            ("active_tol", active_tol),
            ("verify_tol", verify_tol),
        ):
            if not (isinstance(val, int | float | np.number) and np.isfinite(val) and val > 0):
                raise InvalidInputError(f"{key} must be a finite number > 0, got {val!r}.")
        if not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise InvalidInputError(f"max_iter must be a positive integer, got {max_iter!r}.")
        self.eps_abs = float(eps_abs)
        self.max_iter = int(max_iter)
        self.warm_start = bool(warm_start)
        self.polish = bool(polish)
        self.polish_threshold = float(polish_threshold)
        self.active_tol = float(active_tol)
        self.verify_tol = float(verify_tol)
        self.settings = dict(settings or {})
        self._qp = None  # proxsuite object (primal formulation)
        self._dual_qps: dict[int, Any] = {}  # proxsuite objects of the dual, by row count
        self._cap = 0
        self._slots: dict[Hashable, int] = {}
        self.n_rebuilds = 0

    def reset(self) -> None:
        """Forget every warm-start state (solver objects, slots, last active set)."""
        self._qp = None
        self._dual_qps.clear()
        self._cap = 0
        self._slots = {}
        self._last_active = None

    # -- proxsuite persistent path -----------------------------------------------------------
    def _build(self, cap: int) -> None:
        from proxsuite import proxqp

        backends = {
            "auto": proxqp.dense.DenseBackend.Automatic,
            "primal": proxqp.dense.DenseBackend.PrimalLDLT,
            "primal_dual": proxqp.dense.DenseBackend.PrimalDualLDLT,
        }
        qp = proxqp.dense.QP(self.nv, 0, cap, dense_backend=backends[self.dense_backend])
        st = qp.settings
        st.eps_abs = self.eps_abs
        st.eps_rel = 0.0
        # proxsuite's max_iter bounds the outer loops only (each up to max_iter_in = 1500 Newton
        # steps: 200 k steps, 5 s, on a 20-row infeasible set); bound the total instead
        st.max_iter, st.max_iter_in = _iteration_caps(self.max_iter, 19)
        st.verbose = False
        st.initial_guess = (
            proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if self.warm_start
            else proxqp.InitialGuess.NO_INITIAL_GUESS
        )
        self._qp = qp
        self._cap = cap
        self._slots = {}
        self._upper = np.full(cap, np.inf)
        self._status_map = {
            proxqp.QPSolverOutput.PROXQP_SOLVED: "optimal",
            proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: "max_iter",
            proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: "infeasible",
            proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "infeasible",
        }
        self.n_rebuilds += 1

    def _assign_slots(self, keys: Sequence[Hashable] | None, m: int) -> np.ndarray:
        """Slot index of each row; rows keep the slot their key had at the previous call."""
        if keys is None or len(set(keys)) != m:
            self._slots = {k: k for k in range(m)}
            return np.arange(m)
        old = self._slots
        slots = np.full(m, -1)
        used = set()
        for i, k in enumerate(keys):
            s = old.get(k)
            if s is not None and s < self._cap and s not in used:
                slots[i] = s
                used.add(s)
        free = (s for s in range(self._cap) if s not in used)
        for i in np.flatnonzero(slots < 0):
            slots[i] = next(free)
        self._slots = {k: int(s) for k, s in zip(keys, slots, strict=True)}
        return slots

    def _solve_proxsuite(
        self, B: np.ndarray, v_free: np.ndarray, J: np.ndarray, b: np.ndarray, keys
    ) -> tuple[str, np.ndarray, np.ndarray, int, dict]:
        m = J.shape[0]
        fresh = False
        if self._qp is None or m > self._cap:
            self._build(max(8, 2 * self._cap, m))
            fresh = True
        slots = self._assign_slots(keys, m)
        cap = self._cap
        if m == cap and keys is None:
            C, lo = J, b
        else:
            C = np.zeros((cap, self.nv))
            lo = np.full(cap, -np.inf)
            C[slots] = J
            lo[slots] = b
        up = self._upper
        g = -(B @ v_free)
        qp = self._qp
        if fresh:
            qp.init(B, g, None, None, C, lo, up)
        else:
            qp.update(B, g, None, None, C, lo, up)
        qp.solve()  # always solve right after init (proxsuite 0.8 segfault otherwise)
        res = qp.results
        status = self._status_map.get(res.info.status, "error")
        x = np.array(res.x, dtype=float)
        lam = np.maximum(-np.asarray(res.z)[slots], 0.0)
        extras = {
            "pri_res": res.info.pri_res,
            "dua_res": res.info.dua_res,
            "rebuilt": fresh,
            "backend_status": str(res.info.status).rsplit(".", 1)[-1],
        }
        if status != "optimal":  # do not warm-start the next call from a failed iterate
            self._qp = None
        return status, x, lam, int(res.info.iter), extras

    def _solve_proxsuite_dual(
        self,
        B: np.ndarray,
        v_free: np.ndarray,
        J: np.ndarray,
        b: np.ndarray,
        keys=None,
        factor: tuple | None = None,
    ) -> tuple[str, np.ndarray, np.ndarray, int, dict] | None:
        """The same LCP through its dual QP in λ (``None`` when B is not positive definite).

        With ``B = L Lᵀ`` (Cholesky) and ``W = J B⁻¹ Jᵀ = (L⁻¹Jᵀ)ᵀ(L⁻¹Jᵀ)`` (the Delassus
        matrix), eliminating ``v = v_f + B⁻¹Jᵀλ`` turns the LCP into
        ``0 ≤ λ ⟂ W λ + (J v_f − b) ≥ 0``: the KKT conditions of the box QP
        ``min ½ λᵀWλ + λᵀ(J v_f − b) s.t. λ ≥ 0`` (m variables instead of nv variables and
        m general rows).  One persistent proxsuite object is kept per row count m.
        """

        m = J.shape[0]
        kind = factor[0] if factor is not None else None
        if kind == "tree":  # compiled: factor, X = B⁻¹Jᵀ, W, c and the guess in one call
            from manikin._kernels import step as _kernels

            nv = self.nv
            guess = self._guess_mask(keys, m) if self.guess_active_set else None
            if guess is None:
                guess = np.zeros(m, dtype=bool)
            X = np.empty((nv, m))
            W = np.empty((m, m))
            c = np.empty(m)
            lam = np.zeros(m)
            x = np.empty(nv)
            s = np.empty(m)
            res = np.zeros(3)
            st = _kernels.dual_guess(
                B, *factor[1:6], J, v_free, b, guess, self.polish_threshold,
                X, W, c, lam, x, s, res,
            )  # fmt: skip
            if st == 2:
                return None
            if st == 0:
                self._remember_active(lam, keys, m)
                return "optimal", x, lam, 0, {"active_set_guess": True, "_s": s, "_res": res}
        else:
            from scipy.linalg.lapack import dpotrf, dtrtri

            # L⁻¹ by dtrtri and products by gemm: OpenBLAS' multi-right-hand-side dtrsm
            # (dtrtrs, dpotrs) wakes its thread pool even for 5 × 3 matrices, which costs
            # 10–20 ms on a loaded machine; dtrtri + small gemm stay single-threaded.
            if kind == "upper":  # the caller's B = Uᵀ U: B⁻¹ = U⁻¹ U⁻ᵀ
                Ui, info = dtrtri(factor[1], lower=0)
                if info != 0:
                    return None
                Ui = np.triu(Ui)  # dpotrf(clean=0) and dtrtri leave the lower part as it was
                Y = Ui.T @ J.T  # U⁻ᵀ Jᵀ
                X = Ui @ Y
            else:
                L, info = dpotrf(B, lower=1, clean=1)
                if info != 0:
                    return None
                Li, info = dtrtri(L, lower=1)
                if info != 0:
                    return None
                Y = Li @ J.T
                X = Li.T @ Y
            W = Y.T @ Y
            c = J @ v_free - b
            if self.guess_active_set:
                guess = self._try_active_set(W, c, keys, m)
                if guess is not None:
                    lam = guess
                    x = v_free + X @ lam
                    self._remember_active(lam, keys, m)
                    return "optimal", x, lam, 0, {"active_set_guess": True}
        qp, fresh = self._dual_qp(m, W, c)
        qp.solve()  # always solve right after init (proxsuite 0.8 segfault otherwise)
        res = qp.results
        status = _dual_status(res.info.status)
        lam = np.maximum(np.asarray(res.x, dtype=float), 0.0)
        if status == "optimal" and self.polish:
            lam = self._polish_dual(W, c, lam, m)
        x = v_free + X @ lam  # v_f + B⁻¹Jᵀλ
        extras = {
            "pri_res": res.info.pri_res,
            "dua_res": res.info.dua_res,
            "rebuilt": fresh,
            "backend_status": "dual " + str(res.info.status).rsplit(".", 1)[-1],
        }
        if status != "optimal":
            self._dual_qps.pop(m, None)
            self._last_active = None
        else:
            self._remember_active(lam, keys, m)
        return status, x, lam, int(res.info.iter), extras

    def _dual_qp(self, m: int, W: np.ndarray, c: np.ndarray):
        """The persistent proxsuite box QP for m rows, built (fresh=True) or updated with
        (W, c) and the bounds 0 ≤ λ < ∞; returns (qp, fresh)."""
        from proxsuite import proxqp

        lo, hi = np.zeros(m), np.full(m, np.inf)
        qp = self._dual_qps.get(m)
        if qp is None:
            if len(self._dual_qps) >= 32:  # keep the cache small
                self._dual_qps.pop(next(iter(self._dual_qps)))
            qp = proxqp.dense.QP(m, 0, 0, box_constraints=True)
            st = qp.settings
            # Martinez-style μ updates instead of BCL: on these warm-started box QPs about
            # 2 iterations instead of 5, and a smaller final complementarity residual
            st.bcl_update = False
            st.eps_abs = self.eps_abs
            st.eps_rel = 0.0
            # an infeasible primal makes this dual unbounded, which proxsuite 0.8 does not
            # detect: bound the inner iterations too (≈ 2–20 are needed when feasible), so
            # that the total stays ≤ max_iter
            outer, st.max_iter_in = _iteration_caps(self.max_iter, 20)
            st.max_iter = min(outer, 100)
            st.verbose = False
            st.initial_guess = (
                proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
                if self.warm_start
                else proxqp.InitialGuess.NO_INITIAL_GUESS
            )
            qp.init(W, c, None, None, None, None, None, lo, hi)
            self._dual_qps[m] = qp
            self.n_rebuilds += 1
            fresh = True
        else:
            qp.update(W, c, None, None, None, None, None, lo, hi)
            fresh = False
        return qp, fresh

    def _polish_dual(self, W: np.ndarray, c: np.ndarray, lam: np.ndarray, m: int) -> np.ndarray:
        """λ re-solved exactly on the active set proxsuite found (or proxsuite's λ when that
        exact answer is not available)."""
        # proxsuite 0.8's answer to the same (W, c) varies in its last digits from one QP
        # object to the next (it depends on the heap state, not only on the inputs), so a
        # task rerun with its seed gave other bits.  Re-solve exactly on the active set it
        # found (W_AA λ_A = −c_A, LAPACK): the same inputs now give the same λ.
        A = lam > self.active_tol
        if A.any():
            exact = self._exact_on(W, c, A)
        else:  # λ = 0 exactly when the free step already satisfies every row
            exact = np.zeros(m) if c.min() >= -self.polish_threshold else None
        if exact is not None:
            lam = exact
        return lam

    # -- active-set guess (dual path) ---------------------------------------------------------
    def _remember_active(self, lam: np.ndarray, keys, m: int) -> None:
        act = lam > self.active_tol
        if keys is not None and len(keys) == m:
            self._last_active = ("keys", {k for k, a in zip(keys, act, strict=True) if a})
        else:
            self._last_active = ("mask", act.copy())

    def _guess_mask(self, keys, m: int) -> np.ndarray | None:
        """The previous call's active set as a mask over the current rows (None: no guess)."""
        last = self._last_active
        if last is None:
            return None
        kind, val = last
        if kind == "keys":
            if keys is None or len(keys) != m:
                return None
            return np.fromiter((k in val for k in keys), dtype=bool, count=m)
        if val.shape != (m,):
            return None
        return val

    def _try_active_set(self, W: np.ndarray, c: np.ndarray, keys, m: int) -> np.ndarray | None:
        """λ from the previous step's active set A, if it still solves the LCP exactly.

        Solves ``W_AA λ_A = −c_A`` and accepts when ``λ_A ≥ 0`` and ``W λ + c ≥ 0`` (to
        ``polish_threshold``).  Along a smooth motion the active set rarely changes, so most
        steps need no QP iteration at all; otherwise the QP runs as usual.
        """
        A = self._guess_mask(keys, m)
        if A is None:
            return None
        return self._exact_on(W, c, A)

    def _exact_on(self, W: np.ndarray, c: np.ndarray, A: np.ndarray) -> np.ndarray | None:
        """λ with support A solving ``W_AA λ_A = −c_A`` (Cholesky), if it satisfies the LCP
        ``λ ≥ 0, W λ + c ≥ 0`` to ``polish_threshold``; else None."""
        m = c.shape[0]
        idx = np.flatnonzero(A)
        if idx.size == 0:
            return None  # the fast path of the caller covers the empty set
        from scipy.linalg.lapack import dposv

        _, lam_A, info = dposv(W[idx][:, idx], -c[idx], lower=1)
        if info != 0:  # W_AA singular (dependent active rows): λ not unique, let the QP decide
            return None
        tol = self.polish_threshold
        if not (np.isfinite(lam_A).all() and lam_A.min() >= -tol):
            return None
        lam = np.zeros(m)
        lam[idx] = np.maximum(lam_A, 0.0)
        if (W @ lam + c).min() < -tol:
            return None
        return lam

    # -- qpsolvers path -------------------------------------------------------------------------
    def _solve_qpsolvers(
        self, B: np.ndarray, v_free: np.ndarray, J: np.ndarray, b: np.ndarray
    ) -> tuple[str, np.ndarray, np.ndarray, int, dict]:
        import qpsolvers

        name = self.solver
        kw = {**DEFAULT_SETTINGS.get(name, {}), **self.settings}
        P, G = B, -J
        if name not in qpsolvers.dense_solvers:
            import scipy.sparse as sp

            P, G = sp.csc_matrix(B), sp.csc_matrix(-J)
        problem = qpsolvers.Problem(P, -(B @ v_free), G, -b)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(problem, solver=name, **kw)
        except Exception as exc:  # backend crash (or, for quadprog, an infeasible set): report
            extras = {"exception": repr(exc), "backend_status": "exception"}
            return "error", v_free.copy(), np.zeros(J.shape[0]), -1, extras
        extras = dict(sol.extras) if isinstance(sol.extras, dict) else {}
        iters = _iterations(extras)
        claim, word = backend_claim(name, sol)
        extras["backend_status"] = word
        x = sol.x if sol.x is not None and np.all(np.isfinite(sol.x)) else None
        z = sol.z if sol.z is not None and np.all(np.isfinite(sol.z)) else None
        if x is None:
            x = v_free.copy()
            if claim == "optimal":
                claim, extras["reason"] = (
                    "error",
                    f"{name} said {word!r} but returned a non-finite x",
                )
        if z is None or np.shape(z) != (J.shape[0],):
            z = np.zeros(J.shape[0])
        return claim, np.asarray(x, float), np.maximum(np.asarray(z, float), 0.0), iters, extras

    # -- the check of every answer -----------------------------------------------------------
    def _verify(
        self,
        claim: str,
        worst: float,
        B: np.ndarray,
        v_free: np.ndarray,
        J: np.ndarray,
        b: np.ndarray,
        extras: dict,
    ) -> str:
        """Final status from the backend's ``claim`` and the LCP residual ``worst``.

        * residual ``≤ verify_tol · max(1, ‖b‖∞, ‖B v_f‖∞)``: ``"optimal"``, whatever the claim
          (``(v, λ)`` solves the LCP, so the rows are feasible and v is the unique optimum);
        * otherwise the answer is not a solution, and :func:`farkas_check` decides:
          ``"infeasible"`` with a verified certificate (``extras["farkas_y"]``); if the rows
          are feasible, ``"max_iter"`` / ``"error"`` when the backend said so, else
          ``"undecided"`` (it claimed optimal or infeasible, wrongly); ``"undecided"`` too when
          the LP fails.  ``extras["reason"]`` says which.
        """
        extras["claim"] = claim
        word = extras.get("backend_status", claim)
        first = extras.pop("reason", None)  # what went wrong before the check (kept in front)
        status = self._check_claim(claim, word, worst, B, v_free, J, b, extras)
        if first is not None:
            extras["reason"] = f"{first}; {extras['reason']}" if "reason" in extras else first
        return status

    def _check_claim(self, claim, word, worst, B, v_free, J, b, extras) -> str:
        """The body of :meth:`_verify` (sets ``extras["reason"]`` unless verified optimal)."""
        m = J.shape[0]
        scale = max(1.0, float(np.max(np.abs(b), initial=0.0)))
        scale = max(scale, float(np.max(np.abs(B @ v_free))))
        tol = self.verify_tol * scale
        if m == 0 or worst <= tol:
            if claim != "optimal":
                extras["reason"] = (
                    f"{self.solver} said {word!r}, but (v, λ) satisfy the LCP to {worst:.3g} "
                    f"(≤ {tol:.3g}): a verified solution"
                )
            return "optimal"
        if claim == "optimal":  # a wrong optimum must not be warm-started from
            self._qp = None
            self._dual_qps.clear()
            self._last_active = None
        fc = farkas_check(J, b)
        extras["farkas"] = fc.message
        said = (
            f"{self.solver} said {word!r}; its answer leaves an LCP residual {worst:.3g} "
            f"> {tol:.3g}"
        )
        if fc.verdict == "infeasible":
            extras["farkas_y"] = fc.y
            extras["reason"] = (
                f"J v ≥ b is infeasible: Farkas certificate y ≥ 0, Σy = 1, ‖Jᵀy‖∞ = "
                f"{fc.stationarity:.2g}, bᵀy = {fc.value:.3g} > 0"
                + ("" if claim == "infeasible" else f" ({said})")
            )
            return "infeasible"
        if fc.verdict == "feasible":
            extras["reason"] = f"{said}, and J v ≥ b is feasible ({fc.message}): no solution found"
            return claim if claim in ("max_iter", "error") else "undecided"
        extras["reason"] = f"{said}; the Farkas test could not decide ({fc.message})"
        return "error" if claim == "error" else "undecided"

    # -- public ---------------------------------------------------------------------------------
    def solve(
        self,
        B: np.ndarray,
        v_free: np.ndarray,
        J: np.ndarray,
        b: np.ndarray,
        keys: Sequence[Hashable] | None = None,
        *,
        factor: tuple | None = None,
    ) -> QPSolution:
        """Solve ``min ½(v−v_f)ᵀB(v−v_f) s.t. J v ≥ b``; see :class:`QPSolution`.

        ``keys`` (optional, one hashable per row, e.g. the constraint names) keep a row in the
        same proxsuite slot between calls so the warm start starts from its previous multiplier.
        Inputs are assumed validated (finite, right shapes, B symmetric); see
        :func:`solve_lcp_qp` for the checked entry point.

        ``factor`` (dual proxsuite path; from :class:`manikin.sim.simulation.ControlStep`, which has
        just factored B): ``("upper", U)`` with ``B = UᵀU`` (LAPACK dpotrf, upper) skips the
        factorisation; ``("tree", parents, nvsub, U, D, have)`` (numba installed): B = U D Uᵀ
        with the kinematic tree's sparsity (already in U, D when ``have``, else factored into
        them), and the active-set guess runs in one compiled call (``parents``/``nvsub``:
        Pinocchio's ``parents_fromRow`` / ``nvSubtree_fromRow``, or the chain ``j − 1`` /
        ``nv − j`` for a dense B).

        The status is checked, not passed on (see :meth:`_verify`): the backend's word is only
        a claim (``extras["claim"]``, mapped by :data:`BACKEND_STATUS`), and the result is
        ``"optimal"`` iff the residuals are ``≤ verify_tol · max(1, ‖b‖∞, ‖B v_f‖∞)``,
        ``"infeasible"`` iff :func:`farkas_check` verifies a certificate.
        """
        t0 = time.perf_counter()
        m = J.shape[0]
        if v_free.shape != (self.nv,) or J.shape[1:] != (self.nv,):
            raise InvalidInputError(
                f"this VelocityQP was built for nv = {self.nv}; got v_free {v_free.shape} and J "
                f"{J.shape}. Build one VelocityQP per model."
            )
        if m == 0:
            x = np.array(v_free, dtype=float)
            lam = np.zeros(0)
            status, iters, extras = "optimal", 0, {}
        elif self.solver == PROXSUITE:
            out = None
            if self.formulation == "dual":
                out = self._solve_proxsuite_dual(B, v_free, J, b, keys, factor)
            if out is None:  # primal asked for, or B not positive definite
                out = self._solve_proxsuite(B, v_free, J, b, keys)
            status, x, lam, iters, extras = out
        else:
            status, x, lam, iters, extras = self._solve_qpsolvers(B, v_free, J, b)
        pre = extras.pop("_res", None)
        if pre is not None:  # computed with the guess (compiled path): s = J x − b and residuals
            s = extras.pop("_s")
            pr, dr, comp = float(pre[0]), float(pre[1]), float(pre[2])
        else:
            s = J @ x - b if m else np.zeros(0)
            pr, dr, comp = _residuals_s(B, v_free, J, s, x, lam)
        worst = max(pr, dr, comp)
        if pr != pr or dr != dr or comp != comp:  # NaN (Python's max would hide it)
            extras.setdefault("reason", f"{self.solver} returned a non-finite iterate")
            status = "error" if status == "optimal" else status
            x, lam = np.array(v_free, dtype=float), np.zeros(m)
            s = J @ x - b if m else np.zeros(0)
            pr, dr, comp = _residuals_s(B, v_free, J, s, x, lam)
            worst = max(pr, dr, comp)
        polished = False
        if self.polish and m > 0 and worst > self.polish_threshold:
            out = _polish(B, v_free, J, b, x, lam, tol=max(self.active_tol, 1e3 * comp))
            if out is not None and np.all(np.isfinite(out[0])):
                pr2, dr2, comp2 = residuals(B, v_free, J, b, *out)
                if max(pr2, dr2, comp2) < worst:
                    x, lam = out
                    pr, dr, comp = pr2, dr2, comp2
                    worst = max(pr, dr, comp)
                    polished = True
                    s = J @ x - b
        if worst > self.verify_tol or status != "optimal":
            status = self._verify(status, worst, B, v_free, J, b, extras)
        active = s <= self.active_tol
        return QPSolution(
            status=status,
            x=x,
            z=lam,
            active=active,
            primal_residual=pr,
            dual_residual=dr,
            complementarity=comp,
            iterations=iters,
            solve_time_s=time.perf_counter() - t0,
            solver=self.solver,
            polished=polished,
            extras=extras,
        )


_DUAL_STATUS: dict = {}


def _dual_status(st) -> str:
    """Status string of a proxsuite result of the *dual* QP."""
    if not _DUAL_STATUS:
        from proxsuite import proxqp

        S = proxqp.QPSolverOutput
        _DUAL_STATUS.update(
            {
                S.PROXQP_SOLVED: "optimal",
                S.PROXQP_MAX_ITER_REACHED: "max_iter",
                # the box λ ≥ 0 is never empty: a "primal infeasible" dual is a solver error
                S.PROXQP_PRIMAL_INFEASIBLE: "error",
                S.PROXQP_DUAL_INFEASIBLE: "infeasible",  # unbounded dual: primal infeasible
                S.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: "error",
                S.PROXQP_NOT_RUN: "error",
            }
        )
    return _DUAL_STATUS.get(st, "error")


def _iterations(extras: dict) -> int:
    """Iteration count from a qpsolvers ``Solution.extras`` dict, ``-1`` when absent."""
    info = extras.get("info")
    for obj in (info, extras):
        if obj is None:
            continue
        for key in ("iter", "iterations", "iter_count", "num_iter"):
            val = obj.get(key) if isinstance(obj, dict) else getattr(obj, key, None)
            if isinstance(val, int | np.integer):
                return int(val)
    return -1


def check_qp_inputs(B, v_free, J, b) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate and convert the QP data; :class:`InvalidInputError` naming the expected shape.

    B must be (nv, nv) and symmetric to 1e-8 relative (it is then symmetrised exactly),
    v_free (nv,), J (m, nv), b (m,); all finite.
    """
    from manikin.errors import check_finite

    v_free = np.asarray(v_free, dtype=float)
    if v_free.ndim != 1 or v_free.size == 0:
        raise InvalidInputError(f"v_free has shape {v_free.shape}; expected (nv,) with nv ≥ 1.")
    nv = v_free.size
    B = np.asarray(B, dtype=float)
    if B.shape != (nv, nv):
        raise InvalidInputError(f"B has shape {B.shape}; expected ({nv}, {nv}) to match v_free.")
    J = np.asarray(J, dtype=float)
    if J.ndim == 1 and J.size == 0:
        J = J.reshape(0, nv)
    if J.ndim != 2 or J.shape[1] != nv:
        raise InvalidInputError(f"J has shape {J.shape}; expected (m, {nv}).")
    m = J.shape[0]
    b = np.asarray(b, dtype=float).reshape(-1) if np.ndim(b) else np.asarray([b], float)
    if b.shape != (m,):
        raise InvalidInputError(f"b has shape {b.shape}; expected ({m},) (one bound per row of J).")
    for name, arr in (("B", B), ("v_free", v_free), ("J", J), ("b", b)):
        check_finite(name, arr, "Check the model state and the time step.")
    scale = max(1.0, float(np.max(np.abs(B))))
    if np.max(np.abs(B - B.T)) > 1e-8 * scale:
        raise InvalidInputError(
            "B is not symmetric (max |B − Bᵀ| = "
            f"{np.max(np.abs(B - B.T)):.3g}); pass the symmetric closed-loop metric of eq. 6."
        )
    B = 0.5 * (B + B.T)
    try:
        np.linalg.cholesky(B)
    except np.linalg.LinAlgError:
        lam_min = float(np.linalg.eigvalsh(B)[0])
        raise InvalidInputError(
            f"B is not positive definite (smallest eigenvalue {lam_min:.3g}): the QP has no unique "
            "solution. Pass the closed-loop metric B_a + Σ JᵀB_cJ of eq. 6 with B_a > 0."
        ) from None
    return B, v_free, J, b


def solve_lcp_qp(B, v_free, J, b, *, solver: str = PROXSUITE, **options) -> QPSolution:
    """One-shot checked solve of ``0 ≤ λ ⟂ J v − b ≥ 0, B v = B v_f + Jᵀλ`` as the QP above.

    ``options`` go to :class:`VelocityQP` (``eps_abs``, ``max_iter``, ``polish``, ``settings``…).
    For repeated solves keep a :class:`VelocityQP` instead (persistent and warm-started).
    """
    B, v_free, J, b = check_qp_inputs(B, v_free, J, b)
    return VelocityQP(v_free.size, solver=solver, **options).solve(B, v_free, J, b)
