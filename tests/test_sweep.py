"""Sweeps (drake_lmpc.sweep, drake-lmpc sweep): a grid of real runs on the local process
pool and on a local Ray instance, the same rows from both; failures recorded, killed
workers, interruption and resume, one sweep a folder, keys checked before anything runs."""

import csv
import json
import os
import signal
from pathlib import Path

import pytest

from drake_lmpc.cli import main
from drake_lmpc.config import ConfigError
from drake_lmpc.sweep import (
    LocalEngine,
    RayEngine,
    SweepError,
    SweepPlan,
    _lock,
    flatten_metrics,
    import_ray,
    parse_axis,
    sweep,
)

# columns that say how long a run took, and where, not what it computed
TIMING = {"wall_s", "engine", "run_dir", "run.wall_time_s", "runtime_s", "realtime_factor",
          "simulation_wall_time_s", "limits.record_s"}  # fmt: skip


def _rows(path: Path) -> dict:
    with open(path) as f:
        return {r["point"]: r for r in csv.DictReader(f)}


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance (loopback only) for this module's Ray sweeps."""
    ray = import_ray(local=True)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


# --------------------------------------------------------------------------- the grid


def test_an_axis_reads_yaml_values_and_refuses_what_is_not_one():
    a = parse_axis("mpc.v_max=[0.1, 0.2, 0.1, 0.5, 0.5, 0.5],0.3")
    assert a.key == "mpc.v_max" and a.values == ([0.1, 0.2, 0.1, 0.5, 0.5, 0.5], 0.3)
    assert parse_axis("realism=ideal,lab").values == ("ideal", "lab")
    assert parse_axis(" hold_s = 1, 2.5 ").values == (1, 2.5)
    for bad, words in (("hold_s", "KEY=V1"), ("hold_s=1,,2", "empty"),
                       ("hold_s=1,1", "twice"), ("=1", "dotted")):  # fmt: skip
        with pytest.raises(ValueError, match=words):
            parse_axis(bad)


def test_the_points_are_the_grid_times_the_seeds_each_named_by_its_configuration():
    plan = SweepPlan("moving-target", (parse_axis("mpc.horizon_steps=3,5"),
                                       parse_axis("realism.payload_kg=0,0.5")), seeds=2,
                     base={"realism": "lab"})  # fmt: skip
    points = plan.validate()
    assert len(points) == 8 and len({p["id"] for p in points}) == 8
    assert [p["seed"] for p in points[:2]] == [0, 1]
    first = points[0]["identity"]
    assert first["options"] == {"seed": 0}  # the operator's path
    assert first["config"]["realism"]["seed"] == 0  # and the robot's draws
    assert first["config"]["realism"]["payload_kg"] == 0
    assert first["config"]["mpc"]["items"] == [["horizon_steps", 3]]
    # the same configuration is the same point, whatever the grid's order
    swapped = SweepPlan("moving-target", (parse_axis("realism.payload_kg=0.5,0"),
                                          parse_axis("mpc.horizon_steps=5,3")), seeds=2,
                        base={"realism": "lab"})  # fmt: skip
    assert {p["id"] for p in swapped.validate()} == {p["id"] for p in points}


