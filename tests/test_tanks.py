"""Energy tank (manikin.control.tanks): prioritised control made passive by a tank state of the
step.

Independent checks: a scalar closed-form re-derivation of the tanked loop on ℝ² (two position
ports on the same coordinate, the eq. 4 structure row(J2) ⊂ row(J1)) run against the one
control step, the eq. 4 power formula, energy ledgers, and the table-contact bounds of the
prioritised run.
"""

from __future__ import annotations

import copy
import math
import os

import numpy as np
import pinocchio as pin
import pytest

from manikin.analysis.passivity import PortSpring, simulate_ports
from manikin.analysis.tanks import (
    PERIODIC,
    PERIODIC_TANK,
    hold_eq4_inputs_tank,
    periodic_run,
    periodic_springs,
    tank_balance,
)
from manikin.control.architectures import PlainSum, Prioritized
from manikin.control.tanks import (
    EnergyTank,
    TankedArchitecture,
    TankedPrioritized,
    TankError,
)
from manikin.errors import InvalidInputError, ManikinError
from manikin.sim.trajectory import energy_balance

# the periodic counterexample on ℝ²: port 1 and port 2 both on x_0 (row(J2) = row(J1)), springs
# K to targets on 0.1-sinusoids with phases 0 and 5π/4, no port damping, B_a = I, dt = 1e-3
PERIOD, K, AMP, PHASE, DT = 0.1, 100.0, 0.1, 5 * np.pi / 4, 1e-3
TANK = dict(T_init=0.05, T_min=0.005, T_max=0.1, fill_fraction=0.5)


def _springs(B_c: float = 0.0):
    w = 2 * np.pi / PERIOD
    J = np.array([[1.0, 0.0]])

    def spring(ph):
        def target(t):
            return np.array([AMP * np.sin(w * t + ph)]), np.array([AMP * w * np.cos(w * t + ph)])

        return PortSpring(lambda q: J @ q, lambda q: J, target, K * np.eye(1), B_c * np.eye(1))

    return [spring(0.0), spring(PHASE)]


def _reference(ncycles: int, arch: str, tank: dict | None = None):
    """The same loop written out in scalars: v_0 = W_1 + c W_2 (c = 0 prioritised: Π_1ᵀJ_2ᵀ = 0;
    c = 1 plain; c = γ tanked), v_1 = 0; P_arch = (1 − γ) W_2 v_0; tank by its definition
    (smoothstep gate, fill ρ v_0², cap at T_max, one-step veto to γ = 1 if T would go < 0).
    Returns (port energy ∫(W_1+W_2) v_0, min over samples, x_0 samples, tank T samples,
    number of γ = 0 steps, augmented-balance residual, scale)."""
    w = 2 * math.pi / PERIOD
    n = int(round(ncycles * PERIOD / DT))
    x, E, Emin, Eba, Efill = 0.0, 0.0, 0.0, 0.0, 0.0
    xs, Ts = [x], []
    if tank is not None:
        T, Tmin, Tmax, rho = tank["T_init"], tank["T_min"], tank["T_max"], tank["fill_fraction"]
        band = 0.1 * (Tmax - Tmin)
        T0 = T
    kept = 0
    for k in range(n):
        t = k * DT
        W1 = K * (AMP * math.sin(w * t) - x)
        W2 = K * (AMP * math.sin(w * t + PHASE) - x)
        if arch == "prio":
            v = W1
        elif arch == "plain":
            v = W1 + W2
        else:
            if T <= Tmin:
                g = 1.0
            else:
                s = (Tmin + band - T) / band
                g = 0.0 if s <= 0 else s * s * (3 - 2 * s)
            for _ in range(2):
                v = (1 - g) * W1 + g * (W1 + W2)
                p_arch = (W1 + W2) * v - v * (W1 + g * W2)
                fill = rho * v * v
                Tn = T + DT * (fill + p_arch)
                if Tn < 0 and g < 1.0:
                    g = 1.0
                    continue
                break
            if Tn > Tmax:
                fill -= (Tn - Tmax) / DT
                Tn = Tmax
            kept += g == 0.0
            Ts.append(T)
            Efill += DT * fill
            T = Tn
        E += DT * (W1 + W2) * v
        Eba += DT * v * v
        Emin = min(Emin, E)
        x += DT * v
        xs.append(x)
    if tank is None:
        return E, Emin, np.array(xs), None, 0, 0.0, 1.0
    Ts.append(T)
    res = E - ((T - T0) + (Eba - Efill))
    return E, Emin, np.array(xs), np.array(Ts), kept, res, abs(E) + abs(T - T0) + Eba


