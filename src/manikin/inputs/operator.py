"""Operator input: the pose targets a human operator gives to a controlled frame.

Every operator input is an object with

* ``pose(t) -> pinocchio.SE3`` — the target placement X_o(t) (world) at time t [s];
* ``body_twist(t) -> (6,)`` — its body twist V_o = X_o⁻¹ dX_o/dt (linear [m/s] then angular
  [rad/s], in the target's own axes; Pinocchio's ordering);
* ``velocity(t) -> (6,)`` — the same twist in LOCAL_WORLD_ALIGNED axes (what
  :class:`manikin.ports.frame_ports.Pose6D` takes as ``velocity=``).

Provided:

* :class:`PoseTrajectory` — samples ``(t_k, X_k)`` (times strictly increasing, SE(3) poses)
  interpolated on SE(3): on [t_k, t_k+1], with τ = (t − t_k)/(t_k+1 − t_k) and
  ξ_k = log6(X_k⁻¹ X_k+1),

      X(t) = X_k exp6(σ(τ) ξ_k),        V(t) = σ'(τ) ξ_k / (t_k+1 − t_k)

  (exp6(σ ξ) has body twist σ̇ ξ because ξ commutes with itself).  σ(τ) = τ (``"linear"``, the
  motion-capture default) or the minimum-jerk 10τ³ − 15τ⁴ + 6τ⁵ (``"minimum_jerk"``, zero velocity
  at every sample: scripted way-points).  Before t_0 and after t_N the pose is held.  This is
  the input the motion-capture readers feed.
* :class:`Tremor` — physiological tremor: a sum of sinusoids with frequencies drawn in
  [8, 12] Hz, random phases and random directions, scaled so that the RMS translation is
  ``amplitude_m`` [m] and the RMS rotation ``amplitude_rad`` [rad] (seeded).
* :class:`Drift` — slow drift: a random walk sampled every ``1/rate`` s, low-pass filtered twice
  (first order, cut-off ``cutoff_hz``), scaled to the RMS ``amplitude_m`` / ``amplitude_rad`` and
  interpolated by a cubic spline (so its derivative is exact and smooth; seeded).
* :class:`ScriptedOperator` — a base input perturbed in its own frame by tremor and drift:
  with δ(t) = δ_tremor(t) + δ_drift(t) ∈ ℝ⁶,

      X(t) = X_b(t) exp6(δ(t)),        V(t) = Ad(exp6(δ)⁻¹) V_b(t) + Jexp6(δ) δ̇(t).

Bad input raises :class:`~manikin.errors.InvalidInputError` (NaN, non-increasing times, wrong
shapes, non-rotation matrices).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from manikin.errors import InvalidInputError
from manikin.ports.targets import as_pose

__all__ = [
    "OperatorInput",
    "PoseTrajectory",
    "Tremor",
    "Drift",
    "ScriptedOperator",
    "lwa_twist",
]


class OperatorInput(Protocol):
    """What a guide or port needs from an operator target."""

    def pose(self, t: float) -> pin.SE3: ...

    def body_twist(self, t: float) -> np.ndarray: ...


def lwa_twist(X: pin.SE3, V_body: np.ndarray) -> np.ndarray:
    """Body twist → LOCAL_WORLD_ALIGNED twist (linear velocity of the origin and angular
    velocity, both in world axes)."""
    R = X.rotation
    return np.concatenate([R @ V_body[:3], R @ V_body[3:]])


def _min_jerk(tau: float) -> tuple[float, float]:
    return (
        tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau),
        30.0 * tau * tau * (1.0 - tau) ** 2,
    )


class PoseTrajectory:
    """Poses ``X_k`` at strictly increasing times ``t_k`` interpolated on SE(3) (see module
    docstring).  ``times`` (N,) [s]; ``poses``: a sequence of pinocchio.SE3 / 4×4 matrices or an
    (N, 4, 4) array; ``interpolation``: ``"linear"`` or ``"minimum_jerk"``."""

    def __init__(
        self,
        times: Sequence[float] | np.ndarray,
        poses: Sequence[Any] | np.ndarray,
        *,
        interpolation: str = "linear",
    ) -> None:
        t = np.asarray(times, dtype=float).reshape(-1)
        if t.size == 0:
            raise InvalidInputError("PoseTrajectory needs at least one (t, pose) sample.")
        if not np.all(np.isfinite(t)):
            raise InvalidInputError("the sample times contain NaN or inf.")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise InvalidInputError(
                f"sample times must be strictly increasing; t[{k}] = {t[k]} ≥ t[{k + 1}] = "
                f"{t[k + 1]}. Sort the samples and drop duplicates."
            )
        if len(poses) != t.size:
            raise InvalidInputError(
                f"{t.size} times but {len(poses)} poses; give one pose per time."
            )
        if interpolation not in ("linear", "minimum_jerk"):
            raise InvalidInputError(
                f"interpolation {interpolation!r} is unknown; use 'linear' or 'minimum_jerk'."
            )
        self.interpolation = interpolation
        self.times = t
        self._tlist = t.tolist()  # Python floats: the segment search touches no array
        self._k = 0  # the segment of the last call (the next call is most often in it)
        self.poses = [as_pose(f"pose {k}", p) for k, p in enumerate(poses)]
        self._xi = [
            pin.log6(self.poses[k].actInv(self.poses[k + 1])).vector for k in range(t.size - 1)
        ]

    def _locate(self, t: float) -> tuple[int, float, float, float]:
        if not np.isfinite(t):
            raise InvalidInputError(f"time t = {t!r} must be finite.")
        ts = self._tlist
        if t <= ts[0] or len(ts) == 1:
            return 0, 0.0, 0.0, 1.0
        if t >= ts[-1]:
            return len(ts) - 2, 1.0, 0.0, 1.0
        k = self._k  # the last call's segment, else a bisection: O(1) amortised along time
        if not (ts[k] <= t < ts[k + 1]):
            k = self._k = bisect_right(ts, t) - 1
        dt = ts[k + 1] - ts[k]
        tau = (t - ts[k]) / dt
        if self.interpolation == "linear":
            return k, tau, 1.0, dt
        sig, dsig = _min_jerk(tau)
        return k, sig, dsig, dt

    def pose(self, t: float) -> pin.SE3:
        """X(t) (world)."""
        k, sig, _, _ = self._locate(float(t))
        if self.times.size == 1:
            return self.poses[0]
        return self.poses[k] * pin.exp6(sig * self._xi[k])

    def body_twist(self, t: float) -> np.ndarray:
        """V(t) = σ'(τ) ξ_k / Δt_k (body axes); zero outside [t_0, t_N]."""
        t = float(t)
        if self.times.size == 1 or t < self.times[0] or t > self.times[-1]:
            return np.zeros(6)
        k, _, dsig, dt = self._locate(t)
        return dsig * self._xi[k] / dt

    def velocity(self, t: float) -> np.ndarray:
        """The twist in LOCAL_WORLD_ALIGNED axes."""
        return lwa_twist(self.pose(t), self.body_twist(t))


