"""Per-step cost of the estimators, pure Python against the mypyc-compiled copy.

    python3 tools/build_compiled.py                 # once: build/compiled/
    python3 benchmarks/bench_compiled.py [--steps N] [--rounds R] [--compiled DIR]

Each round starts one process on the pure package (this checkout) and one on
the compiled copy, alternately, so machine load hits both alike; each process
times every estimator's functional core ``step()`` and the full ``update()``
the service calls, in CPU time (``time.process_time``) per step over N steps
of a lane-change-like input, after one warm-up pass. The table gives the
median over the R rounds and the pure/compiled ratio of those medians.

Every process also hashes the ``repr`` of every estimate (``repr`` of a float
is exact) of every estimator on three maneuvers; the two builds must agree
bit for bit, else the script says so and exits 1. ``tools/tick_digest.py
--compare`` under ``PYTHONPATH=build/compiled`` checks the whole offline tick
path the same way.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _worker(steps: int) -> dict[str, object]:
    sys.path.insert(0, str(REPO / "tests"))
    from bicycle_plant import ramp_and_hold, simulate, sine

    import canest.estimators.adaptive_smo
    from canest.config import Config
    from canest.estimators import REGISTRY, estimator_module
    from canest.estimators.preprocess import observer_inputs
    from canest.estimators.runner import ObserverRunner

    config = Config()
    vehicle, section = config.vehicle_params, config.estimator
    dt_s = 0.01
    drive = simulate(vehicle, sine(math.radians(2.0), 0.5), 25.0, steps * dt_s)
    snapshots = [s.snapshot for s in drive][:steps]
    inputs = [observer_inputs(s, vehicle) for s in snapshots]
    maneuvers = [
        snapshots,
        [s.snapshot for s in simulate(vehicle, sine(math.radians(4.0), 0.8), 20.0, 6.0)],
        [s.snapshot for s in simulate(vehicle, ramp_and_hold(math.radians(3.0), 1.0), 30.0, 6.0)],
    ]
    step_us: dict[str, float] = {}
    update_us: dict[str, float] = {}
    digest = hashlib.sha256()
    for name in REGISTRY:
        module = estimator_module(name)
        params = module.make_params(vehicle, section)
        step = module.step
        for timed in (False, True):
            state = module.initial_state(inputs[0], params)
            t0 = time.process_time()
            for x in inputs:
                state, _ = step(state, x, params, dt_s)
            if timed:
                step_us[name] = (time.process_time() - t0) / len(inputs) * 1e6
        for timed in (False, True):
            update = ObserverRunner(module, vehicle, section).update
            t0 = time.process_time()
            for s in snapshots:
                update(s, dt_s)
            if timed:
                update_us[name] = (time.process_time() - t0) / len(snapshots) * 1e6
        for maneuver in maneuvers:
            runner = ObserverRunner(module, vehicle, section)
            for s in maneuver:
                digest.update(repr(runner.update(s, dt_s)).encode())
    return {
        "core_file": canest.estimators.adaptive_smo.__file__,
        "step_us": step_us,
        "update_us": update_us,
        "estimates_sha256": digest.hexdigest(),
    }


def _run(pythonpath: Path, steps: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    out = subprocess.run(
        [sys.executable, "-P", __file__, "--worker", "--steps", str(steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out.splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--compiled", type=Path, default=REPO / "build" / "compiled")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.steps)))
        return 0
    if not (args.compiled / "COMPILED.json").exists():
        print(f"error: no compiled copy in {args.compiled}: python3 tools/build_compiled.py")
        return 2
    runs: dict[str, list[dict]] = {"pure": [], "compiled": []}
    for _ in range(args.rounds):
        runs["pure"].append(_run(REPO, args.steps))
        runs["compiled"].append(_run(args.compiled, args.steps))
    pure_file, compiled_file = runs["pure"][0]["core_file"], runs["compiled"][0]["core_file"]
    if not pure_file.endswith(".py") or compiled_file.endswith(".py"):
        print(f"error: not a pure/compiled pair: {pure_file} / {compiled_file}")
        return 2
    print(f"Python {sys.version.split()[0]}, {args.steps} steps, CPU time, median of {args.rounds}")
    print(f"{'estimator':<14} {'part':<9} {'pure [us]':>10} {'mypyc [us]':>11} {'ratio':>6}")
    for name in runs["pure"][0]["step_us"]:
        for part in ("step_us", "update_us"):
            pure = statistics.median(r[part][name] for r in runs["pure"])
            comp = statistics.median(r[part][name] for r in runs["compiled"])
            label = part.removesuffix("_us") + "()"
            print(f"{name:<14} {label:<9} {pure:>10.1f} {comp:>11.1f} {pure / comp:>5.2f}x")
    hashes = {r["estimates_sha256"] for r in runs["pure"] + runs["compiled"]}
    if len(hashes) != 1:
        print("estimates DIFFER between pure Python and the compiled copy")
        return 1
    print("estimates bit-identical (every estimator, 3 maneuvers, pure and compiled)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