# ---------------------------------------------------------------------------------------------
# the periodic counterexample
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def periodic_runs():
    springs = _springs()
    T = 5 * PERIOD
    out = {}
    for name, arch in (
        ("prio", Prioritized(damping=0.0)),
        ("tank", TankedPrioritized(damping=0.0, **TANK)),
    ):
        out[name] = simulate_ports(arch, None, np.zeros(2), springs, np.eye(2), T, DT)
    return out


def test_step_matches_the_scalar_reference(periodic_runs):
    """The one control step with the tank (matrix path: port maps, LU, P_arch channel, the
    step's hooks) equals the scalar re-derivation to 1e-12 over 5 cycles, tank level included;
    so does the prioritised run."""
    _, _, xs, Ts, kept, _, _ = _reference(5, "tank", TANK)
    tr = periodic_runs["tank"].trajectory
    np.testing.assert_allclose(tr.q[:, 0], xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.channels["tank_T"], Ts, rtol=0, atol=1e-12)
    assert np.abs(tr.q[:, 1]).max() == 0.0
    assert int(np.sum(tr.channels["tank_gamma"][:-1] == 0.0)) == kept
    _, _, xp, _, _, _, _ = _reference(5, "prio")
    np.testing.assert_allclose(periodic_runs["prio"].trajectory.q[:, 0], xp, atol=1e-12)


def test_periodic_prioritised_generates_tank_bounds_it(periodic_runs):
    """Prioritised: the ports deliver net energy cycle after cycle.  Tanked: the ports' supply
    stays above −T(0) (springs outside the ports; fill from the plant only since B_c = 0), and
    the targets' supply above −S_aug(0); T ∈ [0, T_max]; the tank ledger closes to round-off;
    the targets-side balance to the Euler accuracy of the springs (as without the tank)."""
    obs_p = periodic_runs["prio"].observer.total
    assert obs_p[-1] < -3.0  # ≈ −1 J per 0.1 s cycle after the transient
    run = periodic_runs["tank"]
    tb = tank_balance(run.trajectory)
    assert tb.port_min_margin >= -1e-9 * TANK["T_init"]
    assert tb.min_margin >= -1e-9 * tb.S_aug0
    assert 0.0 <= tb.min_T and run.trajectory.channels["tank_T"].max() <= TANK["T_max"]
    assert tb.port_relative_residual <= 1e-12
    # the observer of passivity.simulate_ports is the same port energy
    np.testing.assert_allclose(run.observer.total.min() + TANK["T_init"], tb.port_min_margin)
    eb = energy_balance(run.trajectory)
    np.testing.assert_allclose(tb.residual, eb.residual, atol=1e-12 * abs(tb.supplied))
    ch = run.trajectory.channels
    np.testing.assert_allclose(ch["E_tank_drawn"], -ch["E_arch"], atol=1e-12)
    np.testing.assert_allclose(
        ch["tank_T"] - ch["tank_T"][0],
        ch["E_tank_fill"] - ch["E_tank_drawn"],
        atol=1e-12,
    )
    np.testing.assert_allclose(ch["tank_x"] ** 2 / 2, ch["tank_T"], rtol=1e-12)


def test_periodic_10k_cycles_bounded():
    """10⁴ cycles (period 0.1 s, 10⁶ steps, dt = 1e-3) of the scalar reference (equal to the
    step to 1e-12, test above): prioritised generates energy without bound, the tanked loop's
    port supply stays ≥ −T(0) to 1e-9 relative, the augmented balance closes to ≤ 1e-6."""
    n = 10_000
    E_p, Emin_p, *_ = _reference(200, "prio")
    assert E_p < -150.0  # about −1 J per cycle: over 10⁴ cycles below any −β²
    E, Emin, _, Ts, kept, res, scale = _reference(n, "tank", TANK)
    assert Emin >= -TANK["T_init"] * (1 + 1e-9)
    assert Ts.min() >= 0.0 and Ts.max() <= TANK["T_max"]
    assert abs(res) <= 1e-6 * scale
    assert 0 < kept < n * int(round(PERIOD / DT))