def _amp(name: str, x: float) -> float:
    x = float(x)
    if not (np.isfinite(x) and x >= 0.0):
        raise InvalidInputError(f"{name} = {x!r} must be finite and ≥ 0.")
    return x


class Tremor:
    """δ_tremor(t) ∈ ℝ⁶ (linear [m] then angular [rad], local axes): Σ_j a_j sin(2π f_j t + φ_j)
    with ``n_components`` sinusoids per part, f_j ~ U(f_lo, f_hi), φ_j ~ U(0, 2π), a_j random
    directions scaled so that the RMS of |δ_lin| is ``amplitude_m`` and of |δ_ang|
    ``amplitude_rad``.  Physiological tremor: 8–12 Hz, ~0.5–1 mm, ~0.5°."""

    def __init__(
        self,
        *,
        amplitude_m: float = 0.7e-3,
        amplitude_rad: float = np.deg2rad(0.5),
        band_hz: tuple[float, float] = (8.0, 12.0),
        n_components: int = 4,
        seed: int = 0,
    ) -> None:
        lo, hi = (float(b) for b in band_hz)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise InvalidInputError(f"band_hz = {band_hz!r} must be 0 < f_lo ≤ f_hi [Hz].")
        if int(n_components) < 1:
            raise InvalidInputError("n_components must be ≥ 1.")
        rng = np.random.default_rng(seed)
        n = int(n_components)
        self.freq = rng.uniform(lo, hi, size=(2, n))
        self.phase = rng.uniform(0.0, 2 * np.pi, size=(2, n))
        dirs = rng.normal(size=(2, n, 3))
        dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
        amps = (_amp("amplitude_m", amplitude_m), _amp("amplitude_rad", amplitude_rad))
        # E|Σ a_j d_j sin(.)|² ≈ Σ a_j² / 2 for independent phases → a_j = A √(2/n)
        self.vec = np.stack([dirs[i] * amps[i] * np.sqrt(2.0 / n) for i in range(2)])
        self._w = 2 * np.pi * self.freq  # angular frequencies [rad/s]

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(δ(t), δ̇(t))."""
        w, vec = self._w, self.vec
        arg = w * t + self.phase
        s, c = np.sin(arg), np.cos(arg)
        c *= w
        d = np.empty(6)
        dd = np.empty(6)
        d[:3] = s[0] @ vec[0]
        d[3:] = s[1] @ vec[1]
        dd[:3] = c[0] @ vec[0]
        dd[3:] = c[1] @ vec[1]
        return d, dd


class Drift:
    """δ_drift(t) ∈ ℝ⁶: a seeded random walk on a grid of step 1/``rate`` s over
    [0, ``duration``], low-pass filtered twice (first order, cut-off ``cutoff_hz``), the mean
    removed, scaled to the RMS ``amplitude_m`` (|δ_lin|) and ``amplitude_rad`` (|δ_ang|), then a
    cubic spline (held constant outside the grid).  ``start`` [s]: the drift is 0 before and
    grows in smoothly over 0.2 s after it."""

    def __init__(
        self,
        *,
        amplitude_m: float = 5e-3,
        amplitude_rad: float = np.deg2rad(2.0),
        cutoff_hz: float = 0.5,
        duration: float = 20.0,
        rate: float = 50.0,
        start: float = 0.0,
        seed: int = 0,
    ) -> None:
        fc, T, fs = float(cutoff_hz), float(duration), float(rate)
        if not (np.isfinite(fc) and fc > 0 and np.isfinite(T) and T > 0 and np.isfinite(fs)):
            raise InvalidInputError("cutoff_hz, duration and rate must be finite and > 0.")
        if fs <= 2 * fc:
            raise InvalidInputError(f"rate = {fs} Hz must exceed twice cutoff_hz = {fc} Hz.")
        rng = np.random.default_rng(seed)
        n = int(np.ceil(T * fs)) + 1
        t = np.arange(n) / fs
        x = np.cumsum(rng.normal(size=(n, 6)), axis=0)
        a = np.exp(-2 * np.pi * fc / fs)
        for _ in range(2):
            y = np.zeros_like(x)
            acc = x[0].copy()
            for k in range(n):
                acc = a * acc + (1 - a) * x[k]
                y[k] = acc
            x = y
        x -= x.mean(axis=0)
        amps = (_amp("amplitude_m", amplitude_m), _amp("amplitude_rad", amplitude_rad))
        for i, A in enumerate(amps):
            rms = float(np.sqrt(np.mean(np.sum(x[:, 3 * i : 3 * i + 3] ** 2, axis=1))))
            x[:, 3 * i : 3 * i + 3] *= A / rms if rms > 0 else 0.0
        self.start = float(start)
        self.t_end = t[-1]
        self._spline = CubicSpline(t, x, axis=0)
        self._dspline = self._spline.derivative()
        # the pieces, evaluated here as scipy's PPoly does (same operations, same order), with
        # the last call's segment kept: O(1) per call along time, no array search
        self._breaks = self._spline.x.tolist()
        self._c = np.ascontiguousarray(np.moveaxis(self._spline.c, 1, 0))  # (pieces, 4, 6)
        self._dc = np.ascontiguousarray(np.moveaxis(self._dspline.c, 1, 0))  # (pieces, 3, 6)
        self._k = 0

    def _piece(self, t: float) -> tuple[int, float]:
        """(i, t − x_i): the spline piece at t (x_i ≤ t < x_i+1; the last piece at the last
        breakpoint and beyond, the first before the first), like scipy's interval search."""
        x = self._breaks
        k = self._k
        if not (x[k] <= t < x[k + 1]):
            k = min(max(bisect_right(x, t) - 1, 0), len(x) - 2)
            self._k = k
        return k, t - x[k]

    def _values(self, t: float, derivative: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The spline (and its derivative) at t: Σ_k c_k (t − x_i)^(3−k), summed from the
        constant term up with the powers built by repeated products (as scipy's PPoly)."""
        k, s = self._piece(t)
        c = self._c[k]
        s2 = s * s
        s3 = s2 * s
        d = c[3] + c[2] * s
        d += c[1] * s2
        d += c[0] * s3
        if not derivative:
            return d, None
        dc = self._dc[k]
        dd = dc[2] + dc[1] * s
        dd += dc[0] * s2
        return d, dd

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(δ(t), δ̇(t)), multiplied by a smooth ramp from ``start`` to ``start + 0.2`` s."""
        u = (t - self.start) / 0.2
        if u <= 0.0:
            return np.zeros(6), np.zeros(6)
        tc = min(t, self.t_end)
        d, dd = self._values(tc, t < self.t_end)
        if dd is None:
            dd = np.zeros(6)
        if u < 1.0:
            w, dw = _min_jerk(u)
            return w * d, w * dd + (dw / 0.2) * d
        return d, dd


class ScriptedOperator:
    """A base input perturbed in its own frame: X = X_b exp6(δ), δ = Σ perturbations (see the
    module docstring).  ``base``: an operator input (e.g. a :class:`PoseTrajectory`) or a
    constant pose; ``perturbations``: callables ``t -> (δ, δ̇)`` such as :class:`Tremor`,
    :class:`Drift`."""

    def __init__(self, base: Any, perturbations: Sequence[Any] = ()) -> None:
        if hasattr(base, "pose") and hasattr(base, "body_twist"):
            self.base = base
        else:
            self.base = PoseTrajectory([0.0], [as_pose("base", base)])
        for p in perturbations:
            if not callable(p):
                raise InvalidInputError(f"perturbation {p!r} is not callable (t -> (δ, δ̇)).")
        self.perturbations = list(perturbations)
        self._last: tuple | None = None  # (t, δ, δ̇, exp6(δ)) of the last time asked

    @classmethod
    def human(
        cls,
        base: Any,
        *,
        seed: int = 0,
        tremor_m: float = 0.7e-3,
        tremor_rad: float = np.deg2rad(0.5),
        drift_m: float = 5e-3,
        drift_rad: float = np.deg2rad(2.0),
        duration: float = 20.0,
    ) -> ScriptedOperator:
        """The base with physiological tremor and a slow drift, both seeded from ``seed``."""
        ss = np.random.SeedSequence(seed).spawn(2)
        return cls(
            base,
            [
                Tremor(amplitude_m=tremor_m, amplitude_rad=tremor_rad, seed=ss[0]),
                Drift(amplitude_m=drift_m, amplitude_rad=drift_rad, duration=duration, seed=ss[1]),
            ],
        )

    def _delta(self, t: float) -> tuple[np.ndarray, np.ndarray, pin.SE3]:
        """(δ(t), δ̇(t), exp6(δ(t))), kept for the last t asked (pose and twist at one time
        share them)."""
        last = self._last
        if last is not None and last[0] == t:
            return last[1], last[2], last[3]
        d, dd = np.zeros(6), np.zeros(6)
        for p in self.perturbations:
            a, b = p(t)
            d += a
            dd += b
        E = pin.exp6(d)
        self._last = (t, d, dd, E)
        return d, dd, E

    def pose(self, t: float) -> pin.SE3:
        """X(t) = X_b(t) exp6(δ(t))."""
        return self.base.pose(t) * self._delta(float(t))[2]

    def body_twist(self, t: float) -> np.ndarray:
        """V = Ad(exp6(δ)⁻¹) V_b + Jexp6(δ) δ̇."""
        d, dd, E = self._delta(float(t))
        return E.actInv(pin.Motion(self.base.body_twist(t))).vector + pin.Jexp6(d) @ dd

    def velocity(self, t: float) -> np.ndarray:
        """The twist in LOCAL_WORLD_ALIGNED axes."""
        return lwa_twist(self.pose(t), self.body_twist(t))
