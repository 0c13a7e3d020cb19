"""The stateful wrapper every caller uses: pre-processing, gating, hold, reset on divergence."""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

from canest.estimators.base import (
    REQUIRED_INPUTS,
    Estimate,
    InputFlag,
    SensorSnapshot,
    invalid_estimate,
)
from canest.estimators.offsets import (
    STANDSTILL_SPEED_MPS,
    Offsets,
    learn_offsets,
    learn_yaw_offset_at_standstill,
)
from canest.estimators.preprocess import ObserverInputs, gate, observer_inputs
from canest.estimators.settings import EstimatorSection
from canest.estimators.tire_learning import LearnedTire
from canest.vehicle import VehicleParams

_new_tuple = tuple.__new__
assert SensorSnapshot._fields[:3] == ("t_s", "yaw_rate_radps", "ay_mps2")

#: after a (re)initialisation the estimate is flagged degraded this long [s]:
#: the observer is still converging from its initial guess
SETTLE_S = 0.3


_STANDSTILL_INPUTS = int(InputFlag.YAW_RATE | InputFlag.WHEELS)

#: after a required input went invalid while the observer ran (a rejected frame: CRC,
#: counter, range, an implausible change, too fast, a timeout), nothing is learned for this
#: long [s] - neither the sensor offsets nor the tire law. The inputs around a rejected frame
#: are suspect (a node that sends garbage sends more of it, some of it plausible enough to
#: pass every check), and the slow learners integrate whatever they are given: plausible
#: garbage at 5 % of the frames moved a learned tire enough for 0.5-10 deg of sideslip
#: (benchmarks/bench_fuzz.py). The observer itself goes on: it forgets a bad sample in
#: a fraction of a second.
LEARNING_PAUSE_S = 2.0

#: the observer (and the tire learner's starting point) is initialised only after every
#: required input has been valid, finite and consistent for this long [s]. The first sample
#: of a quantity has no previous one to be checked against (rate_limits.change_is_plausible),
#: so garbage arriving first passes every per-signal check; the next good sample then fails
#: the change check and restarts the stretch. Initialised from such a sample, the observer
#: published up to 7 deg of sideslip error while it converged (benchmarks/bench_fuzz.py).
#: The initialisation is then dated back to the stretch's start (_initialise): the observer
#: starts from the stretch's first tick and is stepped through it, as if it had run all
#: along; a sample that is garbage is one step among the stretch's (the observer forgets it)
#: and a stretch is only accepted once every sample in it passed the change checks against
#: the one before. Started at the stretch's end instead (as until 2026-12), the tire learner
#: missed the first 0.1 s of a transient (and its filters started mid-transient): under user
#: knowledge β RMSE in the 105 km/h lane change rose 0.040 -> 0.120 deg (seed 2); so does a
#: start from the median of the first three ticks move it (0.040 -> 0.070 deg), within the
#: noise: the learner's outcome is that sensitive to where it starts (docs/accuracy.md).
INIT_STRETCH_S = 0.1
#: during that stretch a_y must agree with yaw rate x speed within this [m/s²]: a_y = v·(r + dβ/dt),
#: and the simulator's hardest maneuver (a track lap at the limit) reaches 3.7
INIT_AY_CONSISTENCY_MPS2 = 6.0
#: most observer steps a resumed state is brought forward by (_catch_up), or an initialisation
#: is stepped through its stretch by (_initialise): 0.1 s at 100 Hz, a few hundred µs once
CATCH_UP_MAX_STEPS = 10
#: the stretch's ticks kept for the initialisation, at most (1 kHz: the last 0.1 s)
_STRETCH_MAX_TICKS = 128


def _standing_still(snapshot: SensorSnapshot) -> bool:
    """All four wheels at rest with valid yaw rate and wheel speeds (the yaw rate is then 0)."""
    return (
        (snapshot.valid & _STANDSTILL_INPUTS) == _STANDSTILL_INPUTS
        and math.isfinite(snapshot.yaw_rate_radps)
        and abs(snapshot.wheel_speed_fl_mps) < STANDSTILL_SPEED_MPS
        and abs(snapshot.wheel_speed_fr_mps) < STANDSTILL_SPEED_MPS
        and abs(snapshot.wheel_speed_rl_mps) < STANDSTILL_SPEED_MPS
        and abs(snapshot.wheel_speed_rr_mps) < STANDSTILL_SPEED_MPS
    )