# ---------------------------------------------------------------------------------------------
# the periodic counterexample run by manikin.simulate itself (analysis.tanks.periodic_run;
# analyses/tank_periodic.py runs the same for 10⁴ cycles)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def simulate_runs():
    """periodic_run: the tanked law for 20 cycles (2000 steps of manikin.simulate)."""
    assert PERIODIC == dict(period=PERIOD, K=K, amp=AMP, phase=PHASE, dt=DT)
    assert PERIODIC_TANK == TANK
    return {"tank": periodic_run(TankedPrioritized(damping=0.0, **TANK), 20)}


def test_periodic_run_is_the_counterexample(simulate_runs):
    """periodic_run (the analyses script's run) equals the scalar re-derivation to 1e-12 over
    20 cycles, tank level and gate included."""
    _, Emin, xs, Ts, kept, _, _ = _reference(20, "tank", TANK)
    tr = simulate_runs["tank"]
    np.testing.assert_allclose(tr.q[:, 0], xs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.channels["tank_T"], Ts, rtol=0, atol=1e-12)
    assert int(np.sum(tr.channels["tank_gamma"][:-1] == 0.0)) == kept
    tb = tank_balance(tr)
    np.testing.assert_allclose(tb.port_min_margin - TANK["T_init"], Emin, atol=1e-12)


def test_simulate_port_energy_bounded_by_the_tank(simulate_runs):
    """manikin.simulate over 20 cycles: the ports' supplied energy ∫ Σ WᵀV (rectangle rule of
    the recorded W, V) stays ≥ −T(0) to 1e-9 relative while the tank is drawn down to the
    gate (γ > 0 on most steps, T ≥ 0, T ≤ T_max)."""
    tr = simulate_runs["tank"]
    tb = tank_balance(tr)
    P = tr.port_power.sum(axis=1)
    E = np.concatenate([[0.0], np.cumsum(P[:-1] * np.diff(tr.t))])
    assert E.min() >= -TANK["T_init"] * (1 + 1e-9)
    assert E.min() < -0.5 * TANK["T_init"]  # the bound is approached, not trivially far
    assert tb.min_T >= 0.0 and tr.channels["tank_T"].max() <= TANK["T_max"]
    assert 0.0 < tb.kept_fraction < 0.1
    assert np.all(tr.channels["P_tank_drawn"] == -tr.channels["P_arch"])


def test_discrete_balance_closes(simulate_runs):
    """The discrete balance (eq. 9.3) of manikin + springs + tank, from the recorded states
    (errors, stored energy, tank level), the recorded powers (W, V, D_Ba, fill) and the targets'
    own displacement, closes to ≤ 1e-6 relative (round-off in fact) where the rectangle-rule
    balance is off by the springs' Euler error; that error is the reported euler_spring term."""
    tr = simulate_runs["tank"]
    tb = tank_balance(tr, periodic_springs())
    assert tb.discrete_relative_residual <= 1e-9
    assert tb.relative_residual > 1e-3  # the rectangle rule: O(h)
    assert abs(tb.euler_spring) > 1e-3 * abs(tb.discrete_supplied)
    # the same with the SpringPort objects of the run as targets
    from manikin.analysis.passivity import _vector_space_model

    m = _vector_space_model(2)
    ports = [s.port(m, name=f"spring{i}") for i, s in enumerate(periodic_springs())]
    assert tank_balance(tr, ports).discrete_residual == tb.discrete_residual


