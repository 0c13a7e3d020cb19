"""The tire law learned online: what it learns, where it does not, and that it is kept.

The reference plant (tests/bicycle_plant.py) runs the preset's own tire law, so
the right answer is known exactly: a law configured 20 % too soft must be
learned back to the plant's stiffness; a law that is right must stay; a
slippery road must bring the saturation down; straight driving teaches
nothing.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from bicycle_plant import ramp_and_hold, simulate, sine

from canest.config import parse_config
from canest.estimators import create_estimator
from canest.estimators.tire_learning import (
    LearnedTire,
    LearningSignals,
    carried_over,
    initial_learner_state,
    learn_step,
    learned_tire,
    make_learner_params,
    slip_for_force,
)
from canest.tire import friction_ellipse_factor, hiemer_lateral_force_n, load_factor
from canest.vehicle import PRESETS

#: the reference plant rolls quasi-statically (no roll lag)
STATIC_ROLL = "[vehicle]\nroll_lag_s = 0.0\n"
BMW = dataclasses.replace(PRESETS["bmw-320i"], roll_lag_s=0.0)


def _rear_law_k2_80_percent() -> str:
    """The preset's rear law with its slope k2 20 % low: a stated law is stated whole
    (canest.vehicle.stated_tire), so its other parameters are stated with it."""
    tire = BMW.tire_rear
    return (
        f"[vehicle.tire_rear]\nk2_per_rad = {tire.k2_per_rad * 0.8!r}\nk1_n = {tire.k1_n!r}\n"
        f"peak_ratio = {tire.peak_ratio!r}\ncamber_thrust_ratio = {tire.camber_thrust_ratio!r}\n"
        f"camber_ay_scale_mps2 = {tire.camber_ay_scale_mps2!r}\n"
    )


def _learned(samples, toml: str) -> LearnedTire:
    estimator = create_estimator(parse_config(STATIC_ROLL + toml))
    for s in samples:
        estimator.update(s.snapshot, 0.01)
    learned = estimator.learned_tire
    assert learned is not None
    return learned


@pytest.fixture(scope="module")
def weaving():
    """Sine steering at 0.5 Hz and 25 m/s, ±0.5 g: transients on both axles."""
    return simulate(BMW, sine(math.radians(1.4), 0.5), 25.0, 12.0)


def test_the_law_inverts_canests_axle_law():
    k2, peak, scale = 25.0, 1.6, 1.3
    load = 2 * load_factor(3000.0, 1e9)
    alpha = math.radians(2.0)
    # the axle law: load·(2P/π)·atan(π·k2·α/(2P·s))
    force = 2 * hiemer_lateral_force_n(alpha / scale, 3000.0, 1e9, k2, peak)
    back, d_scale, d_peak = slip_for_force(force, load, k2, scale, peak)
    assert back == pytest.approx(alpha, rel=1e-9)
    assert d_scale == pytest.approx(alpha / scale, rel=1e-9)
    h = 1e-6  # ∂α/∂P by a finite difference: more saturation, less slip for the same force
    plus, _, _ = slip_for_force(force, load, k2, scale, peak + h)
    assert d_peak == pytest.approx((plus - back) / h, rel=1e-4) and d_peak < 0.0


def test_a_law_configured_too_soft_is_learned_back(weaving):
    """Rear k2 configured 20 % low (a datasheet-grade law): the learned stiffness comes back,
    to within the dead zone (5 % of the slip, plus the timing band in the transients) from
    which on an innovation is taken for the relation's own error."""
    learned = _learned(weaving, _rear_law_k2_80_percent())
    assert learned.stiffness_scale_rear == pytest.approx(1.25, rel=0.1)
    assert learned.stiffness_scale_rear_std < 0.5 * 0.3  # it knows it has learned
    assert learned.stiffness_scale_front == pytest.approx(1.0, abs=0.08)


def test_a_right_law_stays_as_it_is(weaving):
    learned = _learned(weaving, "")
    assert learned.stiffness_scale_front == pytest.approx(1.0, abs=0.02)
    assert learned.stiffness_scale_rear == pytest.approx(1.0, abs=0.02)
    assert learned.peak_ratio_rear == pytest.approx(BMW.tire_rear.peak_ratio, rel=0.02)


