"""The tire law learned online: each axle's stiffness and saturation, from what the car does.

A user's tire law is rarely right: the datasheet stiffness is ±20 %, the
mass and load come with it, and the road's friction changes the saturation
from one corner to the next. The adaptive observer's β rests on the rear law
(its rear-axle anchor), so an error of the rear compliance goes straight
into β (``docs/accuracy.md``). This module learns, per axle, a *compliance
scale* s (the slip angle the axle needs for a force is s times the
configured law's: 1/s scales the cornering stiffness) and the law's
*saturation* P (the peak ratio of :mod:`canest.tire`: the force per unit load
the law tends to; the road's friction), with a Kalman filter on three
relations that hold whatever the tire:

* **the kinematics of each axle**: dβ/dt = a_y/V − r is exact, so the
  *change* of each axle's slip angle is measured, whatever β itself:
  Δα_R = Δ(L2·r/V) − ∫(a_y/V − r) dt and Δα_F = Δ(δ − L1·r/V) − ∫(a_y/V − r) dt.
  The law gives the slip angle for the force the axle carries, which the
  force balance measures (m·a_y, Izz·dr/dt): α = s·α_law(F; P). Both sides
  pass the same band-pass filter (two first-order high-passes at
  :data:`HIGH_PASS_RADPS`, one low-pass at :data:`LOW_PASS_RADPS`): the
  high-passes remove the unknown β(0) *and* a constant sensor offset in the
  integrand (the second one turns the offset's ramp into nothing), the
  low-pass the differentiator's noise. The accelerometer on the rolled
  body reads g·sin φ of the *dynamic* roll, which lags a_y by
  ``vehicle.roll_lag_s``; the static roll compensation misses that lag and,
  because a_y/V − r is a small difference of large terms, the integral
  would be ~10 % too large in every transient: the learner compensates the
  roll with a first-order lag;
* **the understeer relation**: δ − L·r/V = α_F − α_R (the steering the car
  needs beyond the kinematic angle), at low frequency (a slow high-pass
  takes the sensors' offsets), which ordinary driving reveals and which
  fixes the *balance* of the two axles' compliances even in quasi-steady
  cornering, where the kinematics say nothing.

How observability is decided, and how the learning stays honest:

* A relation is used only where its excitation is above its error floor:
  the filtered slip signal of a kinematic relation *and* the axle's slip
  itself above :data:`GATE_RAD` (the band-pass remembers the last transient
  for about a second; its tail is not new information),
  the sum of the two axles' slips above :data:`UNDERSTEER_GATE_RAD` for the
  understeer relation. Below, the offsets and the noise are as large as the
  signal: nothing is learned (straight driving, steady cornering for the
  kinematics).
* The Kalman filter's own information says what the data determines: each
  measurement's regressor is the sensitivity of the slip angle to s and to
  P; ∂α/∂P is ~0 until the axle uses a good part of its saturation (it
  grows like α³), so P moves only near the limit, s in every transient.
  The measurement variance is an absolute floor, a share
  :data:`RELATIVE_ERROR` of the signal (the relations' own modelling error:
  roll dynamics, geometry, measured on the simulator at 2–10 %) and a
  timing error, :data:`TIMING_ERROR_S` times the signal's rate (the two sides
  of a relation are not measured at quite the same instant: in a fast
  reversal that is most of the mismatch), and is multiplied by the number of samples per independent one at the
  low-pass bandwidth (consecutive samples of a filtered signal are not
  independent news).
* The kinematic relations are linear in s: their prediction is the *current*
  s times the band-passed law slip bp(α_law), and everything judged against
  it (the excitation gate, the dead zones, the relative and timing errors)
  and the saturation's regressor (s·bp(∂α_law/∂P)) are scaled by it too.
  Band-passing the model slip s·α_law instead would keep the s of the last
  second in the filter's memory: after a fast change the learner sees the same
  innovation again and runs on (the calibrated slalom-80, ``docs/calibration.md``),
  and each update of s leaves a transient Δs·α_law in the band-passed signal
  that, in quasi-steady cornering, passes the gate as if it were excitation
  (``docs/accuracy.md``, "The tire learner's prediction": on the everyday drive
  those transients pulled the saturation to 0.45–0.76). The understeer
  relation keeps its band-passed model slip (made consistent too it learned
  slower in the first swing, measured).
* Dead zones (robust adaptive control, e.g. Ioannou & Sun, *Robust Adaptive
  Control*, 1996, §8.5): an innovation smaller than :data:`DEAD_ZONE` of the
  signal (plus its timing error) does not adapt s, one smaller than
  :data:`PEAK_DEAD_ZONE` of it does not adapt P: within the relations'
  modelling error, the configured law is kept; a fitted tire stays fitted.
* Bounds: s in [0.5, 2]; P in [:data:`MIN_PEAK`, the configured law's P]:
  the configured law describes the tire on a dry road, and no road gives
  more friction than that; the learned P only comes down (low μ), and goes
  back up by the random walk when the evidence stops.
* Priors: s ~ 1 ± ``stiffness_uncertainty`` of the tire (0.2 for a datasheet
  stiffness, a few % for a fitted law), P ~ the configured P ±
  ``peak_uncertainty``. A random walk (:data:`STIFFNESS_DRIFT_PER_S`,
  :data:`PEAK_DRIFT_PER_S`: tires warm up and wear, roads change) keeps the
  filter able to follow; the variances never exceed the priors.

Pure functions of tuples; :func:`learn_step` costs a few µs.
:class:`LearnedTire` is what a daemon persists between drives.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from canest.vehicle import GRAVITY_MPS2

#: the band-pass of the kinematic relations [rad/s]: two high-passes, one low-pass
HIGH_PASS_RADPS = 1.0
LOW_PASS_RADPS = 12.0
#: high-pass of the understeer relation [rad/s]: the steering/yaw offsets drift out in ~20 s
UNDERSTEER_HIGH_PASS_RADPS = 0.05
#: a kinematic relation is used only while its model slip signal exceeds this [rad]
GATE_RAD = math.radians(0.3)
#: the understeer relation only while |α_F| + |α_R| exceeds this [rad]
UNDERSTEER_GATE_RAD = math.radians(0.5)
#: absolute error floor of a relation [rad]: sensor offsets and noise after the filters
ERROR_FLOOR_RAD = math.radians(0.05)
#: ... of the understeer relation [rad]: steering-angle offset and resolution
UNDERSTEER_ERROR_FLOOR_RAD = math.radians(0.03)
#: relative error of the understeer relation, as a share of |α_F| + |α_R|: with the
#: simulator's own fitted law it is off by 20–35 % of that sum on the ISO 4138 widening
#: circle (a near-neutral car's α_F − α_R is a small difference of large terms): the
#: relative part of its variance (its dead zone is :data:`DEAD_ZONE` of the sum, as for the
#: kinematic relations: a large persistent mismatch still adapts)
UNDERSTEER_RELATIVE_ERROR = 0.3
#: relative modelling error of the relations (roll dynamics, geometry)
RELATIVE_ERROR = 0.1
#: timing mismatch between a relation's two sides [s]: the yaw acceleration of the force
#: balance comes from a differentiator that lags r by ~40 ms, a_y by ~20 ms (measured on the
#: simulator's sensor model); in a fast transient its error is this times the signal's rate
TIMING_ERROR_S = 0.02
#: innovations within this share of the signal do not adapt the stiffness scale
DEAD_ZONE = 0.05
#: ... nor, within this share, the saturation
PEAK_DEAD_ZONE = 0.25
#: innovations beyond this many standard deviations are clipped (outliers)
INNOVATION_CLIP = 3.0
#: random walk of the compliance scale [1/s] (variance per second)
STIFFNESS_DRIFT_PER_S = 1e-4
#: random walk of the saturation, relative [1/s] (variance of ΔP/P per second)
PEAK_DRIFT_PER_S = 1e-3
#: bounds of the learned values
MIN_SCALE, MAX_SCALE = 0.5, 2.0
MIN_PEAK = 0.2
#: the Kalman update runs every this long [s], the filters every tick: the filtered
#: signals are band-limited to ~2 Hz (the information counted per update scales with it)
LEARN_INTERVAL_S = 0.02
#: the tangent of the law's inverse stops short of its pole (force at the law's asymptote)
_MAX_TAN_ARG = 0.49 * math.pi


class LearnedTire(NamedTuple):
    """What the observer has learned about the tires: persist it, start the next drive with it.

    ``stiffness_scale_*`` multiplies the configured law's cornering stiffness
    (1.2: the axle is 20 % stiffer than configured); ``peak_ratio_*`` replaces
    the law's saturation P (force per unit load it tends to; on a slippery road
    it falls). ``*_std`` are their standard deviations (the prior's while
    nothing has been learned).
    """

    stiffness_scale_front: float
    peak_ratio_front: float
    stiffness_scale_rear: float
    peak_ratio_rear: float
    stiffness_scale_front_std: float
    peak_ratio_front_std: float
    stiffness_scale_rear_std: float
    peak_ratio_rear_std: float


class LearnerParams(NamedTuple):
    lf_m: float
    lr_m: float
    wheelbase_m: float
    k2_front_per_rad: float
    k2_rear_per_rad: float
    #: the configured saturation of each axle's law (and the learned value's ceiling)
    peak_front: float
    peak_rear: float
    #: prior standard deviations: compliance scale, saturation (relative)
    stiffness_std_front: float
    stiffness_std_rear: float
    peak_std_front: float
    peak_std_rear: float
    #: roll per unit a_y [rad per m/s²] and the roll's lag behind a_y [s] (0: static)
    roll_per_ay: float
    roll_lag_s: float


class LearnerState(NamedTuple):
    """The four learned values, their covariance, and the filters' states."""

    #: compliance scale and saturation of the front axle, then of the rear
    theta: tuple[float, float, float, float]
    #: covariance of theta, row-major 4×4
    cov: tuple[float, ...]
    #: the learner's dynamic roll angle [rad]
    roll_rad: float
    #: H[β]: the first high-pass of the integrated a_y/V − r
    kinematic: float
    #: low-pass states of the first high-pass: δ − L1·r/V, L2·r/V and the law's own slips
    #: α_law,F, α_law,R and their ∂/∂P (s = 1: the learner multiplies by s after the
    #: filters; None until the first tick)
    first: tuple[float, ...] | None
    #: low-pass states of the second high-pass of z_F, z_R and the four law signals
    second: tuple[float, ...]
    #: the band-passed z_F, z_R, α_law,F, α_law,R, ∂α_law,F/∂P, ∂α_law,R/∂P
    out: tuple[float, ...]
    #: the understeer relation: slow high-pass states and low-passed outputs of
    #: δ − L·r/V, α_F, α_R, ∂α_F/∂s, ∂α_R/∂s, ∂α_F/∂P, ∂α_R/∂P (None until the first tick)
    understeer_hp: tuple[float, ...] | None
    understeer_out: tuple[float, ...]
    #: time since the last Kalman update (it runs every LEARN_INTERVAL_S, the filters every tick)
    pending_s: float = 0.0


