"""Live loop timing: per-stage cost, lateness (jitter) and deadline misses, all logging on.

    PYTHONPATH=. python3 benchmarks/bench_service_loop.py --rate 100 --seconds 60
    PYTHONPATH=. python3 benchmarks/bench_service_loop.py --rate 100 --rate 500 --rate 1000 --seconds 60
    PYTHONPATH=. python3 benchmarks/bench_service_loop.py --rate 100 --seconds 600 --estimator adaptive-smo
    PYTHONPATH=. python3 benchmarks/bench_service_loop.py --player process    # inputs from another process

The service runs exactly as ``canest run`` does (LiveService, Ratekeeper,
ServiceLogger writing every frame and tick record to MCAP on its writer
thread, ``[realtime]`` defaults: switch interval 500 µs, timer slack 1 µs,
gc.freeze), fed with canest-layout input frames at 100 Hz (SAS, ESP, ABS
every 10 ms, PT_WheelTorque every 20 ms) by

* ``--player thread`` (default): a thread of this process on python-can's
  ``virtual`` bus. It shares the interpreter lock with the loop and the
  virtual bus deep-copies every frame, so this is pessimistic;
* ``--player process``: another process on python-can's ``udp_multicast``
  bus (needs ``msgpack``), closer to SocketCAN: the loop's process does only
  the service's work (python-can filters the frames in user space, there is
  no kernel filter);
* ``--player none``: no inputs (the loop, encoder and logger only).

Figures are per tick from the log's ``/canest/diagnostics`` (the first
second is skipped as warm-up): median, p99 and max in µs. ``compute`` is a
tick's whole work (snapshot → estimator → encode → send → hand-over to the
logger), ``decode`` the receiving and decoding between ticks. Quote medians
and same-run ratios on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service_helpers import Drive, InputFrames, iter_mcap

sys.path.insert(0, str(Path(__file__).resolve().parent))
from live_setup import start_live_service

from canest.can.bus import BusSpec
from canest.config import parse_config
from canest.service.daemon import freeze_heap

STAGES = (
    ("decode", "decode_us"),
    ("snapshot", "snapshot_us"),
    ("estimate", "estimate_us"),
    ("encode", "encode_us"),
    ("send", "send_us"),
    ("log hand-over", "log_us_prev"),
    ("compute (tick)", "compute_us_prev"),
    ("lateness", "lateness_us"),
)
UDP_GROUP = "239.74.163.2"


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else math.nan


def play(bus: can.BusABC, stop: threading.Event | None, seconds: float, drain: bool) -> int:
    """canest's inputs at 100 Hz on absolute deadlines (PT_WheelTorque every other cycle)."""
    frames = InputFrames()
    drive = Drive()
    sent = 0
    start = time.monotonic()
    k = 0
    while (stop is None or not stop.is_set()) and time.monotonic() - start < seconds:
        now = time.time()
        batch = frames.cycle(drive, now)
        if k % 2 == 0:
            batch.append(frames.torque(now))
        for msg in batch:
            bus.send(msg)
            sent += 1
        if drain:  # the virtual bus queues the service's outputs for us too: do not hoard them
            while bus.recv(0) is not None:
                pass
        k += 1
        time.sleep(max(0.0, start + k * 0.01 - time.monotonic()))
    return sent


