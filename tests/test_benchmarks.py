"""The benchmarks run end to end on tiny configurations."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_benchmark(script: str, *args: str) -> subprocess.CompletedProcess:
    """``benchmarks/SCRIPT.py ARGS`` from the root of the clone; fails on a non-zero exit."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / f"{script}.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def test_osqp_at_its_default_settings_solves_every_polytope_qp(tmp_path):
    """The 150 QPs of the h = 5 polytope run (42-facet twist and acceleration sets): OSQP
    through MathematicalProgram, no fallback, solves each within its constraints."""
    out = tmp_path / "bench.json"
    run_benchmark("mpc_solve", "--steps", "150", "--horizons", "5", "--constraints", "polytopes",
                  "--backends", "osqp,daqp", "--budget", "120", "--json", str(out))  # fmt: skip
    cells = {c["backend"]: c for c in json.loads(out.read_text())["cells"]}
    assert cells["daqp"]["ticks_run"] == cells["osqp"]["ticks_run"] == 150
    assert cells["osqp"]["failures"] == 0 and cells["daqp"]["failures"] == 0


def test_mpc_solve_benchmark_times_the_velocity_mpc_warm_and_cold(tmp_path):
    out = tmp_path / "v.json"
    proc = run_benchmark("mpc_solve", "--mpc", "velocity", "--steps", "5", "--backends",
                         "daqp,osqp", "--json", str(out))  # fmt: skip
    assert "Aims" in proc.stdout
    data = json.loads(out.read_text())
    modes = {(r["backend"], r["mode"]) for r in data["rows"]}
    assert modes == {("daqp", "warm"), ("daqp", "cold"), ("osqp", "warm"), ("osqp", "cold")}
    for r in data["rows"]:
        assert r["failures"] == 0 and 0 < r["qp_median_ms"] <= r["wall_median_ms"]


def test_mpc_solve_benchmark_runs_and_prints_its_table(tmp_path):
    out = tmp_path / "bench.json"
    proc = run_benchmark(
        "mpc_solve", "--quick", "--steps", "5", "--horizons", "5", "--json", str(out)
    )
    header = next(line for line in proc.stdout.splitlines() if line.split()[:2] == ["h", "T"])
    for column in ("constraints", "QP med", "QP p99", "wall med", "fail", "QP/daqp"):
        assert column in header
    assert "Thesis targets:" in proc.stdout
    data = json.loads(out.read_text())
    daqp = [c for c in data["cells"] if c["backend"] == "daqp"]
    assert {c["constraints"] for c in daqp} == {"box+jerk", "polytopes"}
    for c in daqp:  # the reference solver replays its own run without a failure
        assert c["ticks_run"] == 5 and c["failures"] == 0


def test_closed_loop_benchmark_runs_and_times_every_block_and_source(tmp_path):
    out = tmp_path / "closed_loop.json"
    proc = run_benchmark(
        "closed_loop",
        *("--duration", "0.05", "--backends", "daqp", "--tsid-backends", "daqp"),
        *("--repeats", "1", "--json", str(out)),
    )
    assert "daqp + ch5 sets" in proc.stdout
    assert "analyzer per source, ms per tick (MPC at 1 kHz): TwistCapacity" in proc.stdout
    for label in ("default cascade", "every ch. 5 set"):
        assert f"target real-time factor >= 1.0 with the MPC at 1 kHz, {label}" in proc.stdout
    runs = json.loads(out.read_text())["runs"]
    assert [(r["mpc_rate_hz"], bool(r["analyzer_sources_ms"])) for r in runs] == [
        (1000, False),
        (100, False),
        (1000, True),
        (100, True),
    ]
    ch5 = runs[2]
    assert set(ch5["analyzer_sources_ms"]) == {
        "TwistCapacity",
        "AccelerationCapacity",
        "JerkCapacity",
        "ReachableSet",
        "SafetyBox",
        "VirtualWall",
        "HumanVelocityModulation",
    }
    # the sources run inside the analyzer's callback, which runs inside the MPC's update
    assert 0 < sum(ch5["analyzer_sources_ms"].values()) <= ch5["per_tick_ms"]["analyzer"]
    assert all(r["mpc_failures"] == 0 and r["realtime_factor"] > 0 for r in runs)
    # the real-time factor from a run without timers, the breakdown from a timed one
    assert all(r["tick_ms"] > 0 and r["timed_tick_ms"] > 0 for r in runs)
    assert "libpython" in proc.stdout.splitlines()[0]  # which interpreter build ran it
    # boxes on twist and acceleration at h = 5 (6 pairs each per step) and the jerk box at
    # the first step only (the acceleration box implies it between knots); the sets add rows
    assert runs[0]["qp_rows_median"] == 6 * 5 + 6 * 5 + 6 and ch5["qp_rows_median"] > 66


