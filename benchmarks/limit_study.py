"""Issue #16's figures over several seeds, both knowledge levels, with configuration variants.

    PYTHONPATH=. python3 benchmarks/limit_study.py --knowledge user --seed 1 --seed 2 --seed 3 \\
        [--preset ford-escort] [--maneuver M ...] [--estimator E ...] [--variant NAME=TOML ...] \\
        [--cache DIR] [--jobs 2]

Every (maneuver, seed) is simulated once (cached in ``--cache``) and replayed
through the service path of ``canest evaluate`` (:func:`replay_simulation`)
for each estimator and each variant (a TOML snippet merged over the
knowledge level's configuration: ``--variant 'nolearn=[estimator.adaptive]\\nlearn_tire = false'``;
``NAME@ESTIMATOR=TOML`` runs the variant on another estimator). Printed per
maneuver and estimator/variant: the median RMSE over the seeds, the largest
max |error|, the median slope of β̂ against β above 0.4 g, the largest max
below 0.8 g, the median force errors (% of peak) and RMSE above 0.5 g.
Used for docs/accuracy.md ("The limit without a fitted tire").

``--learn-on MANEUVER`` adds, for every estimator/variant whose observer learns the
tire, a row ``…+MANEUVER``: the same replay started from the tire learned on that
maneuver (same seed), as the daemon starts after a restart with its learned state
(docs/accuracy.md, "A second drive from the learned tire").
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_MANEUVERS = ("lane-change-90", "lane-change-105", "slalom-50", "sine-with-dwell")


def _simulate(maneuver: str, preset: str, seed: int, cache: Path | None) -> Any:
    from canest.sim import simulate

    path = cache / f"{maneuver}_{preset}_{seed}.pkl" if cache else None
    if path is not None and path.exists():
        return pickle.loads(path.read_bytes())
    result = simulate(maneuver, vehicle=preset, seed=seed)
    if path is not None:
        path.write_bytes(pickle.dumps(result))
    return result


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for key, value in b.items():
        out[key] = (
            _merge(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else value
        )
    return out


def _toml(table: dict[str, Any], prefix: str = "") -> str:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict) or _inline(prefix, v)}
    text = (f"[{prefix}]\n" if prefix and scalars else "") + "".join(
        f"{k} = {_value(v)}\n" for k, v in scalars.items()
    )
    for key, value in table.items():
        if key not in scalars:
            text += _toml(value, f"{prefix}.{key}" if prefix else key)
    return text


def _inline(prefix: str, value: dict[str, Any]) -> bool:
    return prefix == "inputs" and all(not isinstance(v, dict) for v in value.values())


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def _config(preset: str, knowledge: str, variant: str, seed: int, cache: Path | None) -> Any:
    from canest.config import parse_config
    from canest.evaluation.calibration import calibrated_knowledge_toml
    from canest.evaluation.knowledge import user_knowledge_toml

    if knowledge == "user":
        base = tomllib.loads(user_knowledge_toml(preset))
    elif knowledge == "calibrated":
        # the user's configuration calibrated on the everyday drive of the same seed (as
        # ``canest evaluate --knowledge calibrated``); the drive is cached in ``cache``
        path = cache / f"calibrated_{preset}_{seed}.toml" if cache else None
        if path is not None and path.exists():
            text = path.read_text()
        else:
            text = calibrated_knowledge_toml(preset, seed, cache=cache)
            if path is not None:
                path.write_text(text)
        base = tomllib.loads(text)
    else:
        base = {"vehicle": {"preset": preset}}
    return parse_config(_toml(_merge(base, tomllib.loads(variant))))


def _learned(spec: Any, drive: Any, knowledge: str, toml: str, cache: Path | None) -> Any:
    """learn_tires(spec, drive), cached per (drive, seed, knowledge, variant) in ``cache``."""
    import hashlib

    from canest.evaluation.runner import learn_tires

    digest = hashlib.sha256(f"{knowledge}|{toml}|{spec.estimators}".encode()).hexdigest()[:12]
    name = f"learned_{spec.learn_on}_{spec.vehicle}_{spec.seed}_{digest}.pkl"
    path = cache / name if cache else None
    if path is not None and path.exists():
        return dataclasses.replace(spec, start_tires=pickle.loads(path.read_bytes()))
    learned = learn_tires(spec, drive)
    if path is not None:
        path.write_bytes(pickle.dumps(learned.start_tires))
    return learned


def _job(
    args: tuple[str, str, int, str, list[tuple[str, str]], list[str], Path | None, str],
) -> list:
    from canest.evaluation.metrics import score_maneuver
    from canest.evaluation.runner import EvaluationSpec, replay_simulation

    maneuver, preset, seed, knowledge, variants, estimators, cache, learn_on = args
    result = _simulate(maneuver, preset, seed, cache)
    drive = _simulate(learn_on, preset, seed, cache) if learn_on else None
    rows = []
    for name, toml in variants:
        names = estimators if not name else [name.split("@")[1] if "@" in name else "adaptive-smo"]
        config = _config(preset, knowledge, toml, seed, cache)
        spec = EvaluationSpec((maneuver,), tuple(names), preset, seed, config=config)
        specs = [("", spec)]
        if learn_on:
            learned = _learned(dataclasses.replace(spec, learn_on=learn_on), drive, knowledge,
                               toml, cache)  # fmt: skip
            learners = tuple(n for n, _ in learned.start_tires)
            if learners:
                specs.append((f"+{learn_on}", dataclasses.replace(learned, estimators=learners)))
        for suffix, sp in specs:
            run = replay_simulation(sp, result)
            scores = score_maneuver(run, sp.estimator_config(names[0]).vehicle_params)
            for est, es in scores.estimators.items():
                s = es.sideslip
                label = (name or est) + suffix
                rows.append((maneuver, seed, label, s.rmse_deg, s.max_deg,
                             s.scale_above_04g.slope, s.max_below_08g_deg, es.forces.front.pct,
                             es.forces.rear.pct, s.rmse_above_05g_deg))  # fmt: skip
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maneuver", action="append")
    parser.add_argument("--preset", default="bmw-320i")
    parser.add_argument("--seed", action="append", type=int)
    parser.add_argument("--knowledge", default="user", choices=("fitted", "user", "calibrated"))
    parser.add_argument("--variant", action="append", default=[], help="NAME=TOML ('\\n' allowed)")
    parser.add_argument("--estimator", action="append")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=None)
    parser.add_argument("--learn-on", default="", metavar="MANEUVER",
                        help="also start from the tire learned on this maneuver")  # fmt: skip
    parser.add_argument("--per-seed", action="store_true",
                        help="also print each seed's RMSE / max")  # fmt: skip
    args = parser.parse_args()
    variants = [("", "")] + [
        (name, toml.replace("\\n", "\n"))
        for name, _, toml in (v.partition("=") for v in args.variant)
    ]
    estimators = args.estimator or ["adaptive-smo", "smo"]
    maneuvers = args.maneuver or list(DEFAULT_MANEUVERS)
    seeds = args.seed or [1, 2, 3]
    if args.cache:
        args.cache.mkdir(parents=True, exist_ok=True)
    jobs = [
        (m, args.preset, s, args.knowledge, variants, estimators, args.cache, args.learn_on)
        for m in maneuvers
        for s in seeds
    ]
    started = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [row for part in pool.map(_job, jobs) for row in part]
    labels = list(dict.fromkeys(r[2] for r in rows))
    learned = f", tire learned on {args.learn_on}" if args.learn_on else ""
    print(f"# {args.preset}, knowledge {args.knowledge}, seeds {seeds}{learned} "
          f"({time.perf_counter() - started:.0f} s)")  # fmt: skip
    print(f"{'maneuver':<20}{'estimator/variant':<24}{'RMSE':>7}{'max':>7}{'slope':>7}"
          f"{'max<.8':>7}{'Ff%':>6}{'Fr%':>6}{'>.5g':>7}")  # fmt: skip
    for m in maneuvers:
        for label in labels:
            sel = [r for r in rows if r[0] == m and r[2] == label]
            if not sel:
                continue

            def med(i: int, sel: list = sel) -> float:
                return float(np.median([r[i] for r in sel]))

            def top(i: int, sel: list = sel) -> float:
                return float(np.max([r[i] for r in sel]))

            print(f"{m:<20}{label:<24}{med(3):7.3f}{top(4):7.3f}{med(5):7.3f}{top(6):7.3f}"
                  f"{med(7):6.1f}{med(8):6.1f}{med(9):7.3f}")  # fmt: skip
            if args.per_seed:
                print(" " * 20 + "  ".join(f"seed {r[1]}: {r[3]:.3f} / {r[4]:.3f}" for r in sel))
    return 0


if __name__ == "__main__":
    sys.exit(main())
