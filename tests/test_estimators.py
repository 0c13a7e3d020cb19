"""The estimators as the service calls them: convergence, symmetry, gating, resets."""

from __future__ import annotations

import dataclasses
import math

import pytest
from bicycle_plant import ramp_and_hold, simulate, sine

from canest.config import Config, parse_config
from canest.errors import ConfigError, EstimationError
from canest.estimators import REGISTRY, create_estimator, estimator_module
from canest.estimators.base import Estimate, InputFlag
from canest.estimators.preprocess import (
    cg_speed_from_wheels_mps,
    observer_inputs,
    roll_compensated_ay_mps2,
)
from canest.estimators.runner import INIT_STRETCH_S
from canest.vehicle import PRESETS

VEHICLE = PRESETS["bmw-320i"]
CONFIG = Config()
MODEL_BASED = ("adaptive-smo", "smo", "linear-kf", "ekf-dugoff")


def run(name, samples, config=CONFIG, dt_s=0.01):
    estimator = create_estimator(config, name)
    return [estimator.update(s.snapshot, dt_s) for s in samples]


def rms_deg(values):
    return math.degrees(math.sqrt(sum(v * v for v in values) / len(values)))


@pytest.fixture(scope="module")
def steady_turn():
    """A ramp to a steady 0.45 g left turn at 25 m/s."""
    return simulate(VEHICLE, ramp_and_hold(math.radians(1.0), 1.0), 25.0, 6.0)


@pytest.fixture(scope="module")
def hard_turn():
    """A ramp to a steady 0.85 g turn at 20 m/s: the tires well into their nonlinear range."""
    return simulate(VEHICLE, ramp_and_hold(math.radians(3.0), 1.5), 20.0, 6.0)


def test_every_registered_estimator_returns_a_complete_estimate(steady_turn):
    for name in REGISTRY:
        out = run(name, steady_turn)
        last = out[-1]
        assert isinstance(last, Estimate) and last.sideslip_valid, name
        assert 0.0 <= last.confidence <= 1.0, name
        assert math.isfinite(last.sideslip_rad) and last.reason == "", name
        # the first INIT_STRETCH_S of valid inputs: no initialisation yet, invalid, degraded
        first = next(i for i, o in enumerate(out) if o.sideslip_valid)
        assert out[first].reset and out[first].degraded, name
        assert out[first].t_s == pytest.approx(INIT_STRETCH_S), name
        assert all(
            o.degraded and o.reason == "inputs settling before initialisation" for o in out[:first]
        ), name


@pytest.mark.parametrize("name", MODEL_BASED)
def test_the_initialisation_is_dated_back_to_the_start_of_its_stretch(name, monkeypatch):
    """Waiting INIT_STRETCH_S for trustworthy inputs costs no accuracy: from its first valid
    tick on, the estimate is the one of an observer initialised at the stretch's first tick
    (here the steering ramps from the start: the tire learner's filters and the yaw
    acceleration's differentiator would otherwise start mid-transient)."""
    samples = simulate(VEHICLE, ramp_and_hold(math.radians(1.0), 1.0, start_s=0.0), 25.0, 2.0)
    dated_back = run(name, samples)
    monkeypatch.setattr("canest.estimators.runner.INIT_STRETCH_S", 0.0)
    at_once = run(name, samples)
    first = next(i for i, o in enumerate(dated_back) if o.sideslip_valid)
    assert first == 10 and at_once[0].sideslip_valid
    for a, b in zip(dated_back[first:], at_once[first:], strict=True):
        assert a.sideslip_rad == b.sideslip_rad, (name, a.t_s)
        assert a.fy_rl_n == b.fy_rl_n, (name, a.t_s)


class _CountingCore:
    """An estimator module whose step() calls are counted."""

    def __init__(self, module):
        self._module = module
        self.steps = 0

    def __getattr__(self, attribute):
        return getattr(self._module, attribute)

    def step(self, *args):
        self.steps += 1
        return self._module.step(*args)


def test_at_1_khz_the_initialisation_steps_through_a_thinned_stretch(monkeypatch):
    """101 ticks of stretch at 1 kHz: the initialising tick costs at most CATCH_UP_MAX_STEPS
    observer steps besides its own, and lands close to an observer that ran all along."""
    from canest.estimators.runner import CATCH_UP_MAX_STEPS

    steer = ramp_and_hold(math.radians(1.0), 1.0, start_s=0.0)
    samples = simulate(VEHICLE, steer, 25.0, 0.5, rate_hz=1000.0)
    estimator = create_estimator(CONFIG)
    counting = _CountingCore(estimator._core)
    estimator._core = counting
    steps = []
    outs = []
    for s in samples:
        before = counting.steps
        outs.append(estimator.update(s.snapshot, 0.001))
        steps.append(counting.steps - before)
    first = next(i for i, o in enumerate(outs) if o.sideslip_valid)
    assert first == 100 and outs[first].reset
    assert steps[first] == CATCH_UP_MAX_STEPS + 1
    assert max(steps[:first] + steps[first + 1 :]) <= 1
    monkeypatch.setattr("canest.estimators.runner.INIT_STRETCH_S", 0.0)
    at_once = run("adaptive-smo", samples, dt_s=0.001)
    for a, b in zip(outs[first:], at_once[first:], strict=True):
        assert a.sideslip_rad == pytest.approx(b.sideslip_rad, abs=math.radians(0.02)), a.t_s