def _player_process(seconds: float, result: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    bus = can.Bus(interface="udp_multicast", channel=UDP_GROUP, receive_own_messages=False)
    try:
        result.put(play(bus, None, seconds, drain=False))
    finally:
        bus.shutdown()


def run(rate_hz: float, seconds: float, estimator: str, player: str,
        realtime: str = "") -> dict[str, object]:  # fmt: skip
    text = f'[estimator]\nname = "{estimator}"\n[service]\nrate_hz = {rate_hz}\n'
    if realtime:
        text += f"[realtime]\n{realtime}\n"
    config = parse_config(text)
    if player == "process":
        spec = BusSpec("udp_multicast", UDP_GROUP)
    else:
        spec = BusSpec("virtual", f"bench-{uuid.uuid4().hex[:6]}")
    out = Path(tempfile.mkdtemp()) / "bench.mcap"
    service, _logger = start_live_service(config, spec, out)
    stop = threading.Event()
    thread = proc = None
    ctx = multiprocessing.get_context("spawn")  # a clean interpreter, no copy of this one
    results: multiprocessing.Queue = ctx.Queue()  # type: ignore[type-arg]
    sent = [0]
    if player == "thread":
        player_bus = can.Bus(interface="virtual", channel=spec.channel)

        def target() -> None:
            sent[0] = play(player_bus, stop, seconds + 5.0, drain=True)

        thread = threading.Thread(target=target, daemon=True)
        thread.start()
    elif player == "process":
        proc = ctx.Process(target=_player_process, args=(seconds + 1.0, results), daemon=True)
        proc.start()
        time.sleep(1.0)  # the player process imports canest first
    freeze_heap(config.realtime.gc_freeze)
    wall = time.perf_counter()
    try:
        stats = service.run(duration_s=seconds)
    finally:
        wall = time.perf_counter() - wall
        stop.set()
        service.close()
        if thread is not None:
            thread.join(5)
            player_bus.shutdown()
        if proc is not None:
            proc.join(10)
            sent[0] = results.get(timeout=5) if not results.empty() else -1
    diag = [r for t, r in iter_mcap(out) if t == "/canest/diagnostics"]
    warm = diag[int(rate_hz) :]  # skip the first second
    last = diag[-1]
    row: dict[str, object] = {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "estimator": estimator,
        "player": player,
        "realtime": realtime,
        "ticks": stats.ticks,
        "deadline_misses": stats.deadline_misses,
        "miss_pct": 100.0 * stats.deadline_misses / max(1, stats.ticks + stats.deadline_misses),
        "frames_received": last["rx"]["received"],
        "frames_played": sent[0],
        "log_dropped": last["log_dropped"],
        "log_mb": out.stat().st_size / 1e6,
        "wall_s": wall,
    }
    for name, key in STAGES:
        values = [float(d[key]) for d in warm]
        row[name] = (statistics_median(values), pct(values, 0.99), max(values, default=math.nan))
    period_us = 1e6 / rate_hz
    # the ticks that missed: skipped before them, or the previous tick overran its period
    row["misses_at"] = [
        (d["t_s"], d["missed"], d["lateness_us"], d["compute_us_prev"])
        for d in diag
        if d["missed"] or d["compute_us_prev"] > period_us
    ]
    return row


def statistics_median(values: list[float]) -> float:
    import statistics

    return statistics.median(values) if values else math.nan


def print_row(row: dict[str, object], show_misses: bool = False) -> None:
    print(
        f"\n{row['rate_hz']:g} Hz, {row['seconds']:g} s, {row['estimator']}, player {row['player']}"
        f"{', ' + str(row['realtime']) if row['realtime'] else ''}: "
        f"{row['ticks']} ticks, {row['deadline_misses']} deadline misses ({row['miss_pct']:.2f} %), "
        f"frames played {row['frames_played']} / received {row['frames_received']}, "
        f"log {row['log_mb']:.1f} MB, {row['log_dropped']} records dropped"
    )
    print(f"  {'stage':<16} {'median us':>10} {'p99 us':>10} {'max us':>10}")
    for name, _key in STAGES:
        median, p99, worst = row[name]  # type: ignore[misc]
        print(f"  {name:<16} {median:>10.1f} {p99:>10.1f} {worst:>10.1f}")
    if show_misses:
        for t_s, missed, lateness_us, compute_prev_us in row["misses_at"]:  # type: ignore[attr-defined]
            print(
                f"  miss at {t_s:.3f} (wall clock): {missed} ticks skipped, started "
                f"{lateness_us / 1000:.1f} ms late, previous tick's work {compute_prev_us / 1000:.1f} ms"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, action="append", help="tick rate(s), default 100")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--estimator", default="adaptive-smo")
    parser.add_argument("--player", choices=("thread", "process", "none"), default="thread")
    parser.add_argument(
        "--realtime",
        action="append",
        help="[realtime] settings to compare, e.g. 'spin_us = 0' (each value is one run; "
        "several: alternated --repeat times in one process, for same-run ratios)",
    )
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--misses", action="store_true",
                        help="list the wall-clock times of the deadline misses (to compare with "
                        "bench_sleep_baseline.py --stalls run at the same time)")  # fmt: skip
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    rows = []
    for rate in args.rate or [100.0]:
        for _ in range(args.repeat):
            for realtime in args.realtime or [""]:
                row = run(rate, args.seconds, args.estimator, args.player,
                          realtime.replace(";", "\n"))  # fmt: skip
                print_row(row, args.misses)
                rows.append(row)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