class LearningSignals(NamedTuple):
    """One tick's inputs of the learner, SI, ISO 8855."""

    speed_mps: float
    yaw_rate_radps: float
    #: lateral acceleration with the static roll compensation (the observer's input)
    ay_mps2: float
    road_wheel_angle_rad: float
    #: axle lateral forces from the force balance, the camber thrust taken off [N]
    force_front_n: float
    force_rear_n: float
    #: Σ (1 − Fz/k1)·Fz·(friction-ellipse factor) over each axle's wheels [N]
    load_front_n: float
    load_rear_n: float


def make_learner_params(
    lf_m: float,
    lr_m: float,
    k2_front_per_rad: float,
    k2_rear_per_rad: float,
    peak_front: float,
    peak_rear: float,
    stiffness_std: tuple[float, float],
    peak_std: tuple[float, float],
    roll_gradient_deg_per_g: float,
    roll_lag_s: float,
) -> LearnerParams:
    return LearnerParams(
        lf_m=lf_m,
        lr_m=lr_m,
        wheelbase_m=lf_m + lr_m,
        k2_front_per_rad=k2_front_per_rad,
        k2_rear_per_rad=k2_rear_per_rad,
        peak_front=peak_front,
        peak_rear=peak_rear,
        stiffness_std_front=stiffness_std[0],
        stiffness_std_rear=stiffness_std[1],
        peak_std_front=peak_std[0],
        peak_std_rear=peak_std[1],
        roll_per_ay=math.radians(roll_gradient_deg_per_g) / GRAVITY_MPS2,
        roll_lag_s=roll_lag_s,
    )