def test_low_friction_brings_the_saturation_down():
    """The plant's tires at 55 % of the configured law's saturation, driven into it: the
    learned peak ratio falls (and not below the plant's much), the configured one does not
    move."""
    slippery = dataclasses.replace(
        BMW,
        tire_front=dataclasses.replace(BMW.tire_front, peak_ratio=0.55 * BMW.tire_front.peak_ratio),
        tire_rear=dataclasses.replace(BMW.tire_rear, peak_ratio=0.55 * BMW.tire_rear.peak_ratio),
    )
    samples = simulate(slippery, sine(math.radians(3.5), 0.4), 16.0, 12.0)
    assert max(abs(x.ay_mps2) for x in samples) > 5.0  # into the saturation
    learned = _learned(samples, "")
    assert learned.peak_ratio_rear < 0.85 * BMW.tire_rear.peak_ratio
    assert learned.peak_ratio_rear > 0.45 * BMW.tire_rear.peak_ratio
    assert learned.peak_ratio_front < 0.85 * BMW.tire_front.peak_ratio


def test_nothing_is_learned_driving_straight():
    toml = _rear_law_k2_80_percent()
    straight = simulate(BMW, lambda t: 0.0, 25.0, 5.0)
    learned = _learned(straight, toml)
    assert learned.stiffness_scale_rear == 1.0 and learned.stiffness_scale_rear_std == 0.3
    # turning into a steady circle (the ramp a transient, the circle the understeer
    # relation) moves it towards the plant's
    steady = simulate(BMW, ramp_and_hold(math.radians(1.0), 0.5), 25.0, 8.0)
    turned = _learned(steady, toml)
    assert turned.stiffness_scale_rear > 1.08 and turned.stiffness_scale_rear_std < 0.5 * 0.3


def test_what_was_learned_survives_a_reset_and_can_be_restored(weaving):
    config = parse_config(STATIC_ROLL + _rear_law_k2_80_percent())
    estimator = create_estimator(config)
    for s in weaving:
        estimator.update(s.snapshot, 0.01)
    learned = estimator.learned_tire
    assert learned is not None
    estimator.reset()
    assert estimator.learned_tire == learned  # kept while the state is gone
    estimator.update(weaving[0].snapshot, 0.01)  # re-initialised from it
    again = estimator.learned_tire
    assert again is not None
    assert again.stiffness_scale_rear == pytest.approx(learned.stiffness_scale_rear, rel=1e-9)
    # a new drive starts from what the last one persisted
    fresh = create_estimator(config)
    fresh.restore_learned_tire(learned)
    fresh.update(weaving[0].snapshot, 0.01)
    restored = fresh.learned_tire
    assert restored is not None
    # ... as far as the drive pinned it down: the share of the prior variance it removed
    carried = carried_over(learned, fresh.params.learner)
    assert restored.stiffness_scale_rear == pytest.approx(carried.stiffness_scale_rear, rel=1e-9)
    assert 1.0 < restored.stiffness_scale_rear < learned.stiffness_scale_rear
    assert restored.stiffness_scale_rear_std == pytest.approx(
        learned.stiffness_scale_rear_std,
        rel=1e-3,  # one tick of the random walk
    )


def test_a_new_drive_keeps_of_each_learned_value_what_the_data_pinned_down():
    params = make_learner_params(1.2, 1.4, 25.0, 25.0, 1.6, 1.8, (0.2, 0.03), (0.5, 0.5), 9.0, 0.0)
    # front: stiffness learned with its compliance deviation at a tenth of the prior's (kept
    # but for 1 %); saturation moved with its deviation back at the prior's (never observed:
    # back to the law). Rear: the compliance at its prior (a fitted law's 3 %: back to the
    # law); the saturation's relative deviation half the prior's: 3/4 of the departure kept
    learned = LearnedTire(1.25, 1.0, 1.05, 1.4, 0.02 * 1.25**2, 0.5, 0.03 * 1.05**2, 0.35)
    carried = carried_over(learned, params)
    compliance = 1.0 + 0.99 * (1.0 / 1.25 - 1.0)
    assert carried.stiffness_scale_front == pytest.approx(1.0 / compliance, rel=1e-9)
    assert carried.peak_ratio_front == pytest.approx(1.6, rel=1e-9)
    assert carried.stiffness_scale_rear == pytest.approx(1.0, rel=1e-9)
    assert carried.peak_ratio_rear == pytest.approx(1.8 + 0.75 * (1.4 - 1.8), rel=1e-9)
    assert carried[4:] == learned[4:]  # the deviations are kept
    # a saturation above the configured law is the law's (the learned P only comes down)
    above = carried_over(learned._replace(peak_ratio_front=2.5, peak_ratio_front_std=0.01), params)
    assert above.peak_ratio_front == pytest.approx(1.6, rel=1e-9)