def test_discrete_balance_is_not_circular(simulate_runs):
    """The discrete balance fails when one of its independent inputs is wrong: a target 1 mrad
    out of phase (the targets' displacement), a port velocity recorded 1e-4 too large (the
    integrator's Δx = h V), a tank level shifted by 1 µJ."""
    tr = simulate_runs["tank"]
    wrong = periodic_springs(params={"phase": PHASE + 1e-3})
    assert tank_balance(tr, [periodic_springs()[0], wrong[1]]).discrete_relative_residual > 1e-4
    tampered = copy.deepcopy(tr)
    tampered.V["spring0"] = tampered.V["spring0"] * (1 + 1e-4)
    assert tank_balance(tampered, periodic_springs()).discrete_relative_residual > 1e-6
    tampered = copy.deepcopy(tr)
    tampered.channels["tank_T"] = tampered.channels["tank_T"].copy()
    tampered.channels["tank_T"][-1] += 1e-6
    assert abs(tank_balance(tampered, periodic_springs()).discrete_residual + 1e-6) < 1e-12


def test_euler_spring_term_is_first_order():
    """euler_spring (the explicit step's spring-force lag, eq. 9.3) halves with h while the
    discrete balance stays at round-off: the only O(h) part of the balance (a tank large
    enough not to gate, so the runs at the three steps are the same law; port damping 0.5)."""
    arch = TankedPrioritized(damping=0.0, T_init=100.0, T_min=1.0, T_max=100.0)
    terms = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        tr = periodic_run(arch, 3, dt=dt, B_c=0.5)
        tb = tank_balance(tr, periodic_springs(B_c=0.5))
        assert tb.kept_fraction == 1.0
        assert tb.discrete_relative_residual <= 1e-9
        terms.append(tb.euler_spring)
    r1, r2 = terms[0] / terms[1], terms[1] / terms[2]
    assert 1.8 < r1 < 2.2 and 1.8 < r2 < 2.2


def test_tank_balance_bad_input(simulate_runs):
    tr = simulate_runs["tank"]
    with pytest.raises(InvalidInputError, match="one target per port"):
        tank_balance(tr, periodic_springs()[:1])
    with pytest.raises(InvalidInputError, match="callable"):
        tank_balance(tr, [1.0, 2.0])
    short = periodic_run(TankedPrioritized(damping=0.0, **TANK), 1, record=False)
    with pytest.raises(InvalidInputError, match="record=True"):
        tank_balance(short, periodic_springs())
    with pytest.raises(InvalidInputError, match="no tank channels"):
        tank_balance(periodic_run(Prioritized(damping=0.0), 1), periodic_springs())


@pytest.mark.skipif(
    os.environ.get("MANIKIN_TANK_10K") != "1",
    reason="10⁶ steps of manikin.simulate (18 CPU-min, 70 min wall on the shared 2-core "
    "machine); set MANIKIN_TANK_10K=1 "
    "(analyses/tank_periodic.py runs the same and prints the figures)",
)
def test_simulate_10k_cycles():
    """10⁴ cycles of manikin.simulate (analyses/tank_periodic.py): port energy ≥ −T(0) to 1e-9
    relative, discrete balance ≤ 1e-6 relative."""
    tr = periodic_run(TankedPrioritized(damping=0.0, **TANK), 10_000)
    tb = tank_balance(tr, periodic_springs())
    assert tb.port_min_margin >= -1e-9 * TANK["T_init"]
    assert tb.discrete_relative_residual <= 1e-6
    assert tb.min_T >= 0.0


# ---------------------------------------------------------------------------------------------
# eq. 4: the adversary's held inputs
# ---------------------------------------------------------------------------------------------
def test_eq4_held_inputs_bounded_by_the_tank():
    """eq. 4 re-solved at every step (¼gᵀB⁻¹g = 1 W) on ℝ³ with J2 = 2·J1-row: prioritised
    alone supplies −1 W for ever (−10 J over 10 s); with the tank the port supply stays
    ≥ −T(0) to 1e-9 relative over 10⁴ steps, T ≥ 0, and ∫P = ΔT + ∫(D_Ba − P_fill) closes
    to 1e-9.  The gate settles at γ = ½ where the held inputs stop moving the plant
    (Γ = (γ − ½) g)."""
    B = np.diag([1.0, 2.0, 3.0])
    J1 = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -1.0]])

    def jac1(q):
        return J1

    def jac2(q):
        return 2.0 * J1[:1]

    arch = TankedPrioritized(damping=0.0, T_init=0.5, T_min=0.05, T_max=1.0)
    run = hold_eq4_inputs_tank(arch, None, np.zeros(3), jac1, jac2, B, 10.0, 1e-3)
    np.testing.assert_allclose(run.P[0], -1.0, rtol=1e-12)  # −¼ gᵀB⁻¹g at γ = 0
    assert run.E.min() >= -0.5 * (1 + 1e-9)
    assert run.T.min() >= 0.0
    res, rel = run.balance_residual()
    assert rel <= 1e-9
    assert abs(run.gamma[-1] - 0.5) < 1e-3
    assert arch.T == 0.5  # the user's object is not the running copy