def test_unknown_estimator_names_are_errors():
    with pytest.raises(EstimationError, match="unknown estimator 'nope'"):
        create_estimator(CONFIG, "nope")
    with pytest.raises(ConfigError, match=r"estimator\.name must be one of"):
        parse_config('[estimator]\nname = "nope"\n')


def _sideslip(state):
    if hasattr(state, "x"):  # the EKF's state is [vx, vy, ...]
        return math.atan2(state.x[1], state.x[0])
    return state.sideslip_rad


@pytest.mark.parametrize("name", MODEL_BASED)
def test_converges_from_a_wrong_initial_sideslip_on_a_steady_turn(name, steady_turn):
    """Started 2° off on a steady turn, the estimate joins the undisturbed one within 1.5 s."""
    module = estimator_module(name)
    turning = [s for s in steady_turn if s.snapshot.t_s >= 2.0]
    reference, disturbed = create_estimator(CONFIG, name), create_estimator(CONFIG, name)
    first = observer_inputs(turning[0].snapshot, VEHICLE)
    state = module.initial_state(first, disturbed.params)
    if name == "ekf-dugoff":
        x = state.x.copy()
        x[1] += x[0] * math.radians(2.0)
        state = state._replace(x=x)
    else:
        state = state._replace(sideslip_rad=state.sideslip_rad + math.radians(2.0))
    assert math.degrees(abs(_sideslip(state) - turning[0].sideslip_rad)) > 1.5
    reference.state = module.initial_state(first, reference.params)
    disturbed.state = state
    for s in turning:
        a = reference.update(s.snapshot, 0.01)
        b = disturbed.update(s.snapshot, 0.01)
        if s.snapshot.t_s >= 3.5:
            assert math.degrees(abs(a.sideslip_rad - b.sideslip_rad)) < 0.02, name
    # and the undisturbed estimate is close to the truth (within the linear tire's error)
    assert math.degrees(abs(a.sideslip_rad - turning[-1].sideslip_rad)) < 0.15


def test_adaptive_smo_tracks_the_steady_turn_and_forces(steady_turn):
    out = run("adaptive-smo", steady_turn)
    tail = [(o, s) for o, s in zip(out, steady_turn, strict=True) if s.snapshot.t_s > 3.0]
    assert rms_deg([o.sideslip_rad - s.sideslip_rad for o, s in tail]) < 0.03
    o, s = tail[-1]
    for est, true in zip((o.fy_fl_n, o.fy_fr_n, o.fy_rl_n, o.fy_rr_n), s.fy_n, strict=True):
        assert est == pytest.approx(true, rel=0.05)
    # the balance forces see the same axle forces
    assert o.fy_front_balance_n == pytest.approx(s.fy_n[0] + s.fy_n[1], rel=0.03)
    assert o.fy_rear_balance_n == pytest.approx(s.fy_n[2] + s.fy_n[3], rel=0.03)


def test_adaptation_beats_constant_stiffness_in_the_nonlinear_range(hard_turn):
    """At 0.85 g the linear-tire observers are far off; the adapted one is not (Hiemer's result)."""
    errors = {}
    for name in ("adaptive-smo", "smo", "linear-kf"):
        out = run(name, hard_turn)
        errors[name] = rms_deg(
            [
                o.sideslip_rad - s.sideslip_rad
                for o, s in zip(out, hard_turn, strict=True)
                if s.snapshot.t_s > 1.0
            ]
        )
    assert errors["adaptive-smo"] < 0.3
    assert errors["smo"] > 2.0 * errors["adaptive-smo"]
    assert errors["linear-kf"] > 2.0 * errors["adaptive-smo"]