def test_the_learned_saturation_never_exceeds_the_configured_law():
    params = make_learner_params(1.2, 1.4, 25.0, 25.0, 1.6, 1.8, (0.2, 0.2), (0.5, 0.5), 9.0, 0.0)
    state = initial_learner_state(params, 0.0)
    # a force balance far above what the law can give: P would want to rise
    for k in range(400):
        t = 0.01 * k
        force = 9000.0 * math.sin(2 * math.pi * 0.5 * t)
        sig = LearningSignals(20.0, 0.0, 0.0, 0.0, force, force, 4000.0, 4000.0)
        state = learn_step(state, sig, params, 0.01)
    learned = learned_tire(state)
    assert learned.peak_ratio_front <= 1.6 and learned.peak_ratio_rear <= 1.8
    assert all(math.isfinite(x) for x in learned)


def _bent_tire_drive(
    params,
    tire,
    compliance: float,
    bend: float,
    peak_g: float,
    seconds: float = 60.0,
    freq_hz: float = 0.5,
) -> LearnedTire:
    """The learner (configured ``params``) on a synthetic weave whose kinematics are exact
    (a_y/V − r = dβ/dt) and whose tires (the law of ``tire``'s k2 and saturation) slip
    ``compliance`` times as much and bend earlier than its atan: the slip is
    compliance·α_law·(1 + bend·x²), x the force's share of the saturation (a real tire's
    shape below the limit, which the law's one saturation parameter cannot follow)."""
    lf, lr, v, dt, mass = params.lf_m, params.lr_m, 25.0, 0.01, 1500.0
    load_f, load_r = 8000.0, 7000.0
    amp = peak_g * 9.81 / v

    def world(t: float) -> tuple[float, float, float, float, float]:
        r = amp * math.sin(2 * math.pi * freq_hz * t)
        f_f, f_r = mass * v * r * lr / (lf + lr), mass * v * r * lf / (lf + lr)
        slips = []
        for force, load, k2, peak in (
            (f_f, load_f, tire.k2_front_per_rad, tire.peak_front),
            (f_r, load_r, tire.k2_rear_per_rad, tire.peak_rear),
        ):
            law, _, _ = slip_for_force(force, load, k2, compliance, peak)
            slips.append(law * (1.0 + bend * (force / (peak * load)) ** 2))
        beta = lr * r / v - slips[1]
        return r, beta, slips[0] + beta + lf * r / v, f_f, f_r

    state = initial_learner_state(params, 0.0)
    for k in range(int(seconds / dt)):
        r, beta, delta, f_f, f_r = world(k * dt)
        beta_next = world((k + 1) * dt)[1]
        ay = v * (r + (beta_next - beta) / dt)
        sig = LearningSignals(v, r, ay, delta, f_f, f_r, load_f, load_r)
        state = learn_step(state, sig, params, dt)
    return learned_tire(state)


def test_a_compliant_tire_below_the_limit_is_learned_as_a_compliance():
    """Exact kinematics, a tire half again as compliant as the law and bending earlier than
    it (7 % more slip at 0.35 g): the compliance is learned (to the bent tire's secant over
    the weave), the saturation, barely observable this far below the limit, stays within
    1 % of the law (docs/accuracy.md, "The tire learner's prediction")."""
    params = make_learner_params(
        1.3, 1.5, 25.0, 20.0, math.pi / 2, math.pi / 2, (0.3, 0.3), (0.5, 0.5), 0.0, 0.0
    )
    learned = _bent_tire_drive(params, params, compliance=1.5, bend=1.5, peak_g=0.35)
    # the secant compliance of the bent tire over the weave: 1.5·(1 + 1.5·x²), x ≲ 0.22
    assert learned.stiffness_scale_rear == pytest.approx(1.0 / 1.55, rel=0.05)
    assert learned.stiffness_scale_front == pytest.approx(1.0 / 1.55, rel=0.05)
    assert learned.stiffness_scale_rear_std < 0.5 * 0.3  # it knows it has learned
    assert learned.peak_ratio_rear == pytest.approx(math.pi / 2, rel=0.01)
    assert learned.peak_ratio_front == pytest.approx(math.pi / 2, rel=0.01)


def test_learning_off_is_the_configured_law():
    config = parse_config("[estimator.adaptive]\nlearn_tire = false\n")
    estimator = create_estimator(config)
    samples = simulate(BMW, sine(math.radians(1.0), 0.5), 25.0, 2.0)
    for s in samples:
        estimator.update(s.snapshot, 0.01)
    assert estimator.learned_tire is None


def test_the_friction_ellipse_takes_lateral_capacity_with_longitudinal_force():
    assert friction_ellipse_factor(0.0, 4000.0) == 1.0
    assert friction_ellipse_factor(2400.0, 4000.0) == pytest.approx(0.8)
    assert friction_ellipse_factor(-2400.0, 4000.0) == pytest.approx(0.8)  # braking alike
    assert friction_ellipse_factor(4000.0, 4000.0) == pytest.approx(0.1)  # never all of it
    assert friction_ellipse_factor(100.0, 0.0) == pytest.approx(0.1)