# ---------------------------------------------------------------------------------------------
# no conflict: the tank never gates
# ---------------------------------------------------------------------------------------------
def test_no_conflict_equals_prioritised():
    """Tasks on B_a-orthogonal coordinates (J1 B⁻¹ J2ᵀ = 0): the projection changes nothing,
    P_arch = 0, the tank only fills and never gates; q equals the prioritised run to 1e-12."""
    w = 2 * np.pi / PERIOD

    def spring(J, ph):
        def target(t):
            return np.array([AMP * np.sin(w * t + ph)]), np.array([AMP * w * np.cos(w * t + ph)])

        return PortSpring(lambda q: J @ q, lambda q: J, target, K * np.eye(1), 2.0 * np.eye(1))

    springs = [spring(np.array([[1.0, 0.0, 0.0]]), 0.0), spring(np.array([[0.0, 1.0, 0.0]]), 1.0)]
    B = np.diag([1.0, 2.0, 0.5])
    tp = simulate_ports(Prioritized(damping=0.0), None, np.zeros(3), springs, B, 0.3, DT)
    arch = TankedPrioritized(damping=0.0, T_init=0.05, T_min=0.01, T_max=0.2)
    tt = simulate_ports(arch, None, np.zeros(3), springs, B, 0.3, DT)
    ch = tt.trajectory.channels
    assert np.all(ch["tank_gamma"] == 0.0)
    assert np.abs(ch["P_arch"]).max() <= 1e-12
    np.testing.assert_allclose(tt.q, tp.q, rtol=0, atol=1e-12)
    assert ch["tank_T"][-1] > ch["tank_T"][0]  # filled by the dissipation (port B_c here)


# ---------------------------------------------------------------------------------------------
# contacts: the README tour's lean-on-table setup
# ---------------------------------------------------------------------------------------------
def _tour_setup():
    from manikin.constraints.stage import ConstraintStage, Contacts
    from manikin.model.loading import load_model
    from manikin.ports.frame_ports import Pose6D, Posture
    from manikin.scene.description import load_scene

    model = load_model("manikin_m50")
    scene = load_scene("table")
    q0 = model.neutral()
    data = model.model.createData()
    pin.framesForwardKinematics(model.model, data, q0)
    start = data.oMf[model.model.getFrameId("right_palm")]
    target = pin.SE3(start.rotation, np.array([0.45, -0.22, 0.72]))  # 3 cm under the top
    ports = [
        Pose6D(model, "right_palm", target, K=100.0, B_c=20.0, name="hand"),
        Posture(model, q0, K=5.0, B_c=1.0, name="posture"),
    ]
    stage = ConstraintStage(model, contacts=Contacts.from_scene(model, scene))
    return model, ports, stage, q0


