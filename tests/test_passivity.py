"""Tests of manikin.analysis.passivity: observer, instantaneous certificate, eq. 4, dynamic
counterexamples.

Independent references: closed-form integrals, hand-derived eigenvalues (docs/passivity.md),
the plant's own dissipation vᵀB_a v, and the architecture's torque (never its port maps) to
verify every counterexample.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from manikin.analysis.passivity import (
    PortSpring,
    black_box_maps,
    certify,
    circle_target,
    energy_per_cycle,
    eq4_counterexample,
    frame_jacobian_fn,
    hold_eq4_inputs,
    observer_from_trajectory,
    passivity_observer,
    periodic_position_ports,
    power_certificate,
    simulate_ports,
    supplied_power,
)
from manikin.control.architectures import (
    ExtendedProjection,
    PlainSum,
    Prioritized,
    ProjectedPotential,
    power_matrix,
)
from manikin.errors import InvalidInputError
from manikin.model.loading import erd_share_dir, load_urdf

PRIO = Prioritized(levels=[[0], [1]], projector="dynamic", damping=0.0)


@pytest.fixture(scope="module")
def panda():
    share = erd_share_dir()
    if share is None:
        pytest.skip("example-robot-data is not installed")
    return load_urdf(share / "example-robot-data/robots/panda_description/urdf/panda.urdf")


B_PANDA = np.diag([2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 0.5, 0.5])


# ------------------------------------------------------------------------------------------------
# observer
# ------------------------------------------------------------------------------------------------
def test_observer_held_negative_power_is_exact_and_flags_bound():
    t = np.linspace(0.0, 2.0, 2001)
    W = np.tile([1.0, 2.0], (t.size, 1))
    V = np.tile([-0.5, 0.0], (t.size, 1))  # P = -0.5 W
    r = passivity_observer(t, [W], [V], beta2=0.5)
    assert r.total[-1] == pytest.approx(-1.0, rel=1e-12)
    assert r.min_total == pytest.approx(-1.0, rel=1e-12) and r.i_min == t.size - 1
    assert not r.passive and r.margin == pytest.approx(-0.5)
    assert r.tol < 1e-12  # exactly integrated: tolerance at round-off level
    assert passivity_observer(t, [W], [V], beta2=1.0 + 1e-9).passive
    # trapezoid gives the same for constant power
    assert passivity_observer(t, [W], [V], rule="trapezoid").total[-1] == pytest.approx(-1.0)


def test_observer_trapezoid_error_within_tolerance_and_per_port():
    t = np.linspace(0.0, 3.0, 301)
    W1, V1 = np.sin(t)[:, None], np.cos(t)[:, None]  # P1 = ½ sin 2t, E1 = (1 − cos 2t)/4
    W2 = np.column_stack([np.ones_like(t), t])
    V2 = np.column_stack([t, np.zeros_like(t)])  # P2 = t, E2 = t²/2
    r = passivity_observer(t, [W1, W2], [V1, V2], rule="trapezoid")
    exact1 = (1 - np.cos(2 * t)) / 4
    exact = exact1 + t**2 / 2
    err = np.max(np.abs(r.total - exact))
    assert err < 1e-4
    assert err <= r.tol  # the Richardson-based tolerance covers the true quadrature error
    assert r.error_estimate == pytest.approx(err, rel=0.2)
    assert np.allclose(r.energy[:, 0], exact1, atol=1e-4)
    assert r.passive and r.min_total == pytest.approx(0.0, abs=1e-12)
    # rectangle rule is first order: larger error, still covered by its own estimate
    rr = passivity_observer(t, [W1, W2], [V1, V2], rule="rectangle")
    err_r = np.max(np.abs(rr.total - exact))
    assert err_r > 10 * err and err_r <= rr.tol


def test_observer_balance_and_trajectory_duck_typing():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.001, 0.002, 500))
    W = rng.standard_normal((500, 3))
    V = rng.standard_normal((500, 3))
    P = np.einsum("ij,ij->i", W, V)
    r = passivity_observer(t, W, V, dissipation=P)  # all power "dissipated": residual 0
    assert r.max_balance_residual < 1e-12
    traj = SimpleNamespace(
        t=t,
        port_names=["b", "a"],
        W={"a": W[:, :1], "b": W[:, 1:]},
        V={"a": V[:, :1], "b": V[:, 1:]},
        kinetic=np.zeros(500),
        potential=np.zeros(500),
        dissipation_Ba=P,
        constraint_power=np.zeros(500),
        metadata={"integrator": "euler"},
    )
    rt = observer_from_trajectory(traj)
    assert rt.rule == "rectangle" and rt.beta2 == 0.0
    assert np.allclose(rt.energy[:, 0] + rt.energy[:, 1], r.total)
    port_b = passivity_observer(t, [W[:, 1:]], [V[:, 1:]]).total
    assert np.allclose(rt.energy[:, 0], port_b)  # port order follows port_names
    assert rt.max_balance_residual < 1e-12


@pytest.mark.parametrize(
    "kw",
    [
        dict(t=[0.0, 1.0, 1.0], W=np.ones((3, 1)), V=np.ones((3, 1))),
        dict(t=[0.0, 1.0], W=np.ones((3, 1)), V=np.ones((3, 1))),
        dict(t=[0.0, 1.0], W=np.ones((2, 1)), V=np.ones((2, 2))),
        dict(t=[0.0, 1.0], W=np.array([[np.nan], [1.0]]), V=np.ones((2, 1))),
        dict(t=[0.0, 1.0], W=np.ones((2, 1)), V=np.ones((2, 1)), beta2=-1.0),
    ],
)
def test_observer_bad_input(kw):
    with pytest.raises(InvalidInputError):
        passivity_observer(kw["t"], [kw["W"]], [kw["V"]], beta2=kw.get("beta2", 0.0))


# ------------------------------------------------------------------------------------------------
# certificate: analytic cases
# ------------------------------------------------------------------------------------------------
def test_one_dof_two_ports_prioritised_min_eig():
    """1 DOF, J1 = J2 = 1, B = b: Π₁ᵀ = 0, M = [[1/b, 0], [1/b, 0]], λ_min = (1 − √2)/(2b)."""
    b = 3.0
    Js = [np.array([[1.0]]), np.array([[1.0]])]
    B = np.array([[b]])
    c = power_certificate(power_matrix(PRIO, Js, B), [1, 1])
    assert c.min_eig == pytest.approx((1 - np.sqrt(2)) / (2 * b), rel=1e-12)
    assert not c.passive
    p, _, _ = supplied_power(PRIO, Js, c.eigvec, B)
    assert p == pytest.approx(c.min_eig, rel=1e-12)
    cs = power_certificate(power_matrix(PlainSum(), Js, B), [1, 1])
    assert cs.passive and cs.min_eig == pytest.approx(0.0, abs=1e-15)  # M = [[1,1],[1,1]]/b


@pytest.mark.parametrize("c", [0.0, 0.3, 0.8, 0.88, 0.9, 0.95, 1.0])
def test_two_dof_prioritised_flip(c):
    """2 DOF, B = I, J1 = [1, 0], J2 = [c, s]: sym(M) = [[1, c/2], [c/2, s²]],
    λ_min = (2 − c² − c√(1 + c²))/2, which changes sign at c = 2/√5."""
    s = np.sqrt(1 - c * c)
    Js = [np.array([[1.0, 0.0]]), np.array([[c, s]])]
    M = power_matrix(PRIO, Js, np.eye(2))
    assert np.allclose(M, [[1, 0], [c, s * s]], atol=1e-14)
    cert = power_certificate(M, [1, 1])
    expected = (2 - c * c - c * np.sqrt(1 + c * c)) / 2
    assert cert.min_eig == pytest.approx(expected, abs=1e-13)
    assert cert.passive == (c <= 2 / np.sqrt(5))
    if not cert.passive:
        p, _, _ = supplied_power(PRIO, Js, cert.counterexample, np.eye(2))
        assert p == pytest.approx(expected, rel=1e-10) and p < 0
    # the plain sum is passive for every coupling
    assert power_certificate(power_matrix(PlainSum(), Js, np.eye(2)), [1, 1]).passive


def test_flip_point_exact():
    c = 2 / np.sqrt(5)
    Js = [np.array([[1.0, 0.0]]), np.array([[c, np.sqrt(1 - c * c)]])]
    lam = power_certificate(power_matrix(PRIO, Js, np.eye(2)), [1, 1]).min_eig
    assert abs(lam) < 1e-14


@pytest.mark.parametrize("seed", range(6))
def test_certificate_agrees_with_observer_on_random_memoryless(seed):
    """Random ports and B_a: hold the min-eigenvector wrench set (scaled) on the frozen plant;
    the observer goes down linearly at rate λ_min ‖w‖² (or stays ≥ 0 when passive)."""
    rng = np.random.default_rng(seed)
    nv = 5
    Js = [rng.standard_normal((2, nv)), rng.standard_normal((2, nv))]
    R = rng.standard_normal((nv, nv))
    B = R @ R.T + nv * np.eye(nv)
    cert = power_certificate(power_matrix(PRIO, Js, B), [2, 2])
    scale = 3.0
    Ws = [scale * w for w in cert.eigvec]
    _, _, v = supplied_power(PRIO, Js, Ws, B)
    t = np.linspace(0, 2.0, 201)
    obs = passivity_observer(
        t,
        [np.tile(W, (t.size, 1)) for W in Ws],
        [np.tile(J @ v, (t.size, 1)) for J in Js],
    )
    assert obs.total[-1] == pytest.approx(cert.min_eig * scale**2 * 2.0, rel=1e-10)
    assert obs.passive == cert.passive
    plain = power_certificate(power_matrix(PlainSum(), Js, B), [2, 2])
    assert plain.passive and plain.min_eig > 0  # J B⁻¹ Jᵀ full rank here


def test_certificate_input_checks():
    with pytest.raises(InvalidInputError):
        power_certificate(np.ones((2, 3)))
    with pytest.raises(InvalidInputError):
        power_certificate(np.eye(3), [1, 1])


# ------------------------------------------------------------------------------------------------
# certificate on a real model
# ------------------------------------------------------------------------------------------------
def test_certify_panda_prioritised_vs_plain(panda):
    jacs = [
        frame_jacobian_fn(panda, "panda_hand_tcp", slice(0, 3)),
        frame_jacobian_fn(panda, "panda_link8", slice(0, 3)),
    ]
    r = certify(PRIO, panda, None, jacs, B_PANDA, n=200, seed=1)
    assert not r.passive and r.n_negative > 0
    assert r.worst.min_eig < -1e-3
    assert r.verified and r.verified_power < 0
    assert r.verified_power == pytest.approx(r.worst.min_eig, rel=1e-8)
    # the eigenvector, pushed through the torque at the worst configuration, supplies λ_min
    Js = [f(r.worst_q) for f in jacs]
    p, per_port, _ = supplied_power(PRIO, Js, r.worst.counterexample, B_PANDA)
    assert p == pytest.approx(r.worst.min_eig, rel=1e-8) and per_port.sum() == pytest.approx(p)
    rp = certify(PlainSum(), panda, None, jacs, B_PANDA, n=200, seed=1)
    assert rp.passive and rp.min_eigs.min() > -1e-12
    # B_a as a callable (joint-space inertia + damping) and explicit configurations
    import pinocchio as pin

    data = panda.model.createData()

    def inertia(q):
        M = pin.crba(panda.model, data, q)
        return np.triu(M) + np.triu(M, 1).T + 0.1 * np.eye(panda.nv)

    Q = np.array([panda.random_configuration(s) for s in range(20)])
    ri = certify(PRIO, None, Q, jacs, inertia)
    assert ri.min_eigs.shape == (20,) and ri.verified and not ri.passive


# ------------------------------------------------------------------------------------------------
# eq. 4
# ------------------------------------------------------------------------------------------------
def test_eq4_real_frames_panda(panda):
    """Port 1: 6D of panda_link8; port 2: position of panda_hand_tcp (same body, so
    row(J2) ⊂ row(J1) and eq. 4's third condition holds for the real frame)."""
    q = panda.random_configuration(3, margin=0.1)
    J1 = frame_jacobian_fn(panda, "panda_link8")(q)
    J2 = frame_jacobian_fn(panda, "panda_hand_tcp", slice(0, 3))(q)
    ce = eq4_counterexample(J1, B_PANDA, J2=J2, arch=PRIO)
    assert not ce.J2_synthetic and ce.row_space_residual < 1e-12
    assert ce.conditions["norm_g"] > 0.1
    assert ce.conditions["balance_residual"] < 1e-12
    assert ce.conditions["J2_B_Pi1T_J2T"] < 1e-12 and ce.conditions["J1_B_Pi1T_J2T"] < 1e-12
    g = J2.T @ ce.W2
    assert np.allclose(ce.g, g)
    expected = -0.25 * g @ np.linalg.solve(B_PANDA, g)
    assert ce.power_formula == pytest.approx(expected, rel=1e-12)
    assert ce.power == pytest.approx(expected, rel=1e-10) and ce.power < 0


def test_eq4_synthetic_task_from_other_frame(panda):
    q = panda.random_configuration(5, margin=0.1)
    J1 = frame_jacobian_fn(panda, "panda_link8")(q)
    J2 = frame_jacobian_fn(panda, "panda_link4", slice(0, 3))(q)
    ce = eq4_counterexample(J1, B_PANDA, J2=J2, arch=PRIO)
    assert ce.J2_synthetic and ce.row_space_residual > 1e-3  # the elbow is not in row(J1)
    assert ce.conditions["J2_B_Pi1T_J2T"] < 1e-12
    assert ce.power == pytest.approx(ce.power_formula, rel=1e-10) and ce.power < 0
    # without the projection onto row(J1), the third condition fails for the real elbow frame
    N2 = PRIO.port_maps([J1, J2], B_PANDA)[1]
    assert np.linalg.norm(J2 @ N2) > 1e-3


def test_eq4_default_J2_and_no_solution():
    J1 = np.array([[1.0, 2.0, 0.0]])
    B = np.diag([1.0, 2.0, 3.0])
    ce = eq4_counterexample(J1, B, arch=PRIO, power_scale=2.0)
    assert ce.power_formula == pytest.approx(-2.0) and ce.power == pytest.approx(-2.0)
    with pytest.raises(InvalidInputError):
        eq4_counterexample(np.zeros((1, 3)), B)


def test_hold_eq4_inputs_sinks_below_any_bound(panda):
    """Euler on the configuration group; the adversary re-solves eq. 4 at each step so that
    ¼gᵀB⁻¹g = 0.5 W: E(T) = −0.5 T exactly (rectangle rule matches Euler)."""
    q0 = panda.random_configuration(3, margin=0.2)
    j1 = frame_jacobian_fn(panda, "panda_link8")
    j2 = frame_jacobian_fn(panda, "panda_hand_tcp", slice(0, 3))
    T = 0.5
    obs, qs = hold_eq4_inputs(PRIO, panda, q0, j1, j2, B_PANDA, T=T, dt=1e-3, power_scale=0.5)
    assert np.linalg.norm(qs[-1] - qs[0]) > 1e-3  # it really moved
    assert obs.total[-1] == pytest.approx(-0.5 * T, rel=1e-10)
    assert np.all(np.diff(obs.total) < 0)
    beta2 = 0.2
    assert obs.total[-1] < -beta2
    ones = np.ones((obs.t.size, 1))
    obs_b = passivity_observer(obs.t, [obs.power.sum(axis=1)[:, None]], [ones], beta2=beta2)
    assert not obs_b.passive
    # held (not re-solved) wrenches: power starts at −0.5 W and drifts as J changes
    obs_h, _ = hold_eq4_inputs(
        PRIO, panda, q0, j1, j2, B_PANDA, T=T, dt=1e-3, power_scale=0.5, refresh=False
    )
    assert obs_h.power[0].sum() == pytest.approx(-0.5, rel=1e-10)
    assert obs_h.total[-1] < 0


# ------------------------------------------------------------------------------------------------
# dynamic counterexamples: springs with periodic targets
# ------------------------------------------------------------------------------------------------
def _sine_target(amp, w, phase):
    def f(t):
        return np.array([amp * np.sin(w * t + phase)]), np.array([amp * w * np.cos(w * t + phase)])

    return f


def _toy_run(arch, phase=5 * np.pi / 4, c=1.0, T=6 * np.pi, dt=1e-2):
    s = np.sqrt(1 - c * c)
    J1, J2 = np.array([[1.0, 0.0]]), np.array([[c, s]])
    springs = [
        PortSpring(
            lambda q: J1 @ q, lambda q: J1, _sine_target(0.5, 1.0, 0.0), np.eye(1), 0.1 * np.eye(1)
        ),
        PortSpring(
            lambda q: J2 @ q,
            lambda q: J2,
            _sine_target(1.0, 1.0, phase),
            np.eye(1),
            0.1 * np.eye(1),
        ),
    ]
    return simulate_ports(arch, None, np.zeros(2), springs, np.eye(2), T, dt)


def test_dynamic_toy_prioritised_generates_energy_every_cycle():
    r = _toy_run(PRIO)
    e = energy_per_cycle(r.t, r.observer.total, 2 * np.pi, skip=1)
    assert e.size == 2 and np.all(e < -0.1)  # energy generated each cycle
    assert r.observer.min_total < -0.3 and not r.observer.passive
    rp = _toy_run(PlainSum())
    ep = energy_per_cycle(rp.t, rp.observer.total, 2 * np.pi, skip=1)
    assert np.all(ep > 0) and rp.observer.passive
    # plain sum: observer = ∫ vᵀB_a v exactly (rectangle rule = Euler), so it never decreases
    v = np.diff(rp.q, axis=0) / np.diff(rp.t)[:, None]
    diss = np.concatenate([np.einsum("ij,ij->i", v, v), [0.0]])
    chk = passivity_observer(rp.t, rp.W, rp.V, dissipation=diss)
    assert chk.max_balance_residual < 1e-10
    # springs + targets balance: targets' energy = ΔS + ∫ΣW·V + damper energy (Euler: O(dt))
    assert np.all(np.diff(rp.observer.total) >= -1e-15)


def test_dynamic_panda_prioritised_drifts_plain_bounded(panda):
    q0 = panda.neutral()
    q0[3], q0[5] = -1.5, 1.5
    out = {}
    for arch in (PRIO, PlainSum()):
        out[arch.name] = periodic_position_ports(
            arch, panda, q0, ["panda_hand_tcp", "panda_link8"], B_PANDA, ncycles=3, dt=4e-3
        )
    pr, pl = out["prioritized"], out["plain"]
    assert pr.per_cycle.size == 2 and pl.per_cycle.size == 2
    assert np.all(pr.per_cycle < -0.2) and not pr.run.observer.passive
    assert np.all(pl.per_cycle > 0) and pl.run.observer.passive
    assert np.all(np.diff(pl.run.observer.total) >= -1e-12)
    # the targets really run on circles through the initial positions
    x, v = circle_target(np.zeros(3), 0.1, 2.0, 0.3)(0.0)
    assert np.allclose(x, 0) and np.allclose(
        v, [0, 0.1 * np.pi * np.cos(0.3), -0.1 * np.pi * np.sin(0.3)]
    )


# ------------------------------------------------------------------------------------------------
# internal potential (eqs. 7–8)
# ------------------------------------------------------------------------------------------------
# strong q1–q2 coupling in U so that the leak through port 2 beats the damping (see docs)
H3 = np.array([[2.0, 1.8, 0.5], [1.8, 2.0, 0.8], [0.5, 0.8, 1.5]])
B3 = np.diag([1.0, 2.0, 1.5])
W_IP = 0.2  # rad/s: slow targets, so the plant's dissipation (∝ ω) is small


def _ip_run(arch, phase=np.pi / 2, ncycles=2, dt=2e-2, k2=2.0):
    J1, J2 = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    springs = [
        PortSpring(
            lambda q: J1 @ q,
            lambda q: J1,
            _sine_target(0.5, W_IP, 0.0),
            2 * np.eye(1),
            np.zeros((1, 1)),
        ),
        PortSpring(
            lambda q: J2 @ q,
            lambda q: J2,
            _sine_target(0.5, W_IP, phase),
            k2 * np.eye(1),
            np.zeros((1, 1)),
        ),
    ]
    T = ncycles * 2 * np.pi / W_IP
    return simulate_ports(
        arch,
        None,
        np.zeros(3),
        springs,
        B3,
        T,
        dt,
        grad_U=lambda q: H3 @ q,
        U=lambda q: 0.5 * q @ H3 @ q,
    )


def test_projected_potential_port1_passive_system_not():
    alpha = 2.0
    arch = ProjectedPotential(alpha=alpha, damping=0.0)
    r = _ip_run(arch)
    # eq. 8: the potential does not move port 1 -> V1 is what the wrenches alone produce
    J1 = np.array([[1.0, 0.0, 0.0]])
    Js = [J1, np.array([[0.0, 1.0, 0.0]])]
    Ns = arch.port_maps(Js, B3)
    V1_wrenches = np.array(
        [J1 @ (Ns[0] @ w1 + Ns[1] @ w2) for w1, w2 in zip(r.W[0], r.W[1], strict=True)]
    )
    assert np.allclose(r.V[0], V1_wrenches, atol=1e-12)
    # here J1 B⁻¹ J2ᵀ = 0 too, so port 1's power is W1ᵀ J1B⁻¹J1ᵀ W1 ≥ 0 at every sample (eq. 8)
    assert np.all(r.observer.power[:, 0] >= -1e-15)
    assert np.all(np.diff(r.observer.energy[:, 0]) >= -1e-15)
    period = 2 * np.pi / W_IP
    e1 = energy_per_cycle(r.t, r.observer.energy[:, 0], period, skip=1)
    # whole system: over a periodic cycle any state storage returns to its value, yet the ports
    # take energy out (observer total minus αΔU, ΔU ≈ 0 over the cycle)
    bal = r.observer.total - alpha * (r.internal_energy - r.internal_energy[0])
    e = energy_per_cycle(r.t, bal, period, skip=1)
    assert e.size == 1 and e1.size == 1
    assert e1[0] > 0.1 and e[0] < -0.5
    # the unprojected potential (PlainSum) and the extended projection are passive over cycles
    for ok_arch, kappa in (
        (PlainSum(alpha=alpha), 1.0),
        (ExtendedProjection(alpha=alpha, damping=0.0), 0.0),
    ):
        ro = _ip_run(ok_arch)
        balo = ro.observer.total - kappa * alpha * (ro.internal_energy - ro.internal_energy[0])
        assert np.all(np.diff(balo) >= -1e-12), ok_arch.name
        eo = energy_per_cycle(ro.t, balo, period, skip=1)
        assert eo.size == 1 and eo[0] > 0


def test_energy_per_cycle_analytic():
    t = np.linspace(0.0, 3.0, 3001)
    E = 2.0 * t + np.sin(2 * np.pi * t)
    e = energy_per_cycle(t, E, 1.0)
    assert e.shape == (3,) and np.allclose(e, 2.0, atol=1e-9)
    assert energy_per_cycle(t, E, 1.0, skip=2).shape == (1,)
    with pytest.raises(InvalidInputError):
        energy_per_cycle(t, E, 0.0)


def test_observer_on_simulated_trajectory(panda):
    """A real run of manikin.sim.simulation (plain sum, eq. 6): Σ W·V = vᵀB_a v at every step, so
    the observer is non-decreasing and its port-side balance closes to round-off."""
    import pinocchio as pin

    from manikin.ports.frame_ports import Pose6D, Posture
    from manikin.sim.simulation import simulate

    d = panda.create_data()
    pin.framesForwardKinematics(panda.model, d, panda.neutral())
    x0 = d.oMf[panda.frame_id("panda_hand")]

    def target(t):
        return x0 * pin.SE3(pin.exp3(np.array([0, 0, 0.3 * np.sin(3 * t)])), np.array([0.05, 0, 0]))

    ports = [Pose6D(panda, "panda_hand", target, K=20.0, B_c=5.0), Posture(panda, K=0.5, B_c=0.2)]
    traj = simulate(panda, ports, dt=5e-3, duration=0.5)
    obs = observer_from_trajectory(traj)
    assert obs.rule == "rectangle" and obs.energy.shape[1] == 2
    assert obs.passive and np.all(np.diff(obs.total) >= -1e-12)
    assert obs.total[-1] > 0
    assert obs.max_balance_residual < 1e-9 * max(1.0, obs.total[-1])
    assert np.allclose(obs.total, traj.passivity_observer, rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def m50():
    from manikin.model.loading import load_model

    return load_model("manikin_m50", geometry=False)


def test_manikin_m50_certify_1000_and_eq4(m50):
    """Bundled 50th-percentile manikin: the plain sum certified on 1000 seeded configurations,
    the prioritised law flagged with a verified counterexample; eq. 4 with real frames
    (right_palm 6D, right_tool position: same body)."""
    B = np.eye(m50.nv)
    jacs = [
        frame_jacobian_fn(m50, "right_palm", slice(0, 3)),
        frame_jacobian_fn(m50, "eyes", slice(0, 3)),
    ]
    rp = certify(PlainSum(), m50, None, jacs, B, n=1000, seed=0)
    assert rp.passive and rp.min_eigs.size == 1000 and rp.min_eigs.min() > 0
    r = certify(PRIO, m50, None, jacs, B, n=100, seed=0)
    assert not r.passive and r.verified and r.verified_power < -0.05
    q = m50.random_configuration(3, margin=0.1)
    J1 = frame_jacobian_fn(m50, "right_palm")(q)
    J2 = frame_jacobian_fn(m50, "right_tool", slice(0, 3))(q)
    ce = eq4_counterexample(J1, B, J2=J2, arch=PRIO)
    assert not ce.J2_synthetic
    assert ce.power == pytest.approx(-0.25 * ce.g @ ce.g, rel=1e-10) and ce.power < 0


def test_certify_along_a_trajectory(panda):
    """Configurations of a recorded run (instead of random ones)."""
    from manikin.ports.frame_ports import Position
    from manikin.sim.simulation import simulate

    traj = simulate(
        panda,
        [Position(panda, "panda_hand", [0.4, 0.2, 0.5], K=50.0, B_c=10.0)],
        dt=1e-2,
        duration=0.3,
    )
    jacs = [
        frame_jacobian_fn(panda, "panda_hand", slice(0, 3)),
        frame_jacobian_fn(panda, "panda_link4", slice(0, 3)),
    ]
    rp = certify(PlainSum(), None, traj.q, jacs, B_PANDA)
    assert rp.min_eigs.shape == (len(traj.t),) and rp.passive and rp.verified
    r = certify(PRIO, None, traj.q, jacs, B_PANDA)
    assert r.verified
    for k in (0, len(traj.t) // 2, len(traj.t) - 1):  # per-configuration values are recomputable
        Js = [f(traj.q[k]) for f in jacs]
        lam = power_certificate(power_matrix(PRIO, Js, B_PANDA), [3, 3]).min_eig
        assert r.min_eigs[k] == pytest.approx(lam, rel=1e-12, abs=1e-15)
    assert r.worst.min_eig == pytest.approx(r.min_eigs.min())


def test_black_box_maps_identify_architecture(panda):
    """A prioritised controller seen only as wrenches -> joint velocities: the identified power
    matrix equals the architecture's, and its counterexample is confirmed through the box."""
    q = panda.random_configuration(4, margin=0.1)
    Js = [
        frame_jacobian_fn(panda, "panda_hand_tcp", slice(0, 3))(q),
        frame_jacobian_fn(panda, "panda_link8", slice(0, 3))(q),
    ]

    def box(Ws):
        return np.linalg.solve(B_PANDA, PRIO.torque(Js, Ws, B_PANDA))

    bb = black_box_maps(box, Js)
    assert bb.linearity_residual < 1e-10 and np.allclose(bb.v0, 0)
    assert np.allclose(bb.M, power_matrix(PRIO, Js, B_PANDA), atol=1e-12)
    c = power_certificate(bb.M, [3, 3])
    v = box(c.counterexample)
    p = sum(W @ (J @ v) for W, J in zip(c.counterexample, Js, strict=True))
    assert p == pytest.approx(c.min_eig, rel=1e-9) and p < 0
    # a nonlinear box is detected
    bad = black_box_maps(lambda Ws: box(Ws) * (1 + np.linalg.norm(Ws[0])), Js)
    assert bad.linearity_residual > 1e-3


def test_observer_from_rkmk4_trajectory_uses_trapezoid(panda):
    """An RKMK4 run records its integrator in metadata["parameters"]["integrator"]; the observer
    must then use the trapezoid rule.  Reference: the plant's dissipated energy E_Ba = ∫vᵀB_a v
    dt that the simulation integrates with RKMK4 along with the state (independent of the
    sample-based quadrature; Σ W·V = vᵀB_a v for the plain sum on the first-order plant); the
    trapezoid observer matches it far better than the rectangle rule."""
    import pinocchio as pin

    from manikin.ports.frame_ports import Pose6D, Posture
    from manikin.sim.simulation import simulate

    d = panda.create_data()
    pin.framesForwardKinematics(panda.model, d, panda.neutral())
    x0 = d.oMf[panda.frame_id("panda_hand")]

    def target(t):
        return x0 * pin.SE3(pin.exp3(np.array([0, 0, 0.3 * np.sin(3 * t)])), np.array([0.05, 0, 0]))

    ports = [Pose6D(panda, "panda_hand", target, K=20.0, B_c=5.0), Posture(panda, K=0.5, B_c=0.2)]
    traj = simulate(panda, ports, dt=1e-2, duration=0.5, integrator="rkmk4")
    assert traj.metadata["parameters"]["integrator"] == "rkmk4"
    obs = observer_from_trajectory(traj)
    assert obs.rule == "trapezoid"
    ref = np.asarray(traj.E_Ba)
    scale = np.max(np.abs(ref))
    err_obs = np.max(np.abs(obs.total - ref)) / scale
    rect = observer_from_trajectory(traj, rule="rectangle")
    err_rect = np.max(np.abs(rect.total - ref)) / scale
    assert err_obs < 1e-3 and err_obs < 0.1 * err_rect
    # an explicit rule still wins, and the legacy top-level key is still read
    assert observer_from_trajectory({**_as_dict(traj), "metadata": {"integrator": "rk4"}}).rule == (
        "trapezoid"
    )


def _as_dict(traj) -> dict:
    return {"t": traj.t, "W": traj.W, "V": traj.V, "port_names": traj.port_names}


@pytest.mark.parametrize("rule", ["rectangle", "trapezoid"])
def test_observer_long_run_compiled_path_matches_numpy_and_closed_form(rule, monkeypatch):
    """A long run (above the compiled-kernel threshold when numba is installed) equals the numpy
    path to round-off, and both equal the closed-form quadrature of W·V = sin²(t)."""
    import manikin.analysis.passivity as mp

    n = 70_000  # N·Σm = 280 000 entries ≥ _NUMBA_MIN_ENTRIES
    t = np.linspace(0.0, 6.0, n)
    s = np.sin(t)
    W = [np.column_stack([s, np.zeros(n), s]), s]
    V = [np.column_stack([s, np.ones(n), np.zeros(n)]), np.zeros(n)]
    try:
        import numba  # noqa: F401

        assert mp._observer_kernels(n * 4) is not None
    except ImportError:
        pass
    a = passivity_observer(t, W, V, rule=rule, beta2=0.5)
    monkeypatch.setattr(mp, "_NUMBA_MIN_ENTRIES", 1 << 62)  # force numpy
    b = passivity_observer(t, W, V, rule=rule, beta2=0.5)
    for k in ("power", "energy", "total", "port_min"):
        assert np.allclose(getattr(a, k), getattr(b, k), rtol=1e-13, atol=1e-13), k
    assert a.i_min == b.i_min and a.passive == b.passive
    assert a.error_estimate == pytest.approx(b.error_estimate, rel=1e-9, abs=1e-15)
    exact = 0.5 * t - 0.25 * np.sin(2 * t)  # ∫ sin²
    h = t[1] - t[0]
    bound = (h if rule == "rectangle" else h**2) * 1.0
    assert np.max(np.abs(a.total - exact)) < bound
    assert np.all(a.energy[:, 1] == 0.0)


@pytest.mark.parametrize("n", [50, 70_000])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_observer_refuses_non_finite_ports_named(n, bad):
    """NaN / inf anywhere in W or V is refused with the array and index named (both the numpy
    path and the compiled one, even where the other factor is 0)."""
    t = np.arange(n) * 1e-2
    W = [np.ones((n, 3)), np.ones((n, 2))]
    V = [np.zeros((n, 3)), np.ones((n, 2))]
    V[0][n // 2, 1] = bad  # times W = 1
    with pytest.raises(InvalidInputError, match=rf"V_list\[0\].*\[{n // 2}, 1\]"):
        passivity_observer(t, W, V)
    V[0][n // 2, 1] = 0.0
    W[0][n - 1, 2] = bad  # times V = 0 (the last sample: unused by the rectangle rule)
    with pytest.raises(InvalidInputError, match=r"W_list\[0\]"):
        passivity_observer(t, W, V)
    W[0][n - 1, 2] = 1.0
    tt = t.copy()
    tt[-1] = bad
    with pytest.raises(InvalidInputError, match="t "):
        passivity_observer(tt, W, V)


@pytest.mark.parametrize("n", [50, 70_000])
def test_observer_refuses_times_not_increasing_on_both_paths(n):
    """A repeated, decreasing or NaN sample time inside the run is refused on the numpy path and
    on the compiled one (which checks the steps while it integrates)."""
    t0 = np.arange(n) * 1e-2
    W = [np.ones((n, 3)), np.ones((n, 2))]
    V = [np.ones((n, 3)), np.ones((n, 2))]
    for k, val, match in (
        (n // 2, t0[n // 2 - 1], "strictly increasing"),
        (n // 3, t0[n // 3] - 1.0, "strictly increasing"),
        (n // 4, np.nan, rf"t.*\[{n // 4}\]"),
    ):
        t = t0.copy()
        t[k] = val
        with pytest.raises(InvalidInputError, match=match):
            passivity_observer(t, W, V)
    assert passivity_observer(t0, W, V).total[-1] == pytest.approx(5 * (n - 1) * 1e-2)


def test_certify_draws_the_models_random_configurations(m50):
    """certify's configurations are model.random_configuration(seed + k, margin), bitwise."""
    from manikin.analysis.passivity import _draw_configurations

    for margin in (0.0, 0.1, 5.0):
        Q = _draw_configurations(m50, 7, 40, margin)
        ref = np.array([m50.random_configuration(7 + k, margin=margin) for k in range(40)])
        assert np.array_equal(Q, ref)
    with pytest.raises(InvalidInputError):
        _draw_configurations(m50, 0, 3, float("nan"))


@pytest.mark.parametrize(
    "arch",
    [
        PlainSum(),
        ProjectedPotential(),
        ExtendedProjection(damping=1e-10),
        Prioritized(damping=0.0),
        Prioritized(levels=[[0], [1, 2]]),
        Prioritized(levels=[[2], [0], [1]], projector="pinv"),
    ],
    ids=lambda a: repr(a)[:40],
)
def test_certify_batched_equals_one_at_a_time(m50, arch):
    """The stacked power matrices (constant B_a) equal the architecture's own port maps one
    configuration at a time (the same B_a given as a callable takes that general path)."""
    rng = np.random.default_rng(3)
    R = rng.standard_normal((m50.nv, m50.nv))
    B = R @ R.T / m50.nv + 0.5 * np.eye(m50.nv)
    jacs = [
        frame_jacobian_fn(m50, "right_palm", slice(0, 3)),
        frame_jacobian_fn(m50, "eyes", slice(0, 3)),
        frame_jacobian_fn(m50, "left_palm"),
    ]
    a = certify(arch, m50, None, jacs, B, n=60, seed=2)
    b = certify(arch, m50, None, jacs, lambda q: B, n=60, seed=2)
    assert np.allclose(a.min_eigs, b.min_eigs, rtol=1e-11, atol=1e-12 * np.abs(b.min_eigs).max())
    assert a.worst_index == b.worst_index and a.n_negative == b.n_negative
    assert a.verified and b.verified and a.passive == b.passive
    assert a.verified_power == b.verified_power
    for k in (0, 31):  # and each equals power_certificate on the architecture's power matrix
        Js = [f(a.configurations[k]) for f in jacs]
        lam = power_certificate(power_matrix(arch, Js, B), [3, 3, 6]).min_eig
        assert a.min_eigs[k] == pytest.approx(lam, rel=1e-11, abs=1e-12)


def test_certify_batched_singular_task_raises_the_architectures_error(m50):
    """Two identical ports under an exact (damping 0) projector: the batched path defers to the
    architecture, which names the singular task."""
    from manikin.errors import SingularClosedLoopError

    f = frame_jacobian_fn(m50, "right_palm", slice(0, 3))
    with pytest.raises(SingularClosedLoopError, match="singular"):
        certify(
            Prioritized(levels=[[0, 1], [2]], damping=0.0),
            m50,
            None,
            [f, f, f],
            np.eye(m50.nv),
            n=5,
        )