@pytest.mark.parametrize("name", list(REGISTRY))
def test_mirrored_maneuver_gives_mirrored_sideslip_and_forces(name):
    steer = sine(math.radians(1.5), 0.4)
    left = run(name, simulate(VEHICLE, steer, 22.0, 4.0))
    right = run(name, simulate(VEHICLE, steer, 22.0, 4.0, mirror=True))
    for a, b in zip(left[5:], right[5:], strict=True):
        assert a.sideslip_valid == b.sideslip_valid
        if not a.sideslip_valid:  # before the initialisation (INIT_STRETCH_S)
            continue
        assert b.sideslip_rad == pytest.approx(-a.sideslip_rad, abs=1e-9)
        if name != "kinematic":
            assert b.fy_fl_n == pytest.approx(-a.fy_fr_n, abs=1e-6)
            assert b.fy_rl_n == pytest.approx(-a.fy_rr_n, abs=1e-6)
            assert b.fy_front_balance_n == pytest.approx(-a.fy_front_balance_n, abs=1e-6)
            assert b.c_front_npr == pytest.approx(a.c_front_npr, rel=1e-9)


def test_published_forces_can_be_the_balance_ones(steady_turn):
    config = parse_config('[estimator.forces]\npublish = "balance"\n')
    o = run("adaptive-smo", steady_turn, config)[-1]
    assert o.fy_fl_n + o.fy_fr_n == pytest.approx(o.fy_front_balance_n)
    assert o.fy_rl_n + o.fy_rr_n == pytest.approx(o.fy_rear_balance_n)


def test_switching_off_the_ay_measurement_is_the_adaptive_observer_alone(steady_turn):
    config = parse_config("[estimator.adaptive]\nuse_ay = false\n")
    with_ay = run("adaptive-smo", steady_turn)[-1]
    without = run("adaptive-smo", steady_turn, config)[-1]
    assert with_ay.sideslip_rad != without.sideslip_rad
    assert without.sideslip_rad == pytest.approx(
        steady_turn[-1].sideslip_rad, abs=math.radians(0.05)
    )


# --------------------------------------------------------------------------
# Gating, hold and reset
# --------------------------------------------------------------------------
def test_low_speed_is_gated_invalid_and_the_state_dropped(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:50]:
        estimator.update(s.snapshot, 0.01)
    slow = steady_turn[50].snapshot._replace(
        wheel_speed_fl_mps=1.0,
        wheel_speed_fr_mps=1.0,
        wheel_speed_rl_mps=1.0,
        wheel_speed_rr_mps=1.0,
    )
    out = estimator.update(slow, 0.01)
    assert not out.sideslip_valid and out.reason == "below minimum speed"
    assert math.isnan(out.sideslip_rad) and out.confidence == 0.0
    assert out.speed_mps == pytest.approx(1.0, abs=0.05)
    again = estimator.update(steady_turn[51].snapshot, 0.01)
    assert again.sideslip_valid and again.reset and again.degraded


def test_reversing_is_gated(steady_turn):
    estimator = create_estimator(CONFIG)
    out = estimator.update(steady_turn[10].snapshot._replace(reversing=True), 0.01)
    assert not out.sideslip_valid and out.reason == "reversing"


def test_stale_inputs_hold_the_state_then_resume_without_reset(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:300]:
        estimator.update(s.snapshot, 0.01)
    held = estimator.state
    stale = steady_turn[300].snapshot._replace(valid=int(InputFlag.REQUIRED & ~InputFlag.YAW_RATE))
    out = estimator.update(stale, 0.01)
    assert not out.sideslip_valid and "yaw_rate" in out.reason
    assert estimator.state is held
    back = estimator.update(steady_turn[301].snapshot, 0.02)
    assert back.sideslip_valid and not back.reset
    assert back.sideslip_rad == pytest.approx(steady_turn[301].sideslip_rad, abs=math.radians(0.05))


def test_inputs_stale_for_too_long_drop_the_state(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:100]:
        estimator.update(s.snapshot, 0.01)
    stale = steady_turn[100].snapshot._replace(valid=0)
    for _ in range(60):  # 0.6 s > hold_max_s = 0.5 s
        estimator.update(stale, 0.01)
    assert estimator.state is None
    # re-initialised once the inputs are back for INIT_STRETCH_S (10 ticks), not before
    outs = [estimator.update(s.snapshot, 0.01) for s in steady_turn[160:172]]
    assert [o.reset for o in outs].index(True) == 10
    assert not any(o.sideslip_valid for o in outs[:10])


def test_nan_inputs_never_reach_the_observer(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:50]:
        estimator.update(s.snapshot, 0.01)
    out = estimator.update(steady_turn[50].snapshot._replace(ay_mps2=math.nan), 0.01)
    assert not out.sideslip_valid and out.reason == "inputs not finite"
    assert math.isfinite(estimator.state.sideslip_rad)


def test_divergence_resets_and_flags(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:11]:  # initialised after INIT_STRETCH_S
        estimator.update(s.snapshot, 0.01)
    estimator.state = estimator.state._replace(sideslip_rad=math.radians(80.0))
    out = estimator.update(steady_turn[11].snapshot, 0.01)
    assert not out.sideslip_valid and out.reset and "diverged" in out.reason
    # the inputs have been steady all along: re-initialised on the next tick
    assert estimator.update(steady_turn[12].snapshot, 0.01).sideslip_valid