def _prior_variances(p: LearnerParams, peak_front: float, peak_rear: float) -> tuple[float, ...]:
    return (
        p.stiffness_std_front**2,
        (p.peak_std_front * peak_front) ** 2,
        p.stiffness_std_rear**2,
        (p.peak_std_rear * peak_rear) ** 2,
    )


def initial_learner_state(
    params: LearnerParams, ay_mps2: float, learned: LearnedTire | None = None
) -> LearnerState:
    """Start from the configured law (s = 1, P configured) or from what was learned before."""
    p = params
    if learned is None:
        theta = (1.0, p.peak_front, 1.0, p.peak_rear)
        var = _prior_variances(p, p.peak_front, p.peak_rear)
    else:
        theta = (
            1.0 / learned.stiffness_scale_front,
            min(learned.peak_ratio_front, p.peak_front),
            1.0 / learned.stiffness_scale_rear,
            min(learned.peak_ratio_rear, p.peak_rear),
        )
        prior = _prior_variances(p, theta[1], theta[3])
        # the std of 1/c is std(c)/c² to first order
        stds = (
            learned.stiffness_scale_front_std * theta[0] ** 2,
            learned.peak_ratio_front_std,
            learned.stiffness_scale_rear_std * theta[2] ** 2,
            learned.peak_ratio_rear_std,
        )
        var = tuple(min(s * s, pr) for s, pr in zip(stds, prior, strict=True))
    cov = (
        var[0], 0.0, 0.0, 0.0,
        0.0, var[1], 0.0, 0.0,
        0.0, 0.0, var[2], 0.0,
        0.0, 0.0, 0.0, var[3],
    )  # fmt: skip
    return LearnerState(
        theta, cov, p.roll_per_ay * ay_mps2, 0.0, None, (0.0,) * 6, (0.0,) * 6, None, (0.0,) * 7
    )


