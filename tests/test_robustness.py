"""The robustness study, a sweep whose cases are seeded draws of the lab robot: one folder
and one row a run, the same rows whichever number of workers ran them."""

import csv
import json

from drake_lmpc.studies.robustness import case_for, draws, realism_for, run_robustness
from drake_lmpc.sweep import run_dir


def test_draws_are_seeded_within_their_ranges_and_extend_a_shorter_list():
    a, b = draws(20, 7), draws(5, 7)
    assert a[:5] == b and a != draws(20, 8)
    assert all(0 <= d["payload_kg"] <= 1.5 and 0.7 <= d["friction_scale"] <= 1.3 for d in a)
    assert {d["delay_periods"] for d in a} == {0, 1, 2} and {d["noise"] for d in a} == {0, 1}
    quiet = realism_for({**a[0], "noise": False})
    assert not quiet.has_noise and quiet.low_pass_hz == 30.0 and quiet.rate_limit
    loud = realism_for({**a[0], "noise": True})
    assert loud.has_noise and loud.payload_kg == a[0]["payload_kg"]


def test_the_study_writes_a_row_a_run_the_same_with_two_workers(tmp_path):
    rows = {}
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        m = run_robustness(out, runs=2, seed=1, duration=0.2, jobs=jobs)
        with open(out / "runs.csv") as f:
            table = list(csv.DictReader(f))
        assert len(table) == 2 and [r["status"] for r in table] == ["ok", "ok"]
        assert (out / "robustness.png").stat().st_size > 0
        assert "2 ok, 0 failed" in (out / "summary.md").read_text()
        for d, row, table_row in zip(draws(2, 1), m["rows"], table, strict=True):
            run = json.loads((run_dir(out, table_row["point"]) / "metrics.json").read_text())
            assert run["station"]["realism"]["payload_kg"] == d["payload_kg"]
            assert run["station"]["realism"]["seed"] == d["realism_seed"]
            assert float(table_row["realism.payload_kg"]) == d["payload_kg"]
            assert row["payload_kg"] == d["payload_kg"] and row["status"] == "ok"
            assert row["tracking_max_mm"] == float(table_row["tracking_error_mm_outside_hold.max"])
            assert row["max_tau_ratio"] == float(table_row["limits.max_tau_ratio"])
        rows[jobs] = m["rows"]
    assert rows[1] == rows[2]  # the same runs, whichever process ran them


def test_a_draw_is_the_case_the_run_reads():
    d = {**draws(1, 3)[0], "noise": False}
    assert case_for(d)["realism"] == "lab" and case_for(d)["realism.q_noise_std"] == 0.0
    r = realism_for(d)
    assert (r.payload_kg, r.friction_scale, r.delay_periods, r.seed) == (
        d["payload_kg"], d["friction_scale"], d["delay_periods"], d["realism_seed"])