def test_a_long_tick_gap_reinitialises(steady_turn):
    estimator = create_estimator(CONFIG)
    estimator.update(steady_turn[0].snapshot, 0.01)
    out = estimator.update(steady_turn[100].snapshot, 1.0)
    assert out.sideslip_valid and out.reset


def test_a_reinitialisation_after_a_tick_gap_starts_after_the_gap(steady_turn):
    """The stretch before a gap longer than hold_max_s is not stepped through: the observer
    starts from the inputs after it, as one that never saw the old ones."""
    gapped = create_estimator(CONFIG)
    for s in steady_turn[:20]:
        gapped.update(s.snapshot, 0.01)
    after_gap = gapped.update(steady_turn[120].snapshot, 1.0)
    fresh = create_estimator(CONFIG)
    fresh.update(steady_turn[119].snapshot, 0.01)
    first = fresh.update(steady_turn[120].snapshot, 1.0)
    assert after_gap.reset and first.reset
    assert after_gap.sideslip_rad == first.sideslip_rad


def test_long_ticks_are_substepped_and_stay_stable(steady_turn):
    """A 40 ms tick at 4 m/s would make one explicit Euler step unstable."""
    config = dataclasses.replace(CONFIG)
    slow = simulate(VEHICLE, ramp_and_hold(math.radians(5.0), 1.0), 4.0, 4.0, rate_hz=25.0)
    out = run("adaptive-smo", slow, config, dt_s=0.04)
    err = [
        o.sideslip_rad - s.sideslip_rad
        for o, s in zip(out, slow, strict=True)
        if s.snapshot.t_s > 2.0
    ]
    assert rms_deg(err) < 0.2


# --------------------------------------------------------------------------
# Pre-processing
# --------------------------------------------------------------------------
def test_speed_from_wheels_ignores_one_spinning_or_locked_wheel(steady_turn):
    snap = steady_turn[-1].snapshot
    true_speed = cg_speed_from_wheels_mps(
        snap, VEHICLE, snap.steering_wheel_angle_rad / VEHICLE.steering_ratio
    )
    assert true_speed == pytest.approx(25.0, rel=0.01)
    for wheel in ("fl", "fr", "rl", "rr"):
        for bad in (0.0, 40.0):
            broken = snap._replace(**{f"wheel_speed_{wheel}_mps": bad})
            speed = cg_speed_from_wheels_mps(
                broken, VEHICLE, snap.steering_wheel_angle_rad / VEHICLE.steering_ratio
            )
            assert speed == pytest.approx(true_speed, rel=0.01)


def test_steering_ratio_converts_the_hand_wheel_angle(steady_turn):
    snap = steady_turn[-1].snapshot
    inputs = observer_inputs(snap, VEHICLE)
    assert inputs.road_wheel_angle_rad == pytest.approx(
        snap.steering_wheel_angle_rad / VEHICLE.steering_ratio
    )
    assert inputs.road_wheel_angle_rad == pytest.approx(math.radians(1.0))


# --------------------------------------------------------------------------
# Sensor offsets, roll compensation, rear-axle anchor
# --------------------------------------------------------------------------
def test_roll_compensation_inverts_the_tilted_accelerometer():
    k = math.radians(9.0) / 9.81  # 9°/g
    for ay in (-8.0, -2.0, 0.0, 0.5, 4.0, 8.5):
        roll = k * ay
        measured = ay * math.cos(roll) + 9.81 * math.sin(roll)
        assert roll_compensated_ay_mps2(measured, 9.0) == pytest.approx(
            ay, abs=1e-4 * abs(ay) + 1e-9
        )
    assert roll_compensated_ay_mps2(3.0, 0.0) == 3.0


def test_yaw_rate_and_ay_offsets_are_learned_while_driving_straight():
    straight = simulate(VEHICLE, lambda t: 0.0, 20.0, 8.0)
    yaw_bias, ay_bias = math.radians(0.4), 0.08
    estimator = create_estimator(CONFIG)
    for s in straight:
        snap = s.snapshot._replace(
            yaw_rate_radps=s.snapshot.yaw_rate_radps + yaw_bias,
            ay_mps2=s.snapshot.ay_mps2 + ay_bias,
        )
        out = estimator.update(snap, 0.01)
    assert estimator.offsets.yaw_rate_radps == pytest.approx(yaw_bias, abs=math.radians(0.01))
    assert estimator.offsets.ay_mps2 == pytest.approx(ay_bias, abs=0.005)
    assert abs(out.sideslip_rad) < math.radians(0.01)