def carried_over(learned: LearnedTire, p: LearnerParams) -> LearnedTire:
    """What a new drive starts from: each learned value as far as the last drive pinned it down.

    The random walk brings a value's variance back towards its prior once the
    evidence stops, but not the value back towards the configured law: a
    saturation never observed below 0.4 g (its regressor grows like α³) or a
    compliance the modelling error of the last drive moved by a few % keeps its
    value with a deviation at or near the prior's. Across drives (not across the
    observer's resets within one) each value keeps the share of its departure
    from the configured law that the data explained, the share of the prior
    variance it removed: ``θ = θ_law + (1 − σ²/σ²_prior)·(θ_learned − θ_law)``
    (in the learner's own units: the compliance scale 1/c, the saturation
    relative to the prior ``peak_std·P``); the deviations are kept.
    """

    def keep(value: float, law: float, std: float, prior_std: float) -> float:
        share = 1.0 - (std / prior_std) ** 2 if prior_std > 0.0 else 0.0
        return law + min(1.0, max(0.0, share)) * (value - law)

    def compliance(scale: float, scale_std: float, prior_std: float) -> float:
        s = 1.0 / scale
        return 1.0 / keep(s, 1.0, scale_std * s * s, prior_std)

    def peak(value: float, std: float, law: float, prior_std: float) -> float:
        value = min(value, law)
        return keep(value, law, std / value if value > 0.0 else 0.0, prior_std)

    return learned._replace(
        stiffness_scale_front=compliance(
            learned.stiffness_scale_front, learned.stiffness_scale_front_std, p.stiffness_std_front
        ),
        stiffness_scale_rear=compliance(
            learned.stiffness_scale_rear, learned.stiffness_scale_rear_std, p.stiffness_std_rear
        ),
        peak_ratio_front=peak(
            learned.peak_ratio_front, learned.peak_ratio_front_std, p.peak_front, p.peak_std_front
        ),
        peak_ratio_rear=peak(
            learned.peak_ratio_rear, learned.peak_ratio_rear_std, p.peak_rear, p.peak_std_rear
        ),
    )


