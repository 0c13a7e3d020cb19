"""What a sleep costs the next tick: one estimator step, back to back against once per period.

    PYTHONPATH=. python3 benchmarks/bench_cold_caches.py
    PYTHONPATH=. python3 benchmarks/bench_cold_caches.py --estimator kinematic --ticks 3000

No bus, no logger, no other thread: the estimator's ``update`` on the
snapshots of a simulated drive (slalom-80, canest layout), timed with the
performance counter, in three ways:

* ``back to back``: one update after the other (warm caches, the offline
  replay's situation);
* ``after a sleep``: one update per 10 ms period, the thread sleeping to
  200 µs before the deadline and polling the clock from there (what the live
  loop does with ``spin_us = 200``);
* ``after a sleep + warm-up``: the same, with the previous step repeated
  (results discarded) when the polling starts: the live loop's
  ``[realtime] warm_up``.

The difference between the first two is what the CPU caches (and whatever
else the hypervisor does to a halted vCPU) cost a 100 Hz tick; the third
shows how much of it the warm-up gives back. Medians over ``--ticks``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from canest.config import parse_config
from canest.estimators import create_estimator
from canest.estimators.base import SensorSnapshot
from canest.service.offline import _lockstep
from canest.service.runtime import make_engine, plan_service
from canest.sim import simulate


def snapshots(estimator: str, seconds: float) -> list[SensorSnapshot]:
    """The tick snapshots of a simulated drive, as the service's input store builds them."""
    plan = plan_service(parse_config(f'[estimator]\nname = "{estimator}"\n'))
    engine = make_engine(plan)
    out = []
    frames = simulate("slalom-80", duration_s=seconds, seed=1).frames
    for kind, item in _lockstep(iter(frames), 1.0 / plan.rate_hz):
        if kind == "rx":
            engine.on_frame(item)  # type: ignore[arg-type]
        else:
            out.append(engine.store.snapshot(item.t_s).snapshot)  # type: ignore[attr-defined]
    return out[100:]  # past the initialisation


def time_updates(estimator: str, snaps: list[SensorSnapshot], mode: str, ticks: int,
                 period_ns: int = 10_000_000, spin_ns: int = 200_000) -> float:  # fmt: skip
    """Median µs of one ``update`` in ``mode`` (back-to-back, sleep, warm)."""
    est = create_estimator(parse_config(f'[estimator]\nname = "{estimator}"\n'))
    clock, perf = time.monotonic_ns, time.perf_counter_ns
    times = []
    start = clock() + period_ns
    for k in range(ticks):
        snap = snaps[k % len(snaps)]
        if mode != "back to back":
            deadline = start + k * period_ns
            remaining = deadline - clock()
            if remaining > spin_ns:
                time.sleep((remaining - spin_ns) / 1e9)
            if mode == "after a sleep + warm-up":
                est.warm_up()
            while clock() < deadline:
                pass
        t0 = perf()
        est.update(snap, period_ns / 1e9)
        times.append((perf() - t0) / 1000.0)
    return statistics.median(times[50:])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimator", default="adaptive-smo")
    parser.add_argument("--ticks", type=int, default=1500, help="updates per variant")
    parser.add_argument("--repeat", type=int, default=2, help="alternated rounds")
    parser.add_argument("--drive-s", type=float, default=60.0, help="simulated drive [s]")
    args = parser.parse_args()
    snaps = snapshots(args.estimator, args.drive_s)
    modes = ("back to back", "after a sleep", "after a sleep + warm-up")
    print(f"{args.estimator}: one update, median of {args.ticks} (after 50), µs; rounds alternated")
    results: dict[str, list[float]] = {m: [] for m in modes}
    for _ in range(args.repeat):
        for mode in modes:
            results[mode].append(time_updates(args.estimator, snaps, mode, args.ticks))
    for mode in modes:
        print(f"  {mode:<26} " + "  ".join(f"{v:7.1f}" for v in results[mode]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