def test_offsets_are_not_learned_in_a_turn_and_survive_a_reset(steady_turn):
    estimator = create_estimator(CONFIG)
    for s in steady_turn[300:]:  # already cornering at 0.45 g
        estimator.update(s.snapshot._replace(yaw_rate_radps=s.snapshot.yaw_rate_radps + 0.01), 0.01)
    assert estimator.offsets.learned_s == 0.0
    estimator.offsets = estimator.offsets._replace(yaw_rate_radps=0.003, learned_s=10.0)
    estimator.reset()
    assert estimator.offsets.yaw_rate_radps == 0.003


def _front_law_with_k2_scaled(scale: float) -> str:
    """The preset's front tire law with its slope k2 off by ``scale``: a stated law is stated
    whole (canest.vehicle.stated_tire), so its other parameters are stated with it."""
    tire = VEHICLE.tire_front
    return (
        f"[vehicle.tire_front]\nk2_per_rad = {tire.k2_per_rad * scale:.4f}\n"
        f"k1_n = {tire.k1_n!r}\npeak_ratio = {tire.peak_ratio!r}\n"
        f"camber_thrust_ratio = {tire.camber_thrust_ratio!r}\n"
        f"camber_ay_scale_mps2 = {tire.camber_ay_scale_mps2!r}\n"
    )


def test_rear_anchor_makes_the_sideslip_independent_of_the_front_tire(steady_turn):
    """The rear anchor and the a_y blend make the steady β less sensitive to the front tire
    law: with a 20 % error in it, the default observer's β error is well below the purely
    model-based one's (0.61 of it on this plant). Fully independent it is only with the
    measured yaw rate in the β equation and w = 1 (r̂ carries the model's yaw-moment error
    otherwise: 0.08 of it). The tire learning is off: it would correct the front law itself
    (tests/test_tire_learning.py), and this is about the anchor."""
    wrong_front = _front_law_with_k2_scaled(1.2) + "[estimator.adaptive]\nlearn_tire = false\n"
    truth = steady_turn[-1].sideslip_rad
    pure = parse_config(wrong_front + "kinematic_weight = 1.0\nmeasured_yaw_rate = true\n")
    anchored = run("adaptive-smo", steady_turn, pure)[-1].sideslip_rad
    default = run("adaptive-smo", steady_turn, parse_config(wrong_front))[-1].sideslip_rad
    model_only = parse_config(
        wrong_front + "kinematic_weight = 0.0\nrear_anchor_time_constant_s = 0.0\n"
    )
    unanchored = run("adaptive-smo", steady_turn, model_only)[-1].sideslip_rad
    assert abs(unanchored - truth) > math.radians(0.05)
    assert abs(anchored - truth) < 0.25 * abs(unanchored - truth)
    assert abs(default - truth) < 0.7 * abs(unanchored - truth)


def test_the_camber_term_is_what_matches_a_cambering_plant(steady_turn):
    """The plant's tires make roll camber thrust (the preset's law); an observer told the tire
    has none (k3 = 0) is measurably off in the steady turn, the default one is not."""
    truth = [s.sideslip_rad for s in steady_turn if s.snapshot.t_s > 3.0]

    def error(config: Config) -> float:
        out = [o for o, s in zip(run("adaptive-smo", steady_turn, config), steady_turn,
               strict=True) if s.snapshot.t_s > 3.0]  # fmt: skip
        return rms_deg([o.sideslip_rad - t for o, t in zip(out, truth, strict=True)])

    no_camber = parse_config(
        "[vehicle.tire_front]\ncamber_thrust_ratio = 0.0\n"
        "[vehicle.tire_rear]\ncamber_thrust_ratio = 0.0\n"
    )
    assert error(no_camber) > 0.03
    assert error(CONFIG) < 0.3 * error(no_camber)


def test_published_forces_take_their_level_from_the_force_balance(steady_turn):
    """With a 20 % wrong front tire law the tire-law forces are off in the steady turn; the
    complementary filter pulls their level to the force balance, which needs no tire model."""
    wrong_front = _front_law_with_k2_scaled(1.2)
    law_only = parse_config(
        wrong_front + "[estimator.adaptive]\nforce_balance_time_constant_s = 0\n"
    )
    blended = parse_config(wrong_front)
    true_front = steady_turn[-1].fy_n[0] + steady_turn[-1].fy_n[1]
    law = run("adaptive-smo", steady_turn, law_only)[-1]
    out = run("adaptive-smo", steady_turn, blended)[-1]
    assert abs(law.fy_fl_n + law.fy_fr_n - true_front) > 0.04 * true_front
    assert out.fy_fl_n + out.fy_fr_n == pytest.approx(true_front, rel=0.02)
    # shared by the wheels in proportion to their loads: the outer (right) wheel carries more
    assert out.fy_fr_n > out.fy_fl_n > 0.0
    # the sideslip itself is untouched by the force filter
    assert out.sideslip_rad == law.sideslip_rad