def learned_tire(state: LearnerState) -> LearnedTire:
    """The learned values as stiffness scales (1/s) and peak ratios, with their std."""
    s_f, p_f, s_r, p_r = state.theta
    c = state.cov
    return LearnedTire(
        1.0 / s_f,
        p_f,
        1.0 / s_r,
        p_r,
        math.sqrt(max(c[0], 0.0)) / (s_f * s_f),
        math.sqrt(max(c[5], 0.0)),
        math.sqrt(max(c[10], 0.0)) / (s_r * s_r),
        math.sqrt(max(c[15], 0.0)),
    )


def slip_for_force(
    force_n: float, load_n: float, k2_per_rad: float, scale: float, peak: float
) -> tuple[float, float, float]:
    """The axle slip angle the learned law needs for ``force_n``, and its sensitivities.

    The axle law is ``F = load·(2P/π)·atan(π·k2·α/(2P·s))`` (canest's law with
    both wheels at the axle's slip angle; ``load`` the sum of the wheels'
    (1 − Fz/k1)·Fz, times their friction-ellipse factors), so
    ``α = s·(2P/(π·k2))·tan(x)``, x = π·F/(2P·load). Returns (α, ∂α/∂s, ∂α/∂P);
    at and beyond the law's asymptote x is held short of π/2 and ∂α/∂P is 0.
    """
    if load_n <= 0.0:
        return 0.0, 0.0, 0.0
    x = 0.5 * math.pi * force_n / (peak * load_n)
    saturated = False
    if x > _MAX_TAN_ARG:
        x, saturated = _MAX_TAN_ARG, True
    elif x < -_MAX_TAN_ARG:
        x, saturated = -_MAX_TAN_ARG, True
    tan_x = math.tan(x)
    unit = 2.0 / (math.pi * k2_per_rad)
    base = unit * peak * tan_x
    if saturated:
        return scale * base, base, 0.0
    cos_x = math.cos(x)
    return scale * base, base, scale * unit * (tan_x - x / (cos_x * cos_x))