def test_tank_on_the_table_keeps_contacts():
    """Prioritized(levels=[[0], [1]]) with a tank, leaning on the table: no penetration beyond
    1 mm, complementarity ≤ 1e-7, the table holds; the tank stays in [0, T_max]; the
    augmented ledger closes (the tank's part exactly, the rest as the step's own balance)."""
    from manikin.sim.simulation import simulate

    model, ports, stage, q0 = _tour_setup()
    arch = TankedArchitecture(Prioritized(levels=[[0], [1]]), T_init=0.02, T_min=0.002, T_max=0.05)
    traj = simulate(
        model, ports, constraints=stage, dt=1e-3, duration=0.6, architecture=arch, q0=q0
    )
    assert traj.status == "ok"
    assert np.nanmin(traj.min_distance) >= -1e-3
    assert traj.complementarity.max() <= 1e-7
    assert (traj.lam.max(axis=1) > 0.0).sum() > 100
    tb = tank_balance(traj)
    assert 0.0 <= tb.min_T and traj.channels["tank_T"].max() <= 0.05
    assert tb.min_margin >= -1e-9 * tb.S_aug0
    eb = energy_balance(traj)
    assert eb.relative_residual <= 2e-3
    np.testing.assert_allclose(tb.residual, eb.residual, atol=1e-9 * abs(tb.supplied))
    assert traj.metadata["parameters"]["architecture"] == "tanked_prioritized"


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(T_min=1.0, T_max=1.0, T_init=1.0), "below T_max"),
        (dict(T_min=2.0, T_max=1.0, T_init=1.0), "below T_max"),
        (dict(T_min=-0.1), "negative"),
        (dict(T_max=-1.0), "negative"),
        (dict(T_init=-1.0), "negative"),
        (dict(T_init=20.0), "T_init"),
        (dict(fill_fraction=1.5), r"\[0, 1\]"),
        (dict(fill_fraction=-0.1), r"\[0, 1\]"),
        (dict(fill_fraction=float("nan")), r"\[0, 1\]"),
        (dict(T_min=float("inf")), "finite"),
        (dict(band=0.0), "band"),
        (dict(band=100.0), "band"),
        (dict(T_min="low"), "not a number"),
    ],
)
def test_bad_tank_parameters(kw, match):
    with pytest.raises(TankError, match=match) as ei:
        EnergyTank(**kw)
    assert isinstance(ei.value, ManikinError)
    with pytest.raises(TankError):
        TankedPrioritized(**kw)


def test_bad_architecture_combinations():
    from manikin.control.architectures import ProjectedPotential
    from manikin.control.step import ControlStep

    with pytest.raises(TankError, match="internal potential"):
        TankedArchitecture(ProjectedPotential())
    with pytest.raises(TankError, match="already tanked"):
        TankedArchitecture(TankedPrioritized())
    with pytest.raises(TankError, match="Architecture"):
        TankedArchitecture("prioritized")
    with pytest.raises(TankError, match="either"):
        TankedArchitecture(Prioritized(), EnergyTank(), T_min=0.2)
    from manikin.analysis.passivity import _vector_space_model

    m = _vector_space_model(2)
    ports = [s.port(m, name=f"s{i}") for i, s in enumerate(_springs())]
    with pytest.raises(InvalidInputError, match="euler"):
        ControlStep(m, ports, dt=1e-3, architecture=TankedPrioritized(), integrator="rkmk4")
    # the plain-sum blend at γ = 1 is the plain sum
    arch = TankedPrioritized(T_init=0.1, T_min=0.1, T_max=1.0)
    assert arch.gamma == 1.0
    Js = [np.array([[1.0, 0.0]]), np.array([[1.0, 1.0]])]
    Ws = [np.array([0.3]), np.array([-0.7])]
    np.testing.assert_array_equal(
        arch.torque(Js, Ws, np.eye(2)), PlainSum().torque(Js, Ws, np.eye(2))
    )


def test_control_step_advances_its_own_tank():
    """ControlStep.step integrates the tank too (outside simulate), equal to simulate's."""
    from manikin.analysis.passivity import _vector_space_model
    from manikin.control.step import ControlStep
    from manikin.sim.simulation import simulate

    m = _vector_space_model(2)
    ports = [s.port(m, name=f"s{i}") for i, s in enumerate(_springs())]
    arch = TankedPrioritized(damping=0.0, **TANK)
    step = ControlStep(m, ports, dt=DT, architecture=arch, plant="first")
    q = np.zeros(2)
    for k in range(150):
        q, _ = step.step(q, k * DT)
    traj = simulate(m, ports, dt=DT, duration=150 * DT, architecture=arch, plant="first")
    np.testing.assert_allclose(q, traj.q[-1], atol=1e-13)
    assert step._loop.arch.T == pytest.approx(traj.channels["tank_T"][-1], abs=1e-13)
    assert step._loop.arch is not arch and arch.T == TANK["T_init"]