def test_force_balance_holds_the_double_track_moment_of_the_steered_wheels(hard_turn):
    """At 3° of steering the outer front wheel's larger force, tilted by δ, turns the car
    back: the single-track balance then puts too much force on the rear axle."""
    s = hard_turn[-1]
    true_rear = s.fy_n[2] + s.fy_n[3]
    single = parse_config("[estimator.adaptive]\ndouble_track_front = false\n")
    with_term = run("adaptive-smo", hard_turn)[-1].fy_rear_balance_n
    without = run("adaptive-smo", hard_turn, single)[-1].fy_rear_balance_n
    assert without > true_rear * 1.004  # the single-track balance is off by more than 0.4 %
    assert abs(with_term - true_rear) < 0.8 * abs(without - true_rear)


# --------------------------------------------------------------------------
# Configuration of the estimators
# --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[estimator.adaptive]\nkinematic_weight = 1.5\n",
            "estimator.adaptive.kinematic_weight must be <= 1, got 1.5",
        ),
        (
            "[estimator.smo]\nyaw_gain_per_s = 0\n",
            "estimator.smo.yaw_gain_per_s must be > 0, got 0",
        ),
        (
            "[estimator.forces]\npublish = 'both'\n",
            "estimator.forces.publish must be 'tire-law' or 'balance'",
        ),
        (
            "[estimator]\nconfidence_cond_best = 1e4\nconfidence_cond_worst = 100.0\n",
            "estimator.confidence_cond_worst must be > estimator.confidence_cond_best",
        ),
        ("[estimator.kalman]\nr_ay = -1\n", "estimator.kalman.r_ay must be > 0, got -1"),
        ("[estimator.ekf]\nq_adaptation = 0\n", "estimator.ekf.q_adaptation must be > 0, got 0"),
        (
            "[vehicle]\nroll_gradient_deg_per_g = 30\n",
            "vehicle.roll_gradient_deg_per_g must be <= 20, got 30",
        ),
        (
            "[estimator.adaptive]\nkinematik_weight = 0.5\n",
            "did you mean estimator.adaptive.kinematic_weight?",
        ),
    ],
)
def test_estimator_configuration_errors_are_precise(text, message):
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    assert message in str(info.value)


def test_the_shipped_example_config_selects_the_default_estimator():
    from pathlib import Path

    config = parse_config(
        (Path(__file__).resolve().parents[1] / "config" / "canest.toml").read_text()
    )
    assert config.estimator.name == "adaptive-smo"
    assert create_estimator(config).name == "adaptive-smo"


def test_confidence_is_monotonic_in_the_condition_number():
    from canest.estimators.smo import confidence, smo_params

    params = smo_params(VEHICLE, CONFIG.estimator)
    values = [confidence(1.0 / cond, params) for cond in (50, 100, 300, 1000, 3000, 1e4, 1e5)]
    assert values[0] == 1.0 and values[1] == pytest.approx(1.0)
    assert values[-2] == pytest.approx(0.0, abs=1e-12) and values[-1] == 0.0
    assert values == sorted(values, reverse=True)
    assert confidence(0.0, params) == 0.0 and confidence(math.nan, params) == 0.0


def test_the_yaw_rate_offset_is_learned_at_standstill(steady_turn):
    estimator = create_estimator(CONFIG)
    parked = steady_turn[0].snapshot._replace(
        yaw_rate_radps=math.radians(0.35),
        ay_mps2=0.0,
        ax_mps2=0.0,
        wheel_speed_fl_mps=0.0,
        wheel_speed_fr_mps=0.0,
        wheel_speed_rl_mps=0.0,
        wheel_speed_rr_mps=0.0,
        steering_wheel_angle_rad=0.0,
    )
    for _ in range(200):
        assert not estimator.update(parked, 0.01).sideslip_valid
    assert estimator.offsets.yaw_rate_radps == pytest.approx(math.radians(0.35), rel=1e-6)


def test_driving_offset_learning_can_be_switched_off():
    straight = simulate(VEHICLE, lambda t: 0.0, 20.0, 3.0)
    estimator = create_estimator(parse_config("[estimator]\nlearn_offsets_while_driving = false\n"))
    for s in straight:
        estimator.update(s.snapshot._replace(yaw_rate_radps=s.snapshot.yaw_rate_radps + 0.01), 0.01)
    assert estimator.offsets == type(estimator.offsets)()


