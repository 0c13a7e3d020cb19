"""The tick engine: status transitions on input loss and recovery, faults never crash it."""

from __future__ import annotations

import math

from service_helpers import TEST_CONFIG, Drive, InputFrames, drive_log

from canest.config import parse_config
from canest.estimators.base import Estimate, SensorSnapshot
from canest.service.offline import OfflineRunner
from canest.service.runtime import make_engine, plan_service
from canest.service.status import Fault, Mode
from canest.service.tick import TickEngine, TickOutput


def engine(text: str = TEST_CONFIG) -> TickEngine:
    return make_engine(plan_service(parse_config(text)))


def run_ticks(eng: TickEngine, frames: InputFrames, start: int, count: int, send: bool = True):  # type: ignore[no-untyped-def]
    outs = []
    for k in range(start, start + count):
        t = 100.0 + k * 0.01
        if send:
            for msg in frames.cycle(Drive(), t - 0.005):
                eng.on_frame(msg)
        outs.append(eng.step(k, t))
    return outs


def test_init_ok_invalid_ok_on_input_loss_and_recovery() -> None:
    eng, frames = engine(), InputFrames()
    first = eng.step(0, 100.0)
    assert first.mode is Mode.INIT and not first.estimate.sideslip_valid
    outs = run_ticks(eng, frames, 1, 50)
    assert outs[-1].mode is Mode.OK and outs[-1].estimate.sideslip_valid
    lost = run_ticks(eng, frames, 51, 10, send=False)
    # 3 periods + 5 ms after the last frame the inputs are stale: INVALID with the reasons
    assert [o.mode for o in lost[:2]] == [Mode.OK, Mode.OK]
    assert lost[-1].mode is Mode.INVALID
    assert lost[-1].faults & Fault.TIMEOUT and lost[-1].faults & Fault.YAW_RATE
    assert all(math.isnan(o.estimate.sideslip_rad) for o in lost[4:])
    back = run_ticks(eng, frames, 61, 5)
    assert back[-1].mode is Mode.OK
    kinds = [e[2] for o in lost + back for e in o.events if e[1] == "mode"]
    assert any("OK -> INVALID" in k for k in kinds) and any("-> OK" in k for k in kinds)


def test_status_frames_latch_faults_over_the_period() -> None:
    eng, frames = engine(), InputFrames()
    run_ticks(eng, frames, 0, 20)
    out = eng.step(20, 100.2, external_faults=int(Fault.LOGGING))  # status tick (20 % 10)
    assert out.status is not None and out.status.faults & Fault.LOGGING
    eng.step(21, 100.21, external_faults=int(Fault.BUS))
    out = eng.step(30, 100.30)
    assert out.status is not None and out.status.faults & Fault.BUS  # latched from tick 21


class Exploding:
    name = "exploding"

    def __init__(self) -> None:
        self.resets = 0

    def update(self, snapshot: SensorSnapshot, dt_s: float) -> Estimate:
        raise ZeroDivisionError("boom")

    def reset(self) -> None:
        self.resets += 1


def test_an_estimator_exception_is_a_fault_not_a_crash() -> None:
    eng, frames = engine(), InputFrames()
    eng.estimator = Exploding()
    outs = run_ticks(eng, frames, 0, 3)
    assert all(o.faults & Fault.ESTIMATOR for o in outs)
    assert all(not o.estimate.sideslip_valid for o in outs)
    assert eng.estimator.resets == 3
    assert any(e[1] == "estimator" for e in outs[0].events)
    assert outs[0].frames  # the outputs still go out, flagged invalid


def test_dt_covers_skipped_ticks() -> None:
    eng, frames = engine(), InputFrames()
    run_ticks(eng, frames, 0, 3)
    assert eng.step(5, 100.05).dt_s == 0.01 * 3


def test_warming_up_before_every_tick_changes_nothing() -> None:
    """TickEngine.warm_up repeats pure computations only: estimates, frames, counters identical.

    (The status frame's load and jitter fields are wall-clock measurements: of
    it, the CRC-protected counter nibble and the mode are compared.)
    """
    plan = plan_service(parse_config(TEST_CONFIG))
    frames = drive_log(3.0)
    results = []
    for warm in (False, True):
        engine = make_engine(plan)
        outputs: list[object] = []

        def on_tick(out: TickOutput, engine: TickEngine = engine, warm: bool = warm,
                    outputs: list[object] = outputs) -> None:  # fmt: skip
            data = [
                (f.arbitration_id, f.data[1] & 0x0F, f.data[2])
                if f.arbitration_id == 0x3A3
                else (f.arbitration_id, bytes(f.data))
                for f in out.frames
            ]
            outputs.append((tuple(out.estimate), data, out.faults, out.mode, out.inputs))
            if warm:
                engine.warm_up()  # between this tick and the next, as the live loop does

        OfflineRunner(plan, engine, None).run_frames(frames, on_tick=on_tick)
        results.append([repr(item) for item in outputs])
    # (compared tick by tick: a failure names the ticks instead of diffing 300 reprs)
    differing = [k for k, (a, b) in enumerate(zip(*results, strict=True)) if a != b]
    assert not differing, f"ticks {differing[:5]} differ"
    assert sum("True, False" in item for item in results[0]) > 250  # valid estimates


def test_a_warm_up_that_fails_is_left_to_the_tick() -> None:
    plan = plan_service(parse_config(TEST_CONFIG))
    engine = make_engine(plan)

    def broken() -> None:
        raise ZeroDivisionError("estimator bug")

    engine.estimator.warm_up = broken  # type: ignore[method-assign]
    engine.warm_up()  # does not raise: the tick reports estimator errors
