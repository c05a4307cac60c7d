"""Energy tanks: a prioritised (or any non-passive) architecture made passive by a tank state.

A strict priority (eq. 2) makes the port power matrix non-symmetric: through the projection the
controller can *generate* energy at the ports (eq. 4; the periodic counterexample).  The
architecture's power channel of the one control step (docs/control.md §7),

    P_arch = Σ_i W_iᵀ J_i v − vᵀ Γ_arch(W),

is the power the projection absorbs (P_arch < 0: the power it injects).  The tank is a virtual
energy store ``T = ½ x_t²`` (x_t the tank state) that pays for what the projection injects and
is refilled by a fraction ρ of the dissipation (Dietrich, Ott & Stramigioli 2016; Califano et al.
2022; Tveter et al. 2026):

    dT/dt = P_fill + P_arch,       P_fill = ρ (vᵀB_a v + Σ_i (r_i − V_i)ᵀ B_c,i (r_i − V_i))

(less whatever would push T above ``T_max``: that part stays dissipated).  When T falls towards
``T_min`` the projection is relaxed toward the plain sum (passive, P_arch = 0):

    Γ = (1 − γ) Γ_inner(W) + γ Σ_i J_iᵀ W_i,     γ = gate(T) ∈ [0, 1],

γ = 1 for T ≤ T_min, γ = 0 for T ≥ T_min + band, a C¹ smoothstep in between; then
``P_arch = (1 − γ) P_inner``.  The storage ``S_aug = Σ ½ eᵀKe + T`` satisfies
``Σ W_iᵀ r_i ≥ dS_aug/dt`` (targets' supply), hence ``∫ supply ≥ −S_aug(0)`` (docs/passivity.md,
"Energy tank").

The tank is a state of the step: :class:`TankedArchitecture` is an
:class:`~manikin.control.architectures.Architecture` of :class:`~manikin.sim.simulation.ControlStep`
(with contacts and limits); the step integrates the tank with its own Euler step,
``T⁺ = T + h (P_fill + P_arch)``, with the same P_arch it integrates into ``E_arch``, and records
the channels ``tank_T``, ``tank_x``, ``tank_gamma``, ``P_tank_fill``, ``P_tank_drawn`` (= −P_arch),
``E_tank_fill``, ``E_tank_drawn`` (:func:`tank_balance` closes the augmented balance).
Each :class:`ControlStep` works on its own copy (:meth:`TankedArchitecture.begin_run`), so the
object a user passes is never modified; ``step._loop.arch`` is the running copy.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from manikin.control.architectures import Architecture, PlainSum, Prioritized
from manikin.errors import InvalidInputError

__all__ = [
    "TankError",
    "EnergyTank",
    "TankedArchitecture",
    "TankedPrioritized",
    "TANK_CHANNELS",
]

#: the per-sample channels a tanked run records (Trajectory.add_channel)
TANK_CHANNELS = (
    "tank_T",
    "tank_x",
    "tank_gamma",
    "P_tank_fill",
    "P_tank_drawn",
    "E_tank_fill",
    "E_tank_drawn",
)


class TankError(InvalidInputError):
    """Bad tank parameters (levels, fill fraction, band)."""


def _level(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TankError(f"{name} = {value!r} is not a number (an energy in J).") from None
    if not math.isfinite(x):
        raise TankError(f"{name} = {value!r} must be a finite energy in J.")
    if x < 0.0:
        raise TankError(
            f"{name} = {value!r} is negative: a tank level is an energy T = ½ x_t² ≥ 0 (J); "
            "give a level ≥ 0."
        )
    return x


@dataclass(frozen=True)
class EnergyTank:
    """Tank parameters (energies in J).

    T_init: initial level ``T(0)`` (``T_min ≤ T_init ≤ T_max``); T_min: level at which the
    projection is fully relaxed (γ = 1), a reserve for the last step's draw; T_max: the most the
    tank holds (bounds what it can release); fill_fraction ρ ∈ [0, 1]: the share of the port and
    plant dissipation put into the tank; band: width (J) of the gate's ramp above T_min
    (default ``0.1 (T_max − T_min)``; ``0 < band ≤ T_max − T_min``); fill_from_ports: also
    fill from the port dampers' dissipation ``Σ (r_i − V_i)ᵀB_c,i(r_i − V_i)`` (True), or from
    the plant's ``vᵀB_a v`` only (False: then also the *port-side* observer ∫ Σ W_iᵀV_i is
    bounded by −T(0), not only the targets' supply by −S_aug(0)).
    """

    T_init: float = 1.0
    T_min: float = 0.1
    T_max: float = 10.0
    fill_fraction: float = 0.5
    band: float | None = None
    fill_from_ports: bool = True

    def __post_init__(self) -> None:
        T_min = _level("T_min", self.T_min)
        T_max = _level("T_max", self.T_max)
        T_init = _level("T_init", self.T_init)
        if not T_min < T_max:
            raise TankError(
                f"T_min = {T_min} J must be below T_max = {T_max} J (the gate relaxes the "
                "projection at T_min, the tank holds at most T_max); give T_min < T_max."
            )
        if not T_min <= T_init <= T_max:
            raise TankError(
                f"T_init = {T_init} J must lie in [T_min, T_max] = [{T_min}, {T_max}] J."
            )
        try:
            rho = float(self.fill_fraction)
        except (TypeError, ValueError):
            raise TankError(f"fill_fraction = {self.fill_fraction!r} is not a number.") from None
        if not (math.isfinite(rho) and 0.0 <= rho <= 1.0):
            raise TankError(
                f"fill_fraction = {self.fill_fraction!r} must lie in [0, 1]: the share of the "
                "dissipated power put into the tank (more than all of it would create energy)."
            )
        band = 0.1 * (T_max - T_min) if self.band is None else self.band
        try:
            band = float(band)
        except (TypeError, ValueError):
            raise TankError(f"band = {self.band!r} is not a number (J).") from None
        if not (math.isfinite(band) and 0.0 < band <= T_max - T_min):
            raise TankError(
                f"band = {self.band!r} J must satisfy 0 < band ≤ T_max − T_min = {T_max - T_min} J."
            )
        for k, v in (("T_min", T_min), ("T_max", T_max), ("T_init", T_init)):
            object.__setattr__(self, k, v)
        object.__setattr__(self, "fill_fraction", rho)
        object.__setattr__(self, "band", band)

    def gate(self, T: float) -> float:
        """γ(T) ∈ [0, 1]: 1 at or below T_min (plain sum), 0 at or above T_min + band (the
        inner architecture), the smoothstep ``3s² − 2s³``, ``s = (T_min + band − T)/band``,
        in between."""
        if T <= self.T_min:
            return 1.0
        s = (self.T_min + self.band - T) / self.band
        if s <= 0.0:
            return 0.0
        return s * s * (3.0 - 2.0 * s)

    def update(self, T: float, p_arch: float, dissipation: float, h: float) -> tuple[float, float]:
        """One Euler step of the tank: (T⁺, admitted fill power P_fill) with
        ``T⁺ = min(T_max, T + h (ρ D + P_arch))`` and ``P_fill = ρ D − (excess above T_max)/h``,
        so that ``T⁺ − T = h (P_fill + P_arch)`` and ``P_fill ≤ ρ D ≤ D`` (D ≥ 0 the
        dissipated power [W], P_arch [W], h [s])."""
        fill = self.fill_fraction * dissipation
        raw = T + h * (fill + p_arch)
        if raw > self.T_max:
            fill -= (raw - self.T_max) / h
            raw = self.T_max
        return raw, fill


class TankedArchitecture(Architecture):
    """An architecture whose power matrix is not PSD (default :class:`Prioritized`) with an
    energy tank (module docstring): ``Γ = (1 − γ) Γ_inner + γ Σ J_iᵀ W_i``, γ = gate(T).

    Parameters: ``inner`` the architecture to make passive (no internal potential channel);
    ``tank`` an :class:`EnergyTank` or None, or its fields as keywords (``T_init``, ``T_min``,
    ``T_max``, ``fill_fraction``, ``band``).  Needs the first-order plant and Euler
    (the tank's Euler step is the step's).

    State (of the running copy, :meth:`begin_run`): ``T`` (J), ``gamma``, ``E_fill``,
    ``E_drawn`` (J accumulated before the current step).
    """

    name = "tanked"
    plain_port_maps = False

    def __init__(
        self, inner: Architecture | None = None, tank: EnergyTank | None = None, **tank_kwargs
    ) -> None:
        if inner is None:
            inner = Prioritized()
        if not isinstance(inner, Architecture):
            raise TankError(
                "inner must be a manikin.control.architectures.Architecture, got "
                f"{type(inner).__name__}."
            )
        if isinstance(inner, TankedArchitecture):
            raise TankError("inner is already tanked; give the architecture without its tank.")
        if type(inner).internal_map is not Architecture.internal_map:
            raise TankError(
                f"{type(inner).__name__} has an internal potential channel; the tank gates a "
                "projection of the port wrenches (use Prioritized, or a ProjectedPotential "
                "without the tank)."
            )
        if tank is not None and tank_kwargs:
            raise TankError("give either tank=EnergyTank(...) or its fields as keywords.")
        if tank is None:
            tank = EnergyTank(**tank_kwargs)
        if not isinstance(tank, EnergyTank):
            raise TankError(
                f"tank must be a manikin.control.tanks.EnergyTank, got {type(tank).__name__}."
            )
        self.inner = inner
        self.tank = tank
        self.name = f"tanked_{inner.name}"
        self._plain = PlainSum()
        self._reset()

    def _reset(self) -> None:
        self.T = self.tank.T_init
        self.gamma = self.tank.gate(self.T)
        self.E_fill = 0.0
        self.E_drawn = 0.0
        self.vetoes = 0
        self._pending: tuple[float, float, float] | None = None
        self._last_update: tuple | None = None

    # -- the architecture ---------------------------------------------------------------------
    def torque(self, Js, Ws, B_a, grad_U=None):
        if grad_U is not None:
            raise InvalidInputError(
                f"{self.name} has no internal potential channel (the tank gates the wrenches' "
                "projection)."
            )
        g = self.gamma
        if g == 0.0:
            return self.inner.torque(Js, Ws, B_a)
        if g == 1.0:
            return self._plain.torque(Js, Ws, B_a)
        return (1.0 - g) * self.inner.torque(Js, Ws, B_a) + g * self._plain.torque(Js, Ws, B_a)

    def port_maps(self, Js, B_a):
        g = self.gamma
        if g == 0.0:
            return self.inner.port_maps(Js, B_a)
        if g == 1.0:
            return self._plain.port_maps(Js, B_a)
        Ni = self.inner.port_maps(Js, B_a)
        Np = self._plain.port_maps(Js, B_a)
        return [(1.0 - g) * a + g * b for a, b in zip(Ni, Np, strict=True)]

    # -- the state hooks of the one control step ----------------------------------------------
    #: names of the channels the step records (see manikin.sim.simulation._ExtraChannels)
    state_channel_names = TANK_CHANNELS

    def begin_run(self) -> TankedArchitecture:
        """A copy with the initial tank state (one per ControlStep: the object the user
        passed is not modified, and two steps do not share a tank)."""
        new = copy.copy(self)
        new.__dict__.pop("_metric_cache", None)
        new._plain = PlainSum()
        new._reset()
        return new

    def _dissipation(self, terms: dict) -> float:
        D = float(terms["D_Ba"])
        if self.tank.fill_from_ports:
            D += float(np.sum(terms["D_Bc"]))
        return D

    def state_veto(self, p_arch: float, terms: dict, h: float) -> bool:
        """True when this step, at the current γ < 1, would take the tank below 0
        (``T + h (P_fill + P_arch) < 0``): γ is then set to 1 (the plain sum, P_arch = 0) for
        this step and the step closes its loop again.  This is what keeps ``T ≥ 0`` exactly,
        whatever one step draws; the smooth gate above T_min does the rest."""
        if self.gamma == 1.0:
            return False
        T_next, _ = self._update(float(p_arch), self._dissipation(terms), h)
        if T_next >= 0.0:
            return False
        self.gamma = 1.0
        self._last_update = None
        self.vetoes += 1
        return True

    def _update(self, p_arch: float, D: float, h: float) -> tuple[float, float]:
        """:meth:`EnergyTank.update` from the current T, computed once per (P_arch, D, h): the
        veto and the record of one step share it."""
        key = (self.T, p_arch, D, h)
        last = self._last_update
        if last is not None and last[0] == key:
            return last[1]
        out = self.tank.update(self.T, p_arch, D, h)
        self._last_update = (key, out)
        return out

    def state_record(self, p_arch: float, terms: dict, h: float) -> dict[str, float]:
        """The channels' values at the current step (state at its start, powers over it) and
        the pending update ``T⁺`` from P_arch [W] and the step's dissipation
        ``terms["D_Ba"] + Σ terms["D_Bc"]`` (h [s])."""
        D = self._dissipation(terms)
        T_next, fill = self._update(float(p_arch), D, h)
        self._pending = (T_next, fill, float(p_arch))
        return {
            "tank_T": self.T,
            "tank_x": math.sqrt(2.0 * max(self.T, 0.0)),
            "tank_gamma": self.gamma,
            "P_tank_fill": fill,
            "P_tank_drawn": -float(p_arch),
            "E_tank_fill": self.E_fill,
            "E_tank_drawn": self.E_drawn,
        }

    def state_advance(self, h: float) -> None:
        """Commit the update prepared by :meth:`state_record` and gate the next step."""
        if self._pending is None:
            return
        T_next, fill, p_arch = self._pending
        self._pending = None
        self.E_fill += h * fill
        self.E_drawn -= h * p_arch
        self.T = T_next
        self.gamma = self.tank.gate(T_next)


class TankedPrioritized(TankedArchitecture):
    """:class:`~manikin.control.architectures.Prioritized` (strict priority, eq. 2) with an energy
    tank:
    ``TankedPrioritized(levels=[[0], [1]], T_init=1.0, T_min=0.1, T_max=10.0,
    fill_fraction=0.5)``; ``projector`` and ``damping`` go to :class:`Prioritized`."""

    def __init__(
        self,
        levels: Sequence[Sequence[int]] | None = None,
        projector: str = "dynamic",
        damping: float | None = None,
        tank: EnergyTank | None = None,
        **tank_kwargs,
    ) -> None:
        kw = {} if damping is None else {"damping": damping}
        super().__init__(Prioritized(levels, projector=projector, **kw), tank, **tank_kwargs)


# ------------------------------------------------------------------------------------------------
# the augmented balance
# ------------------------------------------------------------------------------------------------


# ------------------------------------------------------------------------------------------------
# eq. 4 with a tank: the adversary's held wrench inputs
# ------------------------------------------------------------------------------------------------


# ------------------------------------------------------------------------------------------------
# viewing
# ------------------------------------------------------------------------------------------------