def _replay_points(
    stretch: list[tuple[ObserverInputs, float]], max_steps: int
) -> list[tuple[ObserverInputs, float]]:
    """The stretch's ticks but its last, as (inputs, step [s]), thinned to at most
    ``max_steps`` evenly spaced ones (each step then spans the ticks it stands for)."""
    points = stretch[:-1]
    if len(points) <= max_steps:
        return points
    last = len(points) - 1
    thinned = [points[0]]
    previous = 0
    for j in range(1, max_steps):
        index = round(j * last / (max_steps - 1))
        step_s = sum(dt for _inputs, dt in points[previous + 1 : index + 1])
        thinned.append((points[index][0], step_s))
        previous = index
    return thinned


class ObserverRunner:
    """Runs one estimator's functional core tick by tick.

    Gating policy (the same for every estimator):

    * stale, invalid or non-finite inputs: the output is flagged invalid and
      the observer state is *held* (not integrated); when the inputs return
      within ``hold_max_s`` the observer resumes from it, brought forward
      over the hold (:meth:`_catch_up`), otherwise the state is dropped;
    * reversing or below ``min_speed_mps``: flagged invalid, state dropped;
    * a dropped state is re-initialised from the inputs on the first valid
      tick after the required inputs have been valid and consistent for
      :data:`INIT_STRETCH_S`, dated back to the stretch's start (flagged
      ``reset``; ``degraded`` until :data:`SETTLE_S` after that start while
      the observer converges);
    * a non-finite state, |β| above ``max_sideslip_deg`` or a tick gap
      longer than ``hold_max_s``: reset and flagged.

    Before all that, the learned yaw-rate and a_y offsets
    (:mod:`~canest.estimators.offsets`) are taken off the snapshot.
    """

    def __init__(
        self, module: ModuleType, vehicle: VehicleParams, section: EstimatorSection
    ) -> None:
        self.name: str = module.NAME
        self._core = module
        self.vehicle = vehicle
        self.section = section
        self.params: Any = module.make_params(vehicle, section)
        self.state: Any = None
        self._held_s = 0.0
        self._settle_left_s = 0.0
        self._max_beta = math.radians(section.max_sideslip_deg)
        #: learned sensor offsets; kept across observer resets (they belong to the sensors)
        self.offsets = Offsets()
        self._roll_factor = 1.0 + math.radians(vehicle.roll_gradient_deg_per_g)
        #: the arguments of the last update, for warm_up()
        self._last_update: tuple[SensorSnapshot, float] | None = None
        #: the stretch's ticks (INIT_STRETCH_S) as (inputs, the tick's dt [s]), oldest first:
        #: the initialisation starts from the first and steps through them, each with its
        #: own dt, as an observer initialised at the first tick would have
        self._recent_inputs: list[tuple[ObserverInputs, float]] = []
        #: the time those ticks span [s] (the dts after the first tick's)
        self._stretch_span_s = 0.0
        #: the observer inputs of the last step (the catch-up interpolates from them)
        self._last_inputs: ObserverInputs | None = None
        #: how long the required inputs have been valid and consistent [s] (INIT_STRETCH_S),
        #: summed over the ticks (not a difference of times: the same at any start time)
        self._steady_s: float | None = None
        #: nothing is learned before this time [s] (LEARNING_PAUSE_S)
        self._learning_paused_until_s = -math.inf
        #: what the estimator learned about the tires before its state was last dropped (it
        #: belongs to the car, like the offsets): the next initialisation starts from it
        self._learned_tire: LearnedTire | None = None
        self._learns_tire: bool = bool(getattr(module, "LEARNS_TIRE", False))

    @property
    def learned_tire(self) -> LearnedTire | None:
        """What the estimator has learned about the tires so far (None if it does not learn).

        Persist it between drives and hand it back with :meth:`restore_learned_tire`.
        """
        if self.state is not None and self._learns_tire:
            learned: LearnedTire | None = self.state.learned_tire()
            return learned
        return self._learned_tire

    def restore_learned_tire(self, learned: LearnedTire | None) -> None:
        """Start the next drive from ``learned`` (what a previous drive persisted), as far as
        that drive pinned it down (the estimator's ``carried_over_tire``; the observer's own
        resets within a drive keep what it learned as it is)."""
        carry = getattr(self._core, "carried_over_tire", None)
        if learned is not None and carry is not None:
            learned = carry(learned, self.params)
        self._learned_tire = learned

    def _drop_state(self) -> None:
        """Forget the observer state, keeping what it learned about the tires."""
        if self.state is not None and self._learns_tire:
            learned = self.state.learned_tire()
            if learned is not None and all(math.isfinite(x) for x in learned):
                self._learned_tire = learned
        self.state = None

    def reset(self) -> None:
        self._drop_state()
        self._held_s = 0.0

    def warm_up(self) -> None:
        """Repeat the last ``update`` from the current state, then put everything back.

        Nothing changes (the functional core is pure and every attribute
        ``update`` rebinds is restored); the update's code and data are in
        the CPU caches when the next tick needs them (see
        :meth:`canest.service.tick.TickEngine.warm_up`).
        """
        last = self._last_update
        if last is None:
            return
        saved = (self.state, self.offsets, self._held_s, self._settle_left_s, self._learned_tire,
                 self._learning_paused_until_s, self._steady_s, self._last_inputs,
                 self._recent_inputs[:], self._stretch_span_s)  # fmt: skip
        try:
            self.update(*last)
        finally:
            (self.state, self.offsets, self._held_s, self._settle_left_s, self._learned_tire,
             self._learning_paused_until_s, self._steady_s, self._last_inputs,
             self._recent_inputs, self._stretch_span_s) = saved  # fmt: skip
            self._last_update = last

    def _track_steady_inputs(self, inputs: ObserverInputs, held: bool, dt_s: float) -> None:
        """Start, extend or end the stretch of valid, consistent inputs an initialisation needs."""
        mismatch = abs(inputs.ay_mps2 - inputs.yaw_rate_radps * inputs.speed_mps)
        if held or not mismatch <= INIT_AY_CONSISTENCY_MPS2:  # held: a required input invalid
            self._steady_s = None
            self._recent_inputs = []
            self._stretch_span_s = 0.0
            return
        if self._steady_s is None:
            self._steady_s = 0.0
        elif dt_s > 0.0:
            self._steady_s += dt_s
        recent = self._recent_inputs
        step_s = dt_s if dt_s > 0.0 else 0.0
        span = self._stretch_span_s + step_s if recent else 0.0
        recent.append((inputs, step_s))
        # keep the last INIT_STRETCH_S of it: drop the oldest tick while the rest still spans it
        while len(recent) > 2 and (
            len(recent) > _STRETCH_MAX_TICKS or span - recent[1][1] >= INIT_STRETCH_S - 1e-9
        ):
            span -= recent[1][1]
            del recent[0]
        self._stretch_span_s = span

    def _settling(self, snapshot: SensorSnapshot, inputs: ObserverInputs) -> Estimate:
        """No initialisation yet (INIT_STRETCH_S): invalid, flagged degraded, any old state gone."""
        self._drop_state()
        return invalid_estimate(
            snapshot.t_s,
            "inputs settling before initialisation",
            speed_mps=inputs.speed_mps,
            yaw_rate_radps=snapshot.yaw_rate_radps,
        )._replace(degraded=True)

    def _catch_up(self, held_s: float, inputs: ObserverInputs, dt_s: float) -> Any:
        """The held state stepped over the held interval with the returning inputs.

        A state held through invalid ticks is as old as the hold; resumed as it is, it lags
        the car by that long, and during a fast transient with garbage rejected tick after
        tick the lags add up (0.5 deg in a 90 km/h lane change, benchmarks/bench_fuzz.py).
        Stepping it over the hold with the inputs interpolated linearly from the last step's
        to the returning ones brings it up to date (within hundredths of a degree where the
        held state was 0.1-0.4 deg behind, tests/test_estimators.py); at most
        CATCH_UP_MAX_STEPS steps (the tick's cost), the observer converges over the rest.
        """
        state = self.state
        before = self._last_inputs
        if held_s > 0.0 and dt_s > 0.0 and before is not None:
            step, params = self._core.step, self.params
            n = min(round(held_s / dt_s), CATCH_UP_MAX_STEPS)
            for j in range(1, n + 1):
                w = j / (n + 1)
                between = _new_tuple(
                    ObserverInputs, [a + w * (b - a) for a, b in zip(before, inputs, strict=True)]
                )
                state, _estimate = step(state, between, params, dt_s)
        return state

    def _initialise(self, inputs: ObserverInputs, learning: bool) -> None:
        """A fresh observer state, dated back to the stretch's start: from its first tick's
        inputs, stepped through its ticks (the current, last one excepted: the caller steps
        it). Nothing is learned on the way when ``learning`` is paused."""
        stretch = self._recent_inputs
        # a tick gap longer than hold_max_s (the service stalled, the bus was down) is a new
        # start: nothing from before it is stepped through
        hold_max_s = self.section.hold_max_s
        for i in range(len(stretch) - 1, 0, -1):
            if stretch[i][1] > hold_max_s:
                stretch = stretch[i:]
                break
        core, params = self._core, self.params
        start = stretch[0][0] if stretch else inputs
        if self._learns_tire:
            self._drop_state()
            initial = core.initial_state(start, params, self._learned_tire)
        else:
            initial = core.initial_state(start, params)
        state = initial
        replayed_s = 0.0
        for between, step_s in _replay_points(stretch, CATCH_UP_MAX_STEPS):
            state, _estimate = core.step(state, between, params, step_s)
            replayed_s += step_s
        if self._learns_tire and not learning:
            state = state._replace(learner=initial.learner)
        self.state = state
        # the observer has been converging since the stretch's start
        self._settle_left_s = max(0.0, SETTLE_S - replayed_s)

    def _inputs_steady(self) -> bool:
        """Whether the inputs have been valid and consistent for INIT_STRETCH_S."""
        steady = self._steady_s
        return steady is not None and steady >= INIT_STRETCH_S - 1e-9

    def update(self, snapshot: SensorSnapshot, dt_s: float) -> Estimate:
        self._last_update = (snapshot, dt_s)
        section = self.section
        offsets = self.offsets
        raw_yaw_rate = snapshot.yaw_rate_radps
        if offsets.learned_s > 0.0:
            # snapshot._replace(yaw_rate_radps=..., ay_mps2=...) without its generic
            # keyword machinery (a few µs a tick): the fields are t_s, yaw rate, a_y, ...
            snapshot = _new_tuple(
                SensorSnapshot,
                (
                    snapshot[0],
                    raw_yaw_rate - offsets.yaw_rate_radps,
                    snapshot[2] - offsets.ay_mps2,
                    *snapshot[3:],
                ),
            )
        inputs = observer_inputs(snapshot, self.vehicle)
        verdict = gate(snapshot, inputs.speed_mps, section.min_speed_mps)
        self._track_steady_inputs(inputs, verdict.hold, dt_s)
        if self.state is not None and REQUIRED_INPUTS & ~snapshot.valid:
            self._learning_paused_until_s = snapshot.t_s + LEARNING_PAUSE_S
        learning = snapshot.t_s >= self._learning_paused_until_s
        if learning and section.learn_offsets and dt_s > 0.0 and _standing_still(snapshot):
            self.offsets = learn_yaw_offset_at_standstill(
                offsets, raw_yaw_rate, section.offset_time_constant_s, dt_s
            )
        if verdict.reason:
            if verdict.hold and self.state is not None:
                self._held_s += dt_s
                if self._held_s > section.hold_max_s:
                    self._drop_state()
            else:
                self._drop_state()
            return invalid_estimate(
                snapshot.t_s,
                verdict.reason,
                speed_mps=inputs.speed_mps,
                yaw_rate_radps=snapshot.yaw_rate_radps,
            )
        if (
            learning
            and section.learn_offsets
            and section.learn_offsets_while_driving
            and dt_s > 0.0
        ):
            self.offsets = learn_offsets(
                offsets,
                raw_yaw_rate,
                inputs.ay_mps2,
                inputs.ax_mps2,
                snapshot.wheel_speed_rl_mps,
                snapshot.wheel_speed_rr_mps,
                inputs.speed_mps,
                self.vehicle.track_rear_m,
                self._roll_factor,
                section.offset_time_constant_s,
                dt_s,
            )
        core = self._core
        gap_s = dt_s + self._held_s
        self._held_s = 0.0
        if not dt_s >= 0.0:
            dt_s = 0.0
        fresh = self.state is None or gap_s > section.hold_max_s
        if fresh and not self._inputs_steady():
            return self._settling(snapshot, inputs)
        if fresh:
            self._initialise(inputs, learning)
        state = self.state if fresh else self._catch_up(gap_s - dt_s, inputs, dt_s)
        state, estimate = core.step(state, inputs, self.params, dt_s)
        if not learning and self._learns_tire:
            state = state._replace(learner=self.state.learner)  # the tire law as it was
        beta = estimate.sideslip_rad
        if (
            not (math.isfinite(beta) and math.isfinite(estimate.speed_mps))
            or abs(beta) > self._max_beta
        ):
            self._drop_state()
            return invalid_estimate(
                snapshot.t_s,
                "estimator diverged; reset",
                speed_mps=inputs.speed_mps,
                yaw_rate_radps=snapshot.yaw_rate_radps,
                reset=True,
            )
        self.state = state
        self._last_inputs = inputs
        if fresh:
            return estimate._replace(reset=True, degraded=True, reason="initialised")
        if self._settle_left_s > 0.0:
            self._settle_left_s -= dt_s
            return estimate._replace(degraded=True, reason="converging after initialisation")
        return estimate