def _update(
    theta: list[float],
    cov: Sequence[float],
    phi: tuple[float, float, float, float],
    innovation: float,
    variance: float,
    signal: float,
    timing: float,
) -> Sequence[float]:
    """One scalar Kalman measurement update; returns the new covariance (row-major 4×4).

    The dead zones: the part of the innovation within :data:`DEAD_ZONE` (for s)
    and :data:`PEAK_DEAD_ZONE` (for P) of the signal does not adapt; for P the
    relation's timing error ``timing`` (:data:`TIMING_ERROR_S` times the signal's
    rate) is added to its band. Written out on floats: it runs every tick.
    """
    band = DEAD_ZONE * abs(signal)
    if -band <= innovation <= band:
        return cov
    peak_band = PEAK_DEAD_ZONE * abs(signal) + timing
    e_scale = innovation - band if innovation > 0.0 else innovation + band
    if innovation > peak_band:
        e_peak = innovation - peak_band
    elif innovation < -peak_band:
        e_peak = innovation + peak_band
    else:
        e_peak = 0.0
    f0, f1, f2, f3 = phi
    c = cov
    q0 = c[0] * f0 + c[1] * f1 + c[2] * f2 + c[3] * f3
    q1 = c[4] * f0 + c[5] * f1 + c[6] * f2 + c[7] * f3
    q2 = c[8] * f0 + c[9] * f1 + c[10] * f2 + c[11] * f3
    q3 = c[12] * f0 + c[13] * f1 + c[14] * f2 + c[15] * f3
    s = variance + f0 * q0 + f1 * q1 + f2 * q2 + f3 * q3
    limit = INNOVATION_CLIP * math.sqrt(s)
    e_scale = max(-limit, min(limit, e_scale))
    e_peak = max(-limit, min(limit, e_peak))
    inv_s = 1.0 / s
    g0, g1, g2, g3 = q0 * inv_s, q1 * inv_s, q2 * inv_s, q3 * inv_s
    theta[0] += g0 * e_scale
    theta[1] += g1 * e_peak
    theta[2] += g2 * e_scale
    theta[3] += g3 * e_peak
    return [
        c[0] - g0 * q0, c[1] - g0 * q1, c[2] - g0 * q2, c[3] - g0 * q3,
        c[4] - g1 * q0, c[5] - g1 * q1, c[6] - g1 * q2, c[7] - g1 * q3,
        c[8] - g2 * q0, c[9] - g2 * q1, c[10] - g2 * q2, c[11] - g2 * q3,
        c[12] - g3 * q0, c[13] - g3 * q1, c[14] - g3 * q2, c[15] - g3 * q3,
    ]  # fmt: skip