# --------------------------------------------------------------------------
# the drivetrain: where m·a_x goes when the bus carries no wheel torques
# --------------------------------------------------------------------------
def _no_torque_snapshot(ax: float, ay: float = 0.0, steering_rad: float = 0.0):
    from canest.estimators.base import SensorSnapshot

    return SensorSnapshot(
        t_s=0.0,
        yaw_rate_radps=0.0,
        ay_mps2=ay,
        ax_mps2=ax,
        wheel_speed_fl_mps=20.0,
        wheel_speed_fr_mps=20.0,
        wheel_speed_rl_mps=20.0,
        wheel_speed_rr_mps=20.0,
        steering_wheel_angle_rad=steering_rad,
    )


def test_the_drive_force_goes_to_the_driven_axle_and_braking_by_the_brake_balance():
    from canest.estimators.preprocess import longitudinal_forces_n

    rwd = VEHICLE  # the BMW 320i: rear-wheel drive, 66 % of the brake force on the front
    m = rwd.mass_kg
    front, rear = longitudinal_forces_n(_no_torque_snapshot(2.0), rwd)
    assert front == 0.0 and rear == pytest.approx(2.0 * m)
    front, rear = longitudinal_forces_n(_no_torque_snapshot(-5.0), rwd)
    assert front == pytest.approx(-5.0 * m * 0.66) and rear == pytest.approx(-5.0 * m * 0.34)
    fwd = PRESETS["ford-escort"]
    front, rear = longitudinal_forces_n(_no_torque_snapshot(2.0), fwd)
    assert rear == 0.0 and front == pytest.approx(2.0 * fwd.mass_kg)
    awd = dataclasses.replace(rwd, drive="all", drive_front_share=0.4)
    front, rear = longitudinal_forces_n(_no_torque_snapshot(1.0), awd)
    assert front == pytest.approx(0.4 * m) and rear == pytest.approx(0.6 * m)
    unknown = dataclasses.replace(rwd, drive=None)  # the static-load split of old
    front, rear = longitudinal_forces_n(_no_torque_snapshot(1.0), unknown)
    assert front / rear == pytest.approx(rwd.lr_m / rwd.lf_m)


def test_the_drive_force_includes_resistances_and_the_steered_wheels_drag():
    from canest.estimators.preprocess import longitudinal_forces_n

    car = dataclasses.replace(VEHICLE, drag_area_m2=0.6, rolling_resistance=0.012)
    m = car.mass_kg
    # coasting at a_x = −0.4 m/s²: drag and rolling take 0.5·1.2·0.6·20² + 0.012·m·g, so the
    # tires push (rear-wheel drive) unless those are larger than m·0.4
    resist = 0.5 * 1.2 * 0.6 * 400.0 + 0.012 * m * 9.81
    front, rear = longitudinal_forces_n(_no_torque_snapshot(-0.4), car, speed_mps=20.0)
    assert front + rear == pytest.approx(resist - 0.4 * m)
    # in a turn the steered wheels' lateral force has a rearward component the drive overcomes
    delta = math.radians(3.0)
    front, rear = longitudinal_forces_n(_no_torque_snapshot(0.0, 6.0), VEHICLE, delta, 6.0)
    assert rear == pytest.approx(m * 6.0 * VEHICLE.lr_m / VEHICLE.wheelbase_m * math.sin(delta))


def test_drivetrain_keys_are_validated():
    config = parse_config('[vehicle]\ndrive = "all"\ndrive_front_share = 0.35\n')
    assert config.vehicle_params.drive_share_front == 0.35
    assert parse_config("").vehicle_params.drive == "rear"  # the BMW 320i preset
    with pytest.raises(ConfigError, match="drive must be one of front, rear, all"):
        parse_config('[vehicle]\ndrive = "4wd"\n')
    with pytest.raises(ConfigError, match="drive_front_share is the all-wheel-drive"):
        parse_config('[vehicle]\ndrive = "front"\ndrive_front_share = 0.5\n')
    with pytest.raises(ConfigError, match="brake_front_share"):
        parse_config("[vehicle]\nbrake_front_share = 1.5\n")


def test_a_tire_law_of_ones_own_is_known_as_a_datasheet_unless_told():
    fitted = parse_config("").vehicle_params.tire_rear
    assert fitted.stiffness_uncertainty == 0.03  # the preset's law is fitted to the car
    own = parse_config("[vehicle.tire_rear]\nk2_per_rad = 20.0\n").vehicle_params.tire_rear
    assert own.stiffness_uncertainty == 0.3 and own.peak_uncertainty == 0.5
    told = parse_config(
        "[vehicle.tire_rear]\nk2_per_rad = 20.0\nstiffness_uncertainty = 0.05\n"
    ).vehicle_params.tire_rear
    assert told.stiffness_uncertainty == 0.05