@pytest.mark.parametrize(
    ("grid", "words"),
    [
        ("mpc.horizon=3", ["--grid", "mpc.horizon", "unknown key", "horizon_steps"]),
        ("mpc.horizon_steps=0,5", ["mpc.horizon_steps", "integer >= 1"]),
        ("hold_s=abc", ["hold_s", "expected a number"]),
        ("holds=1", ["'holds'", "allowed keys"]),
        ("realism.payload_kg=9", ["realism.payload_kg", "kg"]),
        ("tsid.gains.kp=-1", ["tsid.gains.kp", "kp"]),
    ],
)
def test_a_bad_key_or_value_is_refused_by_name_before_any_run(grid, words, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "moving-target", "--grid", grid, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_seeds_that_would_repeat_one_run_are_refused(tmp_path):
    with pytest.raises(ValueError, match="repeat one run"):
        SweepPlan("back-and-forth", seeds=2).validate()
    assert len(SweepPlan("back-and-forth", seeds=2, base={"realism": "lab"}).validate()) == 2
    with pytest.raises(ValueError, match="cannot be swept"):
        SweepPlan("interactive")
    with pytest.raises(ConfigError, match="chapter-3 cascade has no TSID"):
        SweepPlan("velocity-cascade", (parse_axis("tsid.gains.kp=100"),)).validate()


def test_flattened_metrics_keep_every_scalar_by_its_path():
    m = {"a": {"b": 1.5, "c": [1, 2]}, "phases": [{"name": "static", "x": 2}, {"y": True}],
         "aims": {"e": {"value": 0.1, "aim": 1, "met": True}, "all_met": True},
         "run": {"wall_time_s": 3.0, "scenario_config": {"z": 1}}}  # fmt: skip
    assert flatten_metrics(m) == {"a.b": 1.5, "phases.static.name": "static",
                                  "phases.static.x": 2, "phases.1.y": True,
                                  "aims.e.value": 0.1, "aims.e.aim": 1, "aims.e.met": True,
                                  "aims.all_met": True, "run.wall_time_s": 3.0}  # fmt: skip


# --------------------------------------------------------------------------- runs


def test_the_local_engine_and_ray_give_the_same_rows(tmp_path, ray_local):
    base = tmp_path / "base.yaml"
    base.write_text("realism: lab\n")
    args = ["sweep", "moving-target", "--config", str(base), "--grid", "mpc.horizon_steps=3,5",
            "--grid", "realism.payload_kg=0,0.5", "--seeds", "2", "--duration", "1"]  # fmt: skip
    assert main([*args, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--ray", "--out", str(tmp_path / "ray")]) == 0
    local, ray = _rows(tmp_path / "local" / "runs.csv"), _rows(tmp_path / "ray" / "runs.csv")
    assert len(local) == 8 and local.keys() == ray.keys()
    for point, row in local.items():
        assert row["status"] == "ok" and ray[point]["engine"] == "ray"
        assert row["run_dir"] == str((tmp_path / "local" / "runs" / point).resolve())
        assert list(row) == list(ray[point])
        same = {k: v for k, v in row.items() if k not in TIMING}
        assert same == {k: v for k, v in ray[point].items() if k not in TIMING}, point
    # the values reached the runs, and the seeds drew different robots
    rows = list(local.values())
    for r in rows:
        run = tmp_path / "local" / "runs" / r["point"]
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["config"]["mpc"]["horizon_steps"] == int(r["mpc.horizon_steps"])
        assert metrics["station"]["realism"]["payload_kg"] == float(r["realism.payload_kg"])
        assert [p.name for p in run.iterdir()] == ["metrics.json"]  # no replay, figures
    by_seed = {r["seed"]: r["phases.static.tracking_error_mm.max"] for r in rows
               if r["mpc.horizon_steps"] == "3" and r["realism.payload_kg"] == "0"}  # fmt: skip
    assert by_seed["0"] != by_seed["1"]
    for out in ("local", "ray"):
        for name in ("summary.md", "sweep_mpc.horizon_steps.png", "sweep_realism.payload_kg.png"):
            assert (tmp_path / out / name).stat().st_size > 0
    summary = (tmp_path / "local" / "summary.md").read_text()
    assert "8 ok, 0 failed" in summary and "## By `mpc.horizon_steps`" in summary


def test_a_failed_run_is_recorded_and_the_sweep_again_runs_only_it(tmp_path):
    # 0.6 s of simulated time (about 1.5 s in a worker) against 600 s of it, which no
    # machine simulates in 8 s: the outcome does not depend on how fast the solvers are
    plan = SweepPlan("velocity-cascade", (parse_axis("cycles=1,1000"),), base={"hold_s": 0.2},
                     timeout=8.0)  # fmt: skip
    first = sweep(plan, tmp_path, LocalEngine(2))
    status = {r["values"]["cycles"]: r for r in first["records"]}
    assert status[1]["status"] == "ok" and status[1000]["status"] == "failed"
    assert status[1000]["error"] == "RunTimeout: timed out after 8 s"
    rows = _rows(tmp_path / "runs.csv")
    assert rows[status[1000]["id"]]["error"] == "RunTimeout: timed out after 8 s"
    assert "## Failed runs" in (tmp_path / "summary.md").read_text()
    again = sweep(plan, tmp_path, LocalEngine(2))
    assert again["kept"] == 1 and again["ran"] == 1


def test_an_interrupted_sweep_resumes_with_the_runs_it_had_not_finished(tmp_path):
    plan = SweepPlan("moving-target", (parse_axis("hold_s=1.0,1.5,2.0,2.5"),), duration=0.3)

    def stop_after_two(done, failed, remaining, eta):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(plan, tmp_path, LocalEngine(1), progress=stop_after_two)
    assert len(_rows(tmp_path / "runs.csv")) == 2
    assert "2 not run (interrupted)" in (tmp_path / "summary.md").read_text()
    ran = []
    r = sweep(plan, tmp_path, LocalEngine(2), progress=lambda *a: ran.append(a))
    assert r["kept"] == 2 and r["ran"] == 2 and len(ran) == 2
    assert [x["values"]["hold_s"] for x in r["records"]] == [1.0, 1.5, 2.0, 2.5]
    assert all(x["status"] == "ok" for x in r["records"])


# --------------------------------------------------------------------------- engines


def _dies(job: dict) -> dict:
    """A worker's function: ``"always"`` kills its process, ``"once"`` only the first time."""
    mark = Path(job["mark"])
    mark.write_text(str(os.getpid()))
    once = Path(job["out"]) / "died-once"
    if job["kind"] == "always" or (job["kind"] == "once" and not once.exists()):
        once.parent.mkdir(parents=True, exist_ok=True)
        once.write_text("")
        os.kill(os.getpid(), signal.SIGKILL)
    mark.unlink()
    return {"status": "ok", "error": None, "metrics": {"x": job["kind"]}, "wall_s": 0.0,
            "pid": os.getpid()}  # fmt: skip


def _engine_results(engine, tmp_path) -> dict:
    jobs = {k: {"kind": k, "out": str(tmp_path / k), "mark": str(tmp_path / f".{k}.running")}
            for k in ("fine", "always", "once", "also-fine")}  # fmt: skip
    results = {}
    engine.run(_dies, jobs, lambda key, r, attempts: results.__setitem__(key, (r, attempts)))
    return results


def test_a_killed_local_worker_costs_only_its_own_run(tmp_path):
    results = _engine_results(LocalEngine(2), tmp_path)
    assert set(results) == {"fine", "always", "once", "also-fine"}
    always, _ = results["always"]
    assert always["status"] == "failed" and "died twice" in always["error"]
    assert results["once"] == ({"status": "ok", "error": None, "metrics": {"x": "once"},
                                "wall_s": 0.0, "pid": results["once"][0]["pid"]}, 2)  # fmt: skip
    assert results["fine"][0]["status"] == "ok" and results["also-fine"][0]["status"] == "ok"


def test_a_killed_ray_worker_costs_only_its_own_run(tmp_path, ray_local):
    import sys

    # Ray's workers cannot import this test module: send _dies by value
    ray_local.cloudpickle.register_pickle_by_value(sys.modules[_dies.__module__])
    results = _engine_results(RayEngine(), tmp_path)
    assert results["always"][0]["status"] == "failed" and results["always"][1] == 2
    assert results["always"][0]["error"].startswith("WorkerCrashedError"), results["always"]
    for k in ("fine", "once", "also-fine"):
        assert results[k][0]["status"] == "ok", results[k]


def test_two_sweeps_never_write_one_folder(tmp_path):
    plan = SweepPlan("moving-target", (parse_axis("hold_s=1.0"),), duration=0.1)
    tmp_path.joinpath("sweep.json").write_text(json.dumps(plan.record()))
    with _lock(tmp_path):
        with pytest.raises(SweepError, match="another sweep is running in it"):
            sweep(plan, tmp_path, LocalEngine(1))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(SweepError, match="not a sweep"):
        sweep(plan, other, LocalEngine(1))
    with pytest.raises(SweepError, match="sweep of 'moving-target', not 'back-and-forth'"):
        sweep(SweepPlan("back-and-forth", duration=0.1), tmp_path, LocalEngine(1))


def test_ray_missing_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` then raises ImportError
    with pytest.raises(SweepError, match=r'pip install "drake-lmpc\[ray\]"'):
        import_ray(local=False)
