"""The compiled (numba) paths of the general closed loop, the non-symmetric LCP and the guides'
Schur elimination, checked against the numpy paths they replace and against independent
references (brute-force enumeration of the LCP's complementary bases, the architecture's own
port maps and torque), plus the operator input's O(1) evaluation against scipy / searchsorted.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest

pytest.importorskip("numba")

from manikin._kernels import step as kernels  # noqa: E402
from manikin.control.architectures import Prioritized  # noqa: E402
from manikin.control.step import ControlStep  # noqa: E402
from manikin.model.loading import load_model  # noqa: E402
from manikin.ports.frame_ports import Pose6D, Posture  # noqa: E402


def _spd(rng, n, shift=0.5):
    A = rng.normal(size=(n, n))
    return A @ A.T + shift * np.eye(n)


# ---------------------------------------------------------------------------------------------
# the prioritised torque map: T = B_a N (N from Prioritized.port_maps)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("projector", ["dynamic", "pinv"])
@pytest.mark.parametrize("levels", [[[0], [1], [2]], [[1], [0, 2]], [[2, 0], [1]]])
@pytest.mark.parametrize("damping", [1e-6, 0.0])
def test_prioritized_torque_map_equals_the_port_maps(projector, levels, damping):
    rng = np.random.default_rng(len(str(levels)) + int(damping == 0))
    nv, dims = 9, (3, 2, 4)
    Js = [rng.normal(size=(d, nv)) for d in dims]
    B_a = _spd(rng, nv)
    arch = Prioritized(levels=levels, projector=projector, damping=damping)
    ref = B_a @ np.hstack(arch.port_maps(Js, B_a))
    off = np.concatenate([[0], np.cumsum(dims)])
    rows = np.array([r for lv in levels for i in lv for r in range(off[i], off[i + 1])])
    ptr = np.cumsum([0] + [sum(dims[i] for i in lv) for lv in levels])
    T = np.empty((nv, off[-1]))
    J = np.vstack(Js)
    ok = kernels.prioritized_torque_map(
        J, rows, ptr.astype(np.int64), np.linalg.cholesky(B_a), projector == "dynamic",
        damping, T,
    )  # fmt: skip
    assert ok
    np.testing.assert_allclose(T, ref, atol=1e-11 * np.abs(ref).max())
    # Γ = T W is the architecture's own torque
    W = rng.normal(size=off[-1])
    tau = arch.torque(Js, [W[a:b] for a, b in zip(off[:-1], off[1:], strict=True)], B_a)
    np.testing.assert_allclose(T @ W, tau, atol=1e-11 * np.abs(tau).max())


def test_prioritized_torque_map_refuses_a_singular_task():
    """damping = 0 and two identical higher-level rows: the kernel says no (the numpy path
    then raises the named SingularClosedLoopError)."""
    rng = np.random.default_rng(0)
    nv = 5
    r = rng.normal(size=nv)
    J = np.vstack([r, r, rng.normal(size=(2, nv))])
    T = np.empty((nv, 4))
    rows = np.arange(4, dtype=np.int64)
    ptr = np.array([0, 2, 4], dtype=np.int64)
    assert not kernels.prioritized_torque_map(J, rows, ptr, np.eye(nv), True, 0.0, T)


# ---------------------------------------------------------------------------------------------
# the non-symmetric LCP
# ---------------------------------------------------------------------------------------------
def _brute_force_lcp(D, c):
    """The solutions (λ ≥ 0, w ≥ 0) among all 2^m complementary bases."""
    m = c.size
    sols = []
    for bits in itertools.product([False, True], repeat=m):
        F = np.array(bits)
        lam = np.zeros(m)
        if F.any():
            lam[F] = np.linalg.solve(D[np.ix_(F, F)], -c[F])
        w = D @ lam + c
        w[F] = 0.0
        if lam.min() >= -1e-10 and w.min() >= -1e-10:
            sols.append(lam)
    return sols


def _p_matrix(rng, m):
    """Non-symmetric with a positive definite symmetric part: a P-matrix."""
    K = rng.normal(size=(m, m))
    return _spd(rng, m, 0.1) + 2.0 * (K - K.T)


@pytest.mark.parametrize("seed", range(25))
def test_compiled_lcp_matches_brute_force_and_the_numpy_path(seed):
    from manikin.constraints.lcp import solve_lcp

    rng = np.random.default_rng(1000 + seed)
    m = int(rng.integers(1, 9))
    D = _p_matrix(rng, m)
    c = rng.normal(size=m)
    guess = rng.random(m) < 0.5
    res = solve_lcp(D, c, guess=guess, compiled=True)
    ref = solve_lcp(D, c, guess=guess)
    (exact,) = _brute_force_lcp(D, c)
    assert res.solved and ref.solved
    np.testing.assert_allclose(res.lam, exact, atol=1e-9 * (1 + np.abs(exact).max()))
    np.testing.assert_allclose(res.lam, ref.lam, atol=1e-12 * (1 + np.abs(exact).max()))
    assert res.iterations == ref.iterations and res.method == ref.method
    # complementarity checked here, not taken from the solver
    w = D @ res.lam + c
    assert res.lam.min() >= 0.0 and w.min() >= -1e-9 * (1 + np.abs(c).max())
    assert np.max(np.abs(res.lam * w)) <= 1e-9 * (1 + np.abs(c).max()) ** 2


def test_compiled_lcp_falls_back_to_lemke_and_reports_failure():
    """D = [[−1]], c = [−1] has no solution: the compiled block pivoting does not find one,
    the fallback says so (solved False), never an answer."""
    from manikin.constraints.lcp import solve_lcp

    res = solve_lcp(np.array([[-1.0]]), np.array([-1.0]), compiled=True)
    assert not res.solved and res.reason


@pytest.mark.parametrize("seed", range(6))
def test_nonsymmetric_lcp_kernel_equals_the_numpy_steps(seed):
    """The stage's compiled non-symmetric step against the numpy steps it replaces (LU solve,
    D = J L⁻¹Jᵀ, solve_lcp, v = v_f + L⁻¹Jᵀλ, the residuals) on a random non-symmetric L whose
    symmetric part is positive definite (so D is a P-matrix)."""
    from scipy.linalg import lu_factor, lu_solve
    from scipy.linalg.lapack import dgetrf

    from manikin.constraints.lcp import solve_lcp

    rng = np.random.default_rng(seed)
    nv, m, h, gamma = 10, 6, 1e-3, 0.3
    K = rng.normal(size=(nv, nv))
    L = _spd(rng, nv) + 0.5 * (K - K.T)
    J = rng.normal(size=(m, nv))
    phi = rng.normal(scale=1e-3, size=m)
    v_free = rng.normal(size=nv)
    lu, piv, info = dgetrf(L)
    assert info == 0
    out = (
        np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(nv), np.empty(m),
        np.empty(m, dtype=bool), np.zeros(5), np.zeros(3),
    )  # fmt: skip
    guess = np.zeros(m, dtype=bool)
    code = kernels.nonsymmetric_lcp(
        lu, piv, L, J, phi, v_free, h, gamma, 1e-12, guess, 10 * (m + 1), 1e-9, 1e-9, out
    )
    b = -np.where(phi < 0, gamma * phi, phi) / h
    s_free = J @ v_free - b
    if (s_free >= -1e-12).all():
        assert code == 0
        return
    assert code == 1
    bk, sk, lam, _w, v, slack, active, res, info = out
    X = lu_solve(lu_factor(L), J.T)
    D = J @ X
    ref = solve_lcp(D, s_free)
    np.testing.assert_allclose(bk, b, rtol=1e-15)
    np.testing.assert_allclose(sk, s_free, atol=1e-12 * np.abs(s_free).max())
    np.testing.assert_allclose(lam, ref.lam, atol=1e-10 * (1 + np.abs(ref.lam).max()))
    v_ref = v_free + X @ ref.lam
    np.testing.assert_allclose(v, v_ref, atol=1e-10 * (1 + np.abs(v_ref).max()))
    # the plant holds: L v = L v_f + Jᵀλ; λ ⟂ J v − b ≥ 0
    np.testing.assert_allclose(L @ v, L @ v_free + J.T @ lam, atol=1e-9 * (1 + np.abs(L @ v).max()))
    sl = J @ v - b
    np.testing.assert_allclose(slack, sl, atol=1e-12 * (1 + np.abs(sl).max()))
    assert sl.min() >= -1e-9 and np.abs(np.minimum(lam, sl)).max() <= 1e-9
    assert res[4] <= 1e-9 * (1 + np.abs(L).max() * np.abs(v).max())
    assert res[1] == pytest.approx(float(lam @ (J @ v)), rel=1e-10, abs=1e-14)


# ---------------------------------------------------------------------------------------------
# prioritised + contacts: compiled step = numpy step (same trajectory)
# ---------------------------------------------------------------------------------------------
def _table_case():
    from manikin.constraints.stage import ConstraintStage, Contacts
    from manikin.scene.description import load_scene

    model = load_model("manikin_m50")
    q0 = model.neutral()
    d = model.model.createData()
    pin.framesForwardKinematics(model.model, d, q0)
    start = d.oMf[model.frame_id("right_palm")]
    target = pin.SE3(start.rotation, np.array([0.45, -0.22, 0.72]))  # 3 cm under the top
    K = np.linspace(2.0, 8.0, model.nv)  # non-uniform posture gains: L genuinely non-symmetric
    ports = [
        Pose6D(model, "right_palm", target, K=100.0, B_c=20.0, name="hand"),
        Posture(model, q0, K=K, B_c=0.2 * K, name="posture"),
    ]

    def stage():
        return ConstraintStage(model, contacts=Contacts.from_scene(model, load_scene("table")))

    return model, ports, stage, q0


def test_prioritised_contacts_compiled_step_equals_the_numpy_step():
    """Three steps side by side on the table: compiled (torque map and LCP kernels), the same
    step with both switched off (the numpy closed loop and LCP: same trajectory to 1e-12) and
    accel='numpy' (also the plain parts in numpy: the pose errors by Pinocchio instead of the
    closed-form SE(3) log, equal to round-off, which the contacts amplify to ~1e-10)."""
    model, ports, stage, q0 = _table_case()

    def make(accel):
        return ControlStep(
            model, ports, dt=1e-3, architecture=Prioritized(levels=[[0], [1]]),
            constraints=stage(), accel=accel,
        )  # fmt: skip

    steps = {"compiled": make("numba"), "switched_off": make("numba"), "numpy": make("numpy")}
    steps["switched_off"]._loop._compiled_map = None
    steps["switched_off"]._loop._compiled_lcp = False
    qs = {a: q0.copy() for a in steps}
    worst = {"switched_off": 0.0, "numpy": 0.0}
    lcp_steps = 0
    for k in range(450):
        for a, st in steps.items():
            qs[a], _ = st.step(qs[a], k * 1e-3)
        for a in worst:
            worst[a] = max(worst[a], float(np.abs(qs["compiled"] - qs[a]).max()))
        sol = steps["compiled"].solution
        if sol.solved_qp and sol.solver.startswith("lcp:") and np.max(sol.lam, initial=0) > 0:
            lcp_steps += 1
            ref = steps["switched_off"].solution
            assert ref.solver.startswith("lcp:")
            np.testing.assert_allclose(sol.lam, ref.lam, atol=1e-9 * (1 + np.abs(ref.lam).max()))
            # complementarity, checked here from the returned rows
            slack = sol.J_c @ sol.v - sol.rhs
            assert slack.min() >= -1e-9 and np.abs(np.minimum(sol.lam, slack)).max() <= 1e-9
    assert lcp_steps > 50  # the table holds the hand: the LCP path ran
    assert worst["switched_off"] <= 1e-12
    assert worst["numpy"] <= 1e-8
    assert steps["compiled"]._loop._compiled_map is not None
    assert steps["numpy"]._loop._compiled_map is None


# ---------------------------------------------------------------------------------------------
# guides: the Schur elimination
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ns", [1, 3, 6])
def test_guide_schur_kernel_equals_numpy(ns):
    rng = np.random.default_rng(ns)
    nv = 8
    Bss = _spd(rng, ns)
    C = rng.normal(size=(ns, nv))
    bs = rng.normal(size=ns)
    B0 = _spd(rng, nv, 5.0)
    b0 = rng.normal(size=nv)
    B, b, chol = B0.copy(), b0.copy(), np.zeros((ns, ns))
    assert kernels.guide_schur(Bss, C, bs, B, b, chol)
    # reference: the Schur complement of the block system [[B0, −Cᵀ], [−C, Bss]] (v, s)
    inv = np.linalg.inv(Bss)
    np.testing.assert_allclose(B, B0 - C.T @ inv @ C, atol=1e-12 * np.abs(B0).max())
    np.testing.assert_allclose(b, b0 + C.T @ inv @ bs, atol=1e-12 * (1 + np.abs(b0).max()))
    v = rng.normal(size=nv)
    sd = kernels.guide_velocity(chol, C, bs, v)
    np.testing.assert_allclose(Bss @ sd, bs + C @ v, atol=1e-12 * (1 + np.abs(bs + C @ v).max()))
    assert not kernels.guide_schur(-Bss, C, bs, B, b, chol)


def test_guided_compiled_step_equals_the_numpy_step():
    """An axis guide and a pointing guide (internal potential) on the arm, operator targets with
    tremor and drift, the guide engaged from the start: the compiled step (Schur kernels,
    compiled stage path) follows the numpy one."""
    from manikin.constraints.stage import ConstraintStage
    from manikin.control.guides import AxisGuide, PointingGuide
    from manikin.control.plant import FirstOrderPlant
    from manikin.inputs.operator import PoseTrajectory, ScriptedOperator

    model = load_model("arm")
    q0 = model.neutral()
    d = model.model.createData()
    pin.framesForwardKinematics(model.model, d, q0)
    X0 = d.oMf[model.frame_id("tool")].copy()
    X1 = X0.copy()
    X1.translation = X0.translation + np.array([0.05, -0.03, 0.02])
    base = PoseTrajectory([0.0, 0.4], [X0, X1], interpolation="minimum_jerk")
    runs = {}
    for accel in ("numba", "numpy"):
        guides = [
            AxisGuide(X0.translation, [1.0, 0.0, 0.0], frame="tool", name="axis",
                      operator=ScriptedOperator.human(base, seed=3, duration=1.0)),
            PointingGuide(X0.translation + np.array([0.5, 0.1, 0.0]), frame="tool",
                          name="lamp", operator=ScriptedOperator.human(base, seed=4, duration=1.0)),
        ]  # fmt: skip
        st = ControlStep(
            model, [Posture(model, q0, K=1.0, B_c=0.1)], dt=1e-3, guides=guides,
            plant=FirstOrderPlant(B_a=0.1), constraints=ConstraintStage(model), accel=accel,
        )  # fmt: skip
        q = q0.copy()
        qs = []
        for k in range(300):
            q, _ = st.step(q, k * 1e-3)
            qs.append(np.concatenate([q, guides[0].s, guides[1].s]))
        runs[accel] = np.array(qs)
    assert np.abs(runs["numba"][-1] - runs["numba"][0]).max() > 1e-3  # it moved
    np.testing.assert_allclose(runs["numba"], runs["numpy"], atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------------------------
# the operator input: O(1) per call, the same numbers
# ---------------------------------------------------------------------------------------------
def test_drift_pieces_reproduce_scipy_bitwise():
    from manikin.inputs.operator import Drift

    d = Drift(duration=2.0, start=0.1, seed=5)
    rng = np.random.default_rng(0)
    ts = np.concatenate([np.linspace(0.0, 2.5, 2001), d._breaks, rng.uniform(0, 2.2, 300)])
    for t in ts:  # forward, at every breakpoint, then in random order (the cache jumps)
        tc = min(t, d.t_end)
        val, der = d._values(tc, True)
        np.testing.assert_array_equal(val, d._spline(tc))
        np.testing.assert_array_equal(der, d._dspline(tc))


def test_pose_trajectory_cached_segment_equals_searchsorted():
    from manikin.inputs.operator import PoseTrajectory

    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.05, 0.2, size=12))
    poses = [pin.SE3.Random() for _ in times]
    tr = PoseTrajectory(times, poses)
    ts = np.concatenate([np.linspace(times[0] - 0.1, times[-1] + 0.1, 500), times,
                         rng.uniform(times[0], times[-1], 200)])  # fmt: skip
    for t in ts:
        k = int(np.searchsorted(times, t, side="right") - 1)
        got = tr._locate(float(t))
        if times[0] < t < times[-1]:
            assert got[0] == k
            np.testing.assert_allclose(got[1], (t - times[k]) / (times[k + 1] - times[k]))


def test_scripted_operator_keeps_only_the_last_time():
    """pose and twist at t₁, then t₂, then t₁ again: the same numbers as a fresh operator."""
    from manikin.inputs.operator import ScriptedOperator

    X = pin.SE3(np.eye(3), np.array([0.3, 0.1, 0.9]))
    op = ScriptedOperator.human(X, seed=2, duration=2.0)
    fresh = ScriptedOperator.human(X, seed=2, duration=2.0)
    for t in (0.3, 0.7, 0.3, 0.3, 1.9, 0.0):
        np.testing.assert_array_equal(op.pose(t).homogeneous, fresh.pose(t).homogeneous)
        np.testing.assert_array_equal(op.body_twist(t), fresh.body_twist(t))
        fresh = ScriptedOperator.human(X, seed=2, duration=2.0)


def test_pointing_guide_rotation_vector_equals_the_general_one():
    from manikin.control.guides import _x_axis_rotvec
    from manikin.ports.frame_ports import _axis_rotvec, _perp_basis

    rng = np.random.default_rng(7)
    ex = np.array([1.0, 0.0, 0.0])
    S2 = _perp_basis(ex)
    bs = [rng.normal(size=3) for _ in range(50)] + [ex.copy(), np.array([1.0, 1e-12, 0.0])]
    for b in bs:
        b = b / np.linalg.norm(b)
        g, G = _x_axis_rotvec(b, S2)
        g0, G0 = _axis_rotvec(ex, b, S2)
        np.testing.assert_array_equal(g, g0)
        np.testing.assert_array_equal(G, G0)