def _band_pass(
    raw: tuple[float, ...],
    kinematic: float,
    first: tuple[float, ...],
    second: tuple[float, ...],
    out: tuple[float, ...],
    a_high: float,
    a_low: float,
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The two high-passes and the low-pass of the six signals (the first two minus H[β])."""
    b_high = 1.0 - a_high
    new_first = [a_high * lp + b_high * x for lp, x in zip(first, raw, strict=True)]
    high = [x - lp for x, lp in zip(raw, new_first, strict=True)]
    high[0] -= kinematic  # z_F = H[δ − L1·r/V] − H[β]
    high[1] -= kinematic  # z_R = H[L2·r/V] − H[β]
    new_second = [a_high * lp + b_high * h for lp, h in zip(second, high, strict=True)]
    new_out = [o + a_low * ((h - lp) - o) for o, h, lp in zip(out, high, new_second, strict=True)]
    return tuple(new_first), tuple(new_second), tuple(new_out)


def _kinematic_signals(
    state: LearnerState, sig: LearningSignals, p: LearnerParams, dt_s: float, integral: float
) -> tuple[float, tuple[float, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The kinematic filter (``integral`` = ∫(a_y/V − r) dt over ``dt_s``), the six
    band-passed signals of the two axles and this tick's model slips (α, ∂α/∂s, ∂α/∂P of
    each axle at the current s and P)."""
    v = sig.speed_mps
    r = sig.yaw_rate_radps
    a_high = math.exp(-HIGH_PASS_RADPS * dt_s)
    a_low = 1.0 - math.exp(-LOW_PASS_RADPS * dt_s)
    theta = state.theta
    kinematic = a_high * (state.kinematic + integral)
    # the law's own slips (s = 1): the relations are linear in s, the learner multiplies
    # the band-passed law slip by the current s (a band-passed s·α_law would remember the
    # s of the last second)
    law_f, _, law_dp_f = slip_for_force(
        sig.force_front_n, sig.load_front_n, p.k2_front_per_rad, 1.0, theta[1]
    )
    law_r, _, law_dp_r = slip_for_force(
        sig.force_rear_n, sig.load_rear_n, p.k2_rear_per_rad, 1.0, theta[3]
    )
    raw = (
        sig.road_wheel_angle_rad - p.lf_m * r / v, p.lr_m * r / v,
        law_f, law_r, law_dp_f, law_dp_r,
    )  # fmt: skip
    previous = raw if state.first is None else state.first
    first, second, out = _band_pass(
        raw, kinematic, previous, state.second, state.out, a_high, a_low
    )
    s_f, s_r = theta[0], theta[2]
    model = (s_f * law_f, s_r * law_r, law_f, law_r, s_f * law_dp_f, s_r * law_dp_r)
    return kinematic, first, second, out, model


def _dynamic_roll(
    roll: float, sig: LearningSignals, p: LearnerParams, dt_s: float
) -> tuple[float, float]:
    """(roll [rad], a_y [m/s²]) with the roll's lag compensated.

    The sensor read a_y·cos φ + g·sin φ of the *dynamic* roll; the static
    compensation assumed φ = k·a_y. Undo it and compensate the roll that lags.
    """
    ay = sig.ay_mps2
    if p.roll_lag_s <= 0.0:
        return roll, ay
    static = p.roll_per_ay * ay
    measured = ay * math.cos(static) + GRAVITY_MPS2 * math.sin(static)
    roll += (1.0 - math.exp(-dt_s / p.roll_lag_s)) * (static - roll)
    return roll, (measured - GRAVITY_MPS2 * math.sin(roll)) / math.cos(roll)


def learn_step(
    state: LearnerState, sig: LearningSignals, p: LearnerParams, dt_s: float
) -> LearnerState:
    """Advance the filters by one tick and update the learned values where they are observable.

    The filters run every tick, the Kalman update every :data:`LEARN_INTERVAL_S`
    (with the information of the time since the last one).
    """
    if not dt_s > 0.0:
        return state
    roll, ay = _dynamic_roll(state.roll_rad, sig, p, dt_s)
    integral = dt_s * (ay / sig.speed_mps - sig.yaw_rate_radps)
    kinematic, first, second, out, model = _kinematic_signals(state, sig, p, dt_s, integral)
    hp, us = _understeer_filters(state, sig, p, model, dt_s)
    elapsed = state.pending_s + dt_s
    if elapsed < LEARN_INTERVAL_S - 1e-9:
        return LearnerState(
            state.theta, state.cov, roll, kinematic, first, second, out, hp, us, elapsed
        )
    theta = list(state.theta)
    cov = _kalman_updates(theta, state, out, us, model, dt_s, elapsed)
    return LearnerState(
        _bounded(theta, p), _drifted(cov, theta, p, elapsed), roll, kinematic, first, second,
        out, hp, us,
    )  # fmt: skip


def _kalman_updates(
    theta: list[float],
    state: LearnerState,
    out: tuple[float, ...],
    us: tuple[float, ...],
    model: tuple[float, ...],
    dt_s: float,
    elapsed_s: float,
) -> Sequence[float]:
    """The measurement updates of the relations that are observable now (theta in place)."""
    z_f, z_r, law_f, law_r, law_dp_f, law_dp_r = out
    # the kinematic relations' prediction, signal and P-regressor at the current s (the
    # regressor of s is the band-passed law slip itself)
    scale_f, scale_r = theta[0], theta[2]
    y_f, y_r = scale_f * law_f, scale_r * law_r
    pk_f, pk_r = scale_f * law_dp_f, scale_r * law_dp_r
    cov: Sequence[float] = state.cov
    # samples per independent one at the low-pass bandwidth: count the information once
    correlated = math.pi / (LOW_PASS_RADPS * elapsed_s)
    floor2 = ERROR_FLOOR_RAD * ERROR_FLOOR_RAD
    rel2 = RELATIVE_ERROR * RELATIVE_ERROR
    timing_per_tick = TIMING_ERROR_S / dt_s
    # the band-pass remembers the last transient for ~1/HIGH_PASS_RADPS: a relation counts
    # only while its axle is slipping now (the filtered signal and the slip itself)
    alpha_f_now, alpha_r_now = model[0], model[1]
    if abs(y_r) > GATE_RAD and abs(alpha_r_now) > GATE_RAD:
        t_r = timing_per_tick * scale_r * abs(law_r - state.out[3])
        variance = (floor2 + rel2 * y_r * y_r + t_r * t_r) * correlated
        cov = _update(theta, cov, (0.0, 0.0, law_r, pk_r), z_r - y_r, variance, y_r, t_r)
    if abs(y_f) > GATE_RAD and abs(alpha_f_now) > GATE_RAD:
        t_f = timing_per_tick * scale_f * abs(law_f - state.out[2])
        variance = (floor2 + rel2 * y_f * y_f + t_f * t_f) * correlated
        cov = _update(theta, cov, (law_f, pk_f, 0.0, 0.0), z_f - y_f, variance, y_f, t_f)
    d_m, af_m, ar_m, dsf_m, dsr_m, dpf_m, dpr_m = us
    size = abs(af_m) + abs(ar_m)
    if size > UNDERSTEER_GATE_RAD:
        t_u = timing_per_tick * abs(d_m - state.understeer_out[0])
        rel = UNDERSTEER_RELATIVE_ERROR * size
        variance = (UNDERSTEER_ERROR_FLOOR_RAD**2 + rel * rel + t_u * t_u) * correlated
        cov = _update(
            theta, cov, (dsf_m, dpf_m, -dsr_m, -dpr_m), d_m - (af_m - ar_m), variance, size, t_u
        )
    return cov


def _understeer_filters(
    state: LearnerState,
    sig: LearningSignals,
    p: LearnerParams,
    model: tuple[float, ...],
    dt_s: float,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The understeer relation δ − L·r/V = α_F − α_R, slowly high-passed, low-passed."""
    steering_excess = sig.road_wheel_angle_rad - p.wheelbase_m * sig.yaw_rate_radps / sig.speed_mps
    raw = (steering_excess, *model)
    previous = raw if state.understeer_hp is None else state.understeer_hp
    a_high = math.exp(-UNDERSTEER_HIGH_PASS_RADPS * dt_s)
    b_high = 1.0 - a_high
    a_low = 1.0 - math.exp(-LOW_PASS_RADPS * dt_s)
    hp = []
    out = []
    for x, lp, o in zip(raw, previous, state.understeer_out, strict=True):
        lp = a_high * lp + b_high * x
        hp.append(lp)
        out.append(o + a_low * ((x - lp) - o))
    return tuple(hp), tuple(out)


def _bounded(theta: list[float], p: LearnerParams) -> tuple[float, float, float, float]:
    return (
        min(MAX_SCALE, max(MIN_SCALE, theta[0])),
        min(p.peak_front, max(MIN_PEAK, theta[1])),
        min(MAX_SCALE, max(MIN_SCALE, theta[2])),
        min(p.peak_rear, max(MIN_PEAK, theta[3])),
    )


def _drifted(
    cov: Sequence[float], theta: list[float], p: LearnerParams, dt_s: float
) -> tuple[float, ...]:
    """The random walk added to the diagonal, each variance capped at its prior."""
    peak_f = min(p.peak_front, max(MIN_PEAK, theta[1]))
    peak_r = min(p.peak_rear, max(MIN_PEAK, theta[3]))
    walk = STIFFNESS_DRIFT_PER_S * dt_s
    out = list(cov)
    out[0] = min(out[0] + walk, p.stiffness_std_front**2)
    out[5] = min(
        out[5] + PEAK_DRIFT_PER_S * peak_f * peak_f * dt_s, (p.peak_std_front * peak_f) ** 2
    )
    out[10] = min(out[10] + walk, p.stiffness_std_rear**2)
    out[15] = min(
        out[15] + PEAK_DRIFT_PER_S * peak_r * peak_r * dt_s, (p.peak_std_rear * peak_r) ** 2
    )
    return tuple(out)


__all__ = [
    "LearnedTire",
    "LearnerParams",
    "LearnerState",
    "LearningSignals",
    "carried_over",
    "initial_learner_state",
    "learn_step",
    "learned_tire",
    "make_learner_params",
    "slip_for_force",
]
