"""The machine's own timing floor: how late a bare Python loop wakes up for absolute deadlines.

    PYTHONPATH=. python3 benchmarks/bench_sleep_baseline.py --rate 100 --seconds 20

No canest code runs in the loop: it sleeps to ``start + k·period`` on the
monotonic clock and records how late it woke, (1) with the kernel's default
timer slack, (2) with the slack lowered to 1 µs (what canest sets), (3) with
the last 200 µs polled instead of slept (canest's ``spin_us``). Whatever the
service's lateness is beyond these, is the service's.

    PYTHONPATH=. python3 benchmarks/bench_sleep_baseline.py --seconds 600 --variant poll --scheduler fifo

``--variant`` runs one of them only, ``--scheduler fifo`` runs the loop with
``SCHED_FIFO`` (as the shipped unit runs canest; needs root or
CAP_SYS_NICE). The hypervisor's steal time over the run (``/proc/stat``) is
printed with each: the time the VM's vCPUs were runnable but not running.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from canest.service.daemon import _prctl

PR_SET_TIMERSLACK = 29


def measure(
    rate_hz: float, seconds: float, spin_ns: int, stalls: list[tuple[float, float]] | None = None
) -> list[float]:
    """Lateness of each tick [µs]; ticks late by a period or more go into ``stalls``
    as (wall-clock time [s], lateness [ms])."""
    period = round(1e9 / rate_hz)
    clock = time.monotonic_ns
    start = clock() + period
    late = []
    n = int(seconds * rate_hz)
    for k in range(n):
        deadline = start + k * period
        remaining = deadline - clock()
        if remaining > spin_ns:
            time.sleep((remaining - spin_ns) / 1e9)
        while clock() < deadline:
            pass
        lateness_ns = clock() - deadline
        late.append(lateness_ns / 1000.0)
        if stalls is not None and lateness_ns >= period:
            stalls.append((time.time(), lateness_ns / 1e6))
    return late


VARIANTS = {
    "sleep": ("sleep, default timer slack", 50_000, 0),
    "slack": ("sleep, timer slack 1 us", 1_000, 0),
    "poll": ("sleep + poll last 200 us", 1_000, 200_000),
}


def steal_s() -> float:
    """The vCPUs' steal time so far [s] (0 where /proc/stat has no such column)."""
    with open("/proc/stat") as stat:
        fields = stat.readline().split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--variant", choices=sorted(VARIANTS), action="append",
                        help="run only these variants (default: all three)")  # fmt: skip
    parser.add_argument("--scheduler", choices=("other", "fifo"), default="other")
    parser.add_argument("--stalls", action="store_true",
                        help="list the wall-clock times of the ticks late by a period or more "
                        "(to compare with a service run at the same time)")  # fmt: skip
    args = parser.parse_args()
    if args.scheduler == "fifo":
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    print(f"{args.rate:g} Hz, {args.seconds:g} s each, scheduler {args.scheduler}; lateness in us")
    print(f"{'variant':<28} {'median':>8} {'p99':>8} {'max':>8} {'>= 1 period':>11} {'steal s':>8}")
    period_us = 1e6 / args.rate
    for key in args.variant or list(VARIANTS):
        name, slack_ns, spin_ns = VARIANTS[key]
        _prctl(PR_SET_TIMERSLACK, slack_ns)
        steal0 = steal_s()
        stalls: list[tuple[float, float]] = []
        late = sorted(measure(args.rate, args.seconds, spin_ns, stalls))
        stolen = steal_s() - steal0
        p99 = late[int(0.99 * (len(late) - 1))]
        misses = sum(1 for x in late if x >= period_us)
        print(
            f"{name:<28} {statistics.median(late):>8.1f} {p99:>8.1f} {late[-1]:>8.1f} {misses:>11}"
            f" {stolen:>8.2f}"
        )
        if args.stalls:
            for t, ms in stalls:
                print(f"  late tick at {t:.3f} (wall clock): {ms:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
