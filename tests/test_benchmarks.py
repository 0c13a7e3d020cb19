"""The benchmark scripts still run (tiny settings); their figures are for docs/performance.md."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def bench(*args: str, timeout: float = 120.0) -> str:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def drive_log_file(path: Path, seconds: float) -> Path:
    """``seconds`` of the service tests' drive written as a candump log at ``path``."""
    from service_helpers import drive_log

    from canest.logs.frames import write_frames

    write_frames(path, drive_log(seconds))
    return path


@pytest.mark.slow
def test_offline_replay_benchmark(tmp_path: Path) -> None:
    # 20 s of drive: the log process's start-up (~0.5 s of imports, seconds on a loaded
    # machine) must not decide the ratio
    log = drive_log_file(tmp_path / "drive.log", 20.0)
    rows_path = tmp_path / "rows.json"
    out = bench("benchmarks/bench_offline.py", "--input", str(log), "--repeat", "1",
                "--estimator", "kinematic", "--json", str(rows_path))  # fmt: skip
    assert "x real time" in out
    rows = json.loads(rows_path.read_text())
    assert [r["log"] for r in rows] == ["none", "inline", "process"]
    assert len({r["ticks"] for r in rows}) == 1 and rows[0]["ticks"] > 1990
    # generous: the point is that it runs and reports (figures: docs/performance.md)
    assert all(r["speed_best"] > 5 for r in rows)


@pytest.mark.slow
def test_cpu_benchmark_runs_canest_and_the_naive_replay_on_the_same_log(tmp_path: Path) -> None:
    log = drive_log_file(tmp_path / "drive.log", 3.0)
    rows_path = tmp_path / "rows.json"
    out = bench("benchmarks/bench_offline_cpu.py", "--input", str(log), "--repeat", "1",
                "--json", str(rows_path), timeout=300)  # fmt: skip
    assert "naive / canest CPU, full log" in out
    rows = {r["variant"]: r for r in json.loads(rows_path.read_text())}
    assert set(rows) == {"canest log", "canest", "naive log", "naive"}
    assert all(r["cpu_s"] > 0 for r in rows.values())


@pytest.mark.slow
def test_split_benchmark_reports_the_replay_and_the_log_process(tmp_path: Path) -> None:
    log = drive_log_file(tmp_path / "drive.log", 3.0)
    rows_path = tmp_path / "rows.json"
    out = bench("benchmarks/bench_offline_split.py", "--input", str(log), "--repeat", "1",
                "--out-dir", str(tmp_path), "--json", str(rows_path), timeout=300)  # fmt: skip
    assert "log process" in out
    (row,) = json.loads(rows_path.read_text())
    assert row["runs"][0]["ticks"] > 290 and row["runs"][0]["frames"] > 600
    assert row["replay_s"] > 0 and row["log_process_s"] > 0  # the child reported its CPU


def test_the_naive_replay_writes_a_log_that_the_mcap_library_reads(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    log, out = drive_log_file(tmp_path / "drive.log", 1.0), tmp_path / "naive.mcap"
    assert "ticks" in bench("benchmarks/naive_replay.py", str(log), "--output", str(out))
    with out.open("rb") as f:
        topics = {channel.topic for _s, channel, _m in make_reader(f).iter_messages()}
    assert topics == {"/can/rx", "/can/tx", "/estimate", "/inputs"}


@pytest.mark.slow
def test_per_frame_benchmark_covers_every_input_message() -> None:
    out = bench("benchmarks/bench_rx_frames.py", "--layout", "canest", "--seconds", "1",
                "--repeat", "1", "--passes", "1")  # fmt: skip
    for name in ("ESP_Motion", "ABS_WheelSpeeds", "SAS_Steering", "PT_WheelTorque"):
        assert name in out


@pytest.mark.slow
def test_live_loop_benchmark() -> None:
    out = bench("benchmarks/bench_service_loop.py", "--rate", "200", "--seconds", "3",
                "--estimator", "kinematic")  # fmt: skip
    assert "200 Hz, 3 s, kinematic, player thread" in out
    for stage in ("decode", "snapshot", "estimate", "encode", "send", "compute (tick)", "lateness"):
        assert f"  {stage} " in out


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("msgpack") is None, reason="udp_multicast needs msgpack"
)
def test_flood_benchmark_over_udp_multicast() -> None:
    out = bench("benchmarks/bench_flood.py", "--bus", "udp_multicast:239.74.163.2",
                "--seconds", "2", "--rates", "500", "--kinds", "relevant")  # fmt: skip
    assert "4,505 frames/s without stuff bits" in out
    row = next(line for line in out.splitlines() if line.startswith("relevant"))
    assert row.split()[1] == "500"


