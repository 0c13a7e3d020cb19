"""What the initialisation's start instant costs in accuracy: β RMSE / max per maneuver and seed.

The runner initialises an observer only after ``INIT_STRETCH_S`` of valid, consistent
inputs (docs/reliability.md, "Fuzzing"), and dates the initialisation back to the
stretch's start. This replays each simulated maneuver through the evaluation's own
offline replay once per stretch length asked and prints β RMSE / max [deg] of the
default observer (``0`` is an observer initialised on the first valid tick)::

    PYTHONPATH=. python3 benchmarks/init_start_study.py --knowledge user
    PYTHONPATH=. python3 benchmarks/init_start_study.py --knowledge fitted --stretch 0 0.1

Deterministic (seeded simulator): the figures repeat to the last digit.
"""

from __future__ import annotations

import argparse
import dataclasses

import canest.estimators.runner as runner_module
from canest.cli.evaluate import _with_user_knowledge
from canest.config import Config
from canest.evaluation.metrics import score_maneuver
from canest.evaluation.runner import EvaluationSpec, replay_simulation
from canest.sim import simulate

MANEUVERS = (
    "lane-change-40",
    "lane-change-90",
    "lane-change-105",
    "slalom-50",
    "slalom-80",
    "sine-with-dwell",
    "step-steer",
    "brake-in-turn",
    "lane-change-low-mu",
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--knowledge", choices=("user", "fitted"), default="user")
    parser.add_argument("--estimator", default="adaptive-smo")
    parser.add_argument("--vehicle", default="bmw-320i")
    parser.add_argument("--maneuver", nargs="+", default=list(MANEUVERS))
    parser.add_argument("--seed", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--stretch", nargs="+", type=float, default=[0.0, 0.1],
                        help="INIT_STRETCH_S values [s] (default: 0 and 0.1)")  # fmt: skip
    args = parser.parse_args(argv)
    config = Config()
    if args.knowledge == "user":
        config = _with_user_knowledge(config, args.vehicle)
    spec = EvaluationSpec(
        maneuvers=(), estimators=(args.estimator,), vehicle=args.vehicle, config=config,
        knowledge=args.knowledge,
    )  # fmt: skip
    vehicle = spec.estimator_config(args.estimator).vehicle_params
    shipped = runner_module.INIT_STRETCH_S
    print(f"{args.estimator}, {args.vehicle}, knowledge {args.knowledge}: β RMSE / max [deg]")
    header = ["maneuver", "seed", *(f"stretch {s:g} s" for s in args.stretch)]
    print("  ".join(f"{h:>18}" for h in header))
    try:
        for maneuver in args.maneuver:
            for seed in args.seed:
                result = simulate(maneuver, vehicle=args.vehicle, seed=seed)
                cells = []
                for stretch_s in args.stretch:
                    runner_module.INIT_STRETCH_S = stretch_s
                    run = replay_simulation(dataclasses.replace(spec, seed=seed), result)
                    scores = score_maneuver(run, vehicle).estimators[args.estimator].sideslip
                    cells.append(f"{scores.rmse_deg:.3f} / {scores.max_deg:.3f}")
                row = [maneuver, str(seed), *cells]
                print("  ".join(f"{c:>18}" for c in row), flush=True)
    finally:
        runner_module.INIT_STRETCH_S = shipped
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
