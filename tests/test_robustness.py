"""The sweep runner (drake_lmpc.sweep) and the robustness study on it: seeded draws, one
folder and one row a run, the same rows whichever number of workers ran them."""

import csv
import json

import pytest

from drake_lmpc.studies.robustness import COLUMNS, draws, realism_for, run_robustness
from drake_lmpc.sweep import SweepError, run_dir, run_sweep


def _square(out, x):
    out.mkdir(parents=True)
    (out / "x").write_text(str(x))
    return x * x


def _fails_on_two(out, x):
    if x == 2:
        raise ValueError("two")
    return x


def test_a_sweep_returns_the_items_order_and_gives_each_run_its_folder(tmp_path):
    items = [3, 1, 4, 1, 5]
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        assert run_sweep(_square, items, out, jobs=jobs) == [x * x for x in items]
        for i, x in enumerate(items):
            assert (run_dir(out, i) / "x").read_text() == str(x)
    with pytest.raises(SweepError, match=r"run 2 \(2\) failed: ValueError: two"):
        run_sweep(_fails_on_two, [0, 1, 2, 3], tmp_path / "fails", jobs=2)
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        run_sweep(_square, items, tmp_path, jobs=0)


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
        assert list(table[0]) == list(COLUMNS) and len(table) == 2
        assert (out / "robustness.png").stat().st_size > 0
        for i, d in enumerate(draws(2, 1)):
            run = json.loads((run_dir(out, i) / "metrics.json").read_text())
            assert run["station"]["realism"]["payload_kg"] == d["payload_kg"]
            assert float(table[i]["payload_kg"]) == d["payload_kg"]
        rows[jobs] = m["rows"]
    assert rows[1] == rows[2]  # the same runs, whichever process ran them