def test_combined_slip_takes_lateral_force_from_the_driven_axle():
    """Under power, the rear (driven) axle of the adaptive observer's law carries less lateral
    force at the same slip angle: the friction ellipse of each rear wheel."""
    from canest.estimators import adaptive_smo

    params = adaptive_smo.make_params(VEHICLE)
    straight = observer_inputs(_no_torque_snapshot(0.0, 5.0), VEHICLE)
    power = observer_inputs(_no_torque_snapshot(4.0, 5.0), VEHICLE)
    loads = adaptive_smo.wheel_loads_n(0.0, 5.0, params.base.loads)
    _, rear_coast = adaptive_smo._axle_laws(loads, straight, None, params)
    front_power, rear_power = adaptive_smo._axle_laws(loads, power, None, params)
    assert rear_power.left_n < rear_coast.left_n and rear_power.right_n < rear_coast.right_n
    assert front_power.left_n == pytest.approx(
        adaptive_smo.load_factor(loads.fl_n, params.k1_front_n)
    )  # the front is not driven: untouched


def test_the_observer_initialises_only_after_a_stretch_of_valid_consistent_inputs(steady_turn):
    """A corrupted first sample passes every per-signal check (there is nothing before it to
    compare with): the observer must not initialise from it."""
    estimator = create_estimator(CONFIG)
    garbage = steady_turn[0].snapshot._replace(ay_mps2=steady_turn[0].snapshot.ay_mps2 + 9.0)
    first = estimator.update(garbage, 0.01)  # a_y 9 m/s² away from yaw rate x speed
    assert not first.sideslip_valid and first.reason == "inputs settling before initialisation"
    outs = [estimator.update(s.snapshot, 0.01) for s in steady_turn[1:13]]
    # the stretch starts with the first consistent sample (t = 0.01): initialised at 0.11
    assert [o.reset for o in outs].index(True) == 10 and outs[10].t_s == pytest.approx(0.11)
    assert not any(o.sideslip_valid for o in outs[:10])
    # a required input lost during the stretch starts it again
    estimator = create_estimator(CONFIG)
    for s in steady_turn[:5]:
        estimator.update(s.snapshot, 0.01)
    estimator.update(steady_turn[5].snapshot._replace(valid=0), 0.01)
    outs = [estimator.update(s.snapshot, 0.01) for s in steady_turn[6:18]]
    assert [o.reset for o in outs].index(True) == 10


def test_a_held_state_is_brought_forward_over_the_hold(monkeypatch):
    """Resumed as it was, a state held through a transient lags the car by the hold; it is
    stepped over the hold with the inputs interpolated from before to after it."""
    import canest.estimators.runner as runner

    drive = simulate(VEHICLE, sine(math.radians(2.0), 1.0), 25.0, 2.0)
    reference = run("adaptive-smo", drive)

    def resumed_error_deg() -> float:
        estimator = create_estimator(CONFIG, "adaptive-smo")
        errors = []
        for k, s in enumerate(drive[:158]):
            snapshot = s.snapshot if not 140 <= k < 148 else s.snapshot._replace(valid=0)
            out = estimator.update(snapshot, 0.01)
            if k >= 148:  # held 8 ticks, resumed without a reset
                assert out.sideslip_valid and not out.reset
                errors.append(abs(math.degrees(out.sideslip_rad - reference[k].sideslip_rad)))
        return max(errors)

    caught_up = resumed_error_deg()
    monkeypatch.setattr(runner, "CATCH_UP_MAX_STEPS", 0)
    as_it_was = resumed_error_deg()
    assert caught_up < 0.05 and as_it_was > 5.0 * caught_up, (caught_up, as_it_was)


def test_wheel_torques_beyond_an_axles_own_load_are_not_believed():
    """Opposite torques on the two axles (corrupted behind a correct CRC) add up to m·a_x."""
    from canest.estimators.base import InputFlag as Flag
    from canest.estimators.preprocess import longitudinal_forces_n

    r = VEHICLE.wheel_radius_m
    base = _no_torque_snapshot(0.5)._replace(
        valid=int(Flag.REQUIRED | Flag.WHEEL_TORQUE),
        brake_torque_front_nm=0.0,
        brake_torque_rear_nm=0.0,
    )
    plausible = base._replace(
        drive_torque_front_nm=0.0, drive_torque_rear_nm=0.5 * VEHICLE.mass_kg * r
    )
    assert longitudinal_forces_n(plausible, VEHICLE) == pytest.approx((0.0, 0.5 * VEHICLE.mass_kg))
    opposite = base._replace(
        drive_torque_front_nm=-4096.0, drive_torque_rear_nm=4096.0 + 0.5 * VEHICLE.mass_kg * r
    )
    assert abs(-4096.0 / r) < 1.2 * VEHICLE.mass_kg * 9.81  # within the old whole-car limit
    front, rear = longitudinal_forces_n(opposite, VEHICLE)
    assert front == 0.0 and rear == pytest.approx(0.5 * VEHICLE.mass_kg)  # from a_x instead