class _CountingTank(TankedPrioritized):
    """TankedPrioritized whose step counts the P_arch evaluations it computes (cache misses of
    the general loop's ``architecture_powers``: Γ_arch from the step's torque map or from
    ``arch.torque``), see :func:`_count_power_evaluations`."""

    calls = 0


@pytest.fixture
def _count_power_evaluations(monkeypatch):
    """Count, for a _CountingTank step, the calls of ``architecture_powers`` that compute the
    powers (not the ones that return the value state_veto computed at the same (q, v))."""
    from manikin.control.step import _GeneralLoop

    original = _GeneralLoop.architecture_powers

    def counted(self, q, v, W):
        c = self._state_powers
        if isinstance(self.arch, _CountingTank) and not (
            c is not None and c[0] is q and c[1] is v
        ):
            _CountingTank.calls += 1
        return original(self, q, v, W)

    monkeypatch.setattr(_GeneralLoop, "architecture_powers", counted)


def test_p_arch_computed_once_per_step(_count_power_evaluations):
    """The step evaluates P_arch (Γ_arch = arch.torque) once per step: the veto's value is the
    one the tank integrates and simulate records; a vetoed step (γ → 1, loop closed again)
    evaluates it once more, at its new velocity.  Same results as TankedPrioritized."""
    from manikin.analysis.passivity import _vector_space_model
    from manikin.control.step import ControlStep

    m = _vector_space_model(2)
    ports = [s.port(m, name=f"s{i}") for i, s in enumerate(periodic_springs())]
    n = 300
    qs = []
    for cls in (_CountingTank, TankedPrioritized):
        step = ControlStep(m, ports, dt=DT, architecture=cls(damping=0.0, **TANK), plant="first")
        _CountingTank.calls = 0
        q = np.zeros(2)
        for k in range(n):
            q, _ = step.step(q, k * DT)
        qs.append((q, step._loop.arch.T))
        if cls is _CountingTank:
            vetoes = step._loop.arch.vetoes
            assert vetoes > 0
            assert _CountingTank.calls == n + vetoes
    assert qs[0][0].tobytes() == qs[1][0].tobytes() and qs[0][1] == qs[1][1]
    _CountingTank.calls = 0
    tr = periodic_run(_CountingTank(damping=0.0, **TANK), n * DT / PERIOD)
    ref = periodic_run(TankedPrioritized(damping=0.0, **TANK), n * DT / PERIOD)
    assert np.array_equal(tr.q, ref.q)
    assert np.array_equal(tr.channels["P_arch"], ref.channels["P_arch"])
    ch, tank = tr.channels, EnergyTank(**TANK)
    pairs = zip(ch["tank_gamma"], ch["tank_T"], strict=True)
    vetoed = sum(g == 1.0 and tank.gate(T) < 1.0 for g, T in pairs)
    assert vetoed > 0
    assert _CountingTank.calls == (n + 1) + vetoed  # one per row, two on a vetoed row


def test_view_prints_the_tank_and_writes_its_plot(tmp_path, capsys):
    """manikin view on a tanked run: a one-line tank summary and <html>.tank.png beside the
    HTML (refused when it exists, without --overwrite)."""
    from manikin.sim.simulation import simulate
    from manikin.viz import viewer as viz

    model, ports, _stage, q0 = _tour_setup()
    arch = TankedArchitecture(Prioritized(levels=[[0], [1]]), T_init=0.02, T_min=0.002, T_max=0.05)
    traj = simulate(model, ports, dt=1e-3, duration=0.03, architecture=arch, q0=q0)
    npz = traj.save(tmp_path / "run.npz")
    out = tmp_path / "run.html"
    assert viz.run_view(npz, html=out) == 0
    text = capsys.readouterr().out
    assert "energy tank: min T = " in text and "strict priority kept" in text
    png = tmp_path / "run.tank.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from manikin.viz.tanks import plot_tank

    with pytest.raises(InvalidInputError, match="exists"):
        plot_tank(traj, png)