def test_side_by_side_compares_two_checkouts_at_once():
    """``side_by_side.py HEAD``: a worktree of HEAD beside this checkout, both measured at
    once; the table has a ratio per round and the median, all finite and positive."""
    import math
    import shutil

    import pytest

    if shutil.which("taskset") is None or shutil.which("git") is None:
        pytest.skip("needs taskset and git")

    def worktrees():
        listed = subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True
        )
        return listed.stdout.strip().splitlines()

    before = worktrees()
    proc = run_benchmark("side_by_side", "HEAD", "--rounds", "1", "--duration", "0.1")
    rows = [line.split() for line in proc.stdout.splitlines() if line.split()[:1] == ["1"]]
    assert len(rows) == 1 and all(float(x) > 0 and math.isfinite(float(x)) for x in rows[0])
    assert "median ratio" in proc.stdout
    assert worktrees() == before  # the temporary worktree is gone


def test_realtime_benchmark_runs_and_prints_its_figures(tmp_path):
    out = tmp_path / "rt.json"
    proc = run_benchmark("realtime", "--duration", "0.3", "--only-default", "--json", str(out))
    assert "latency ms median" in proc.stdout and "Aims" in proc.stdout
    assert "controller's work per period ms median" in proc.stdout
    assert proc.stdout.count("(per second: median ") == 2
    data = json.loads(out.read_text())
    for r in data.values():  # one count per second of the run, summing to the run's
        assert len(r["deadline_misses_per_s"]) == 1
        assert sum(r["deadline_misses_per_s"]) == r["deadline_misses"]
    r = data["default ch. 4, memq"]
    assert r["cycles"] == 301 and r["reflexes"] == 0 and r["paced"] is True
    assert r["rate_limited_cycles"] == 0
    assert r["latency_ms"]["median"] > 0 and r["record_us_per_step"] > 0
    assert r["busy_ms"]["median"] > 0
    # the driver as a program of its own, through the hub on 127.0.0.1
    r = data["default ch. 4, tcpq"]
    assert r["cycles"] > 100 and r["driver_session_cycles"] > 100
    assert 0 < r["command_success_rate"] <= 1 and r["latency_ms"]["median"] > 0
    assert r["busy_ms"]["median"] > 0
    # with two CPUs or more, the controller on the first and the programs on the second
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2:
        assert f"driver-sim and lcm-hub on CPU {cpus[1]}" in proc.stdout
        assert r["cpus"] == [cpus[0]] and r["driver_cpus"] == [cpus[1]]
    else:
        assert "CPUs: not pinned" in proc.stdout


def test_jitter_benchmark_spins_on_each_cpu_alone_and_on_all_at_once(tmp_path):
    out = tmp_path / "jitter.json"
    proc = run_benchmark("jitter", "--duration", "0.3", "--json", str(out))
    cpus = sorted(os.sched_getaffinity(0))
    keys = [f"CPU {c} alone: CPU {c}" for c in cpus] + [f"all CPUs at once: CPU {c}" for c in cpus]
    assert [line.split(": >")[0] for line in proc.stdout.splitlines()] == keys
    data = json.loads(out.read_text())
    assert list(data) == keys
    for cells in data.values():
        assert list(cells) == ["0.1", "0.2", "0.5", "1.0"]
        rates = [c["per_s"] for c in cells.values()]  # fewer gaps over a higher threshold
        assert all(a >= b >= 0 for a, b in zip(rates, rates[1:]))
        assert all(0 <= c["worst_s"] and 0 <= c["lost_ms"] <= 300 for c in cells.values())


def test_jitter_counts_the_gaps_a_spinner_sees():
    """A spinner whose clock jumps 3 ms at its 1000th read (the CPU taken away) sees that
    gap, over every threshold, in the second it happened."""
    import time

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import jitter
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    reads, offset = [0], [0.0]

    def clock():
        reads[0] += 1
        if reads[0] == 1000:
            offset[0] = 3e-3
        return time.perf_counter() + offset[0]

    gaps = jitter.spin(0.05, clock)
    assert len([g for _, g in gaps if g >= 3e-3]) == 1
    s = jitter.summary(gaps, 0.05)
    assert all(v["per_s"] >= 20 and v["worst_s"] >= 1 and v["lost_ms"] >= 3.0
               for v in s.values())  # fmt: skip


def test_sweep_benchmark_times_one_and_two_workers_and_ray(tmp_path):
    out = tmp_path / "sweep.json"
    proc = run_benchmark("sweep", "--repeats", "1", "--runs-seconds", "0.1", "--workers", "2",
                         "--json", str(out))  # fmt: skip
    for line in ("local x1", "local x2", "ray x2", "local x2 / local x1:",
                 "ray x2 - local x2:", "runs per core-hour"):  # fmt: skip
        assert line in proc.stdout, proc.stdout
    results = json.loads(out.read_text())["results"]
    assert set(results) == {"local x1", "local x2", "ray x2"}
    for runs in results.values():
        assert runs[0]["failed"] == 0 and runs[0]["wall_s"] > 0
    assert results["ray x2"][0]["startup_s"] > 0