def test_sleep_baseline_benchmark() -> None:
    out = bench("benchmarks/bench_sleep_baseline.py", "--rate", "200", "--seconds", "0.5",
                "--variant", "poll", "--stalls")  # fmt: skip
    assert "200 Hz, 0.5 s each, scheduler other" in out
    row = next(line for line in out.splitlines() if line.startswith("sleep + poll last 200 us"))
    median, p99, worst, late, steal = (float(x) for x in row.split()[-5:])
    assert 0.0 <= median <= p99 <= worst and late >= 0 and steal >= 0.0


def test_cold_caches_benchmark() -> None:
    out = bench("benchmarks/bench_cold_caches.py", "--estimator", "kinematic", "--ticks", "80",
                "--repeat", "1", "--drive-s", "3")  # fmt: skip
    rows = {line[:28].strip(): float(line[28:]) for line in out.splitlines()[1:]}
    assert set(rows) == {"back to back", "after a sleep", "after a sleep + warm-up"}
    assert all(v > 0.0 for v in rows.values())


def test_tick_stages_benchmark() -> None:
    out = bench("benchmarks/bench_tick_stages.py", "--estimator", "kinematic", "--repeat", "1",
                "--drive-s", "8")  # fmt: skip
    lines = out.splitlines()
    rows = {
        line[:20].strip(): [float(v) for v in line[20:].split()]
        for line in lines[2:]
        if not line.startswith("  self-check")
    }
    assert set(rows) == {"decode per frame", "snapshot", "estimate", "encode", "whole step",
                         "between ticks", "between ticks max", "CPU per tick"}  # fmt: skip
    for on, off in [rows[k] for k in ("snapshot", "estimate", "encode", "whole step")]:
        assert on > 0.0 and off > 0.0
    for i in (0, 1):  # consistency on, off
        total = rows["snapshot"][i] + rows["estimate"][i] + rows["encode"][i]
        assert 0.0 < total <= rows["whole step"][i]
    assert rows["between ticks"][0] > 0.0 and rows["between ticks"][1] < rows["between ticks"][0]
    assert lines[-1].startswith("  self-check adds ")


@pytest.mark.slow
def test_limit_study_runs_variants_on_both_knowledge_levels(tmp_path: Path) -> None:
    out = bench("benchmarks/limit_study.py", "--maneuver", "step-steer", "--seed", "1",
                "--jobs", "1", "--cache", str(tmp_path),
                "--variant", "nolearn=[estimator.adaptive]\\nlearn_tire = false",
                "--variant", "rule@smo=[estimator.smo]\\nyaw_gain_per_s = 10.0")  # fmt: skip
    rows = {line[20:44].strip(): line for line in out.splitlines()[2:]}
    assert set(rows) == {"adaptive-smo", "smo", "nolearn", "rule@smo"}
    learned, unlearned = (float(rows[k][44:51]) for k in ("adaptive-smo", "nolearn"))
    assert learned < unlearned  # user knowledge: the learned tire is what makes it accurate
    assert any(tmp_path.iterdir())  # the simulation was cached


def test_init_start_study_shows_the_wait_costs_no_accuracy() -> None:
    """The case where a start 0.1 s late cost most (β RMSE 0.040 -> 0.120 deg under user
    knowledge): dated back to its stretch's start, the initialisation loses nothing."""
    out = bench("benchmarks/init_start_study.py", "--maneuver", "lane-change-105",
                "--seed", "2", "--stretch", "0", "0.1")  # fmt: skip
    row = out.splitlines()[-1].split()
    assert row[:2] == ["lane-change-105", "2"]
    at_once_rmse, dated_back_rmse = float(row[2]), float(row[5])
    assert at_once_rmse > 0.0 and abs(dated_back_rmse - at_once_rmse) <= 0.005


@pytest.mark.slow
def test_batch_benchmark(tmp_path: Path) -> None:
    rows_path = tmp_path / "batch.json"
    out = bench("benchmarks/bench_batch.py", "--logs", "2", "--seconds", "2", "--workers", "1",
                "--repeat", "1", "--empty", "20", "--estimator", "kinematic",
                "--json", str(rows_path), timeout=300)  # fmt: skip
    assert "1 worker(s):" in out and "20 empty tasks on 1 workers" in out
    assert "projection, 10 000 h on 64 cores, 60 s logs, efficiency 1:" in out
    doc = json.loads(rows_path.read_text())
    (batch,) = doc["batches"]
    assert batch["logs"] == 2 and batch["log_s"] > 3.5 and batch["task_cpu_s"] > 0
    assert doc["projection"]["per_core_h_per_h_cpu"] > 1
