"""benchmarks/mpc_solve.py runs end to end on a tiny configuration."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_mpc_solve_benchmark_runs_and_prints_its_table(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "mpc_solve.py"),
            "--quick",
            "--steps",
            "5",
            "--horizons",
            "5",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    header = next(line for line in proc.stdout.splitlines() if line.split()[:2] == ["h", "T"])
    for column in ("constraints", "QP med", "QP p99", "wall med", "fail", "QP/daqp"):
        assert column in header
    assert "Thesis targets:" in proc.stdout
    data = json.loads(out.read_text())
    daqp = [c for c in data["cells"] if c["backend"] == "daqp"]
    assert {c["constraints"] for c in daqp} == {"box+jerk", "polytopes"}
    for c in daqp:  # the reference solver replays its own run without a failure
        assert c["ticks_run"] == 5 and c["failures"] == 0
