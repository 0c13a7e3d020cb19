"""The tick engine's own cost, warm: per-frame decoding and per-tick snapshot, estimate, encode.

    PYTHONPATH=. python3 benchmarks/bench_tick_stages.py
    PYTHONPATH=. python3 benchmarks/bench_tick_stages.py --estimator kinematic --repeat 7

No bus, no logger, no clock: the frames of a simulated 60 s drive
(slalom-80, canest layout) fed to :class:`canest.service.tick.TickEngine`
back to back, ticks placed as the offline replay places them. Per round:
the mean over all frames / ticks of each stage's own timer (the engine's
``snapshot_ns``, ``estimate_ns``, ``encode_ns``); the median over
``--repeat`` rounds is printed. This is the code's floor; the live loop's
figures (``bench_service_loop.py``) add the bus, the logger and what a
sleep does to the caches (``bench_cold_caches.py``). Run it from two
checkouts (``PYTHONPATH=...``) alternately to compare code changes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from canest.config import parse_config
from canest.service.offline import _lockstep
from canest.service.runtime import make_engine, plan_service
from canest.sim import simulate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimator", default="adaptive-smo")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--drive-s", type=float, default=60.0, help="simulated drive [s]")
    args = parser.parse_args()
    plan = plan_service(parse_config(f'[estimator]\nname = "{args.estimator}"\n'))
    frames = simulate("slalom-80", duration_s=args.drive_s, seed=1).frames
    items = list(_lockstep(iter(frames), 1.0 / plan.rate_hz))
    n_frames = sum(1 for kind, _ in items if kind == "rx")
    n_ticks = len(items) - n_frames
    rounds: dict[str, list[float]] = {
        k: [] for k in ("decode per frame", "snapshot", "estimate", "encode", "whole step")
    }
    perf = time.perf_counter_ns
    for _ in range(args.repeat):
        engine = make_engine(plan)
        on_frame, step = engine.on_frame, engine.step
        frame_ns = step_ns = snapshot_ns = estimate_ns = encode_ns = 0
        for kind, item in items:
            if kind == "rx":
                t0 = perf()
                on_frame(item)  # type: ignore[arg-type]
                frame_ns += perf() - t0
            else:
                t0 = perf()
                out = step(item.tick, item.t_s)  # type: ignore[attr-defined]
                step_ns += perf() - t0
                snapshot_ns += out.snapshot_ns
                estimate_ns += out.estimate_ns
                encode_ns += out.encode_ns
        rounds["decode per frame"].append(frame_ns / n_frames / 1000)
        rounds["snapshot"].append(snapshot_ns / n_ticks / 1000)
        rounds["estimate"].append(estimate_ns / n_ticks / 1000)
        rounds["encode"].append(encode_ns / n_ticks / 1000)
        rounds["whole step"].append(step_ns / n_ticks / 1000)
    print(f"{args.estimator}: {n_frames} frames, {n_ticks} ticks; mean µs, median of "
          f"{args.repeat} rounds")  # fmt: skip
    for name, values in rounds.items():
        print(f"  {name:<18} {statistics.median(values):7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
