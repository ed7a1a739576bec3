"""Sweeps: many runs of one scenario over a grid of configuration values and seeds, on this
machine's cores or on a Ray cluster.

A :class:`SweepPlan` is a scenario, a base configuration (the YAML mapping of ``run
--config``), axes ``KEY = V1, V2, ...`` (:class:`Axis`; any dotted key of that
configuration: ``hold_s``, ``mpc.horizon_steps``, ``realism.payload_kg``,
``tsid.gains.kp``), optional cases (explicit mappings of such keys, e.g. seeded draws)
and a number of seeds. Its points are the product of the axes, the cases and the seeds.
Each point is one ordinary run (:func:`drake_lmpc.runner.run_scenario`) that the
worker builds from the point's configuration (Drake systems and contexts do not pickle;
configurations do). Seed ``k`` is the run's ``--seed`` where the scenario has one
(moving-target's operator path) and ``realism.seed`` (the simulated robot's mass spread
and noise) unless the plan sets that itself.

A point is named by its full configuration: the scenario dataclass with the point's values
set, the seed, the duration and the options, hashed into its id. Running the same sweep
again on the same folder therefore keeps every point that finished, in whatever order it
came, and runs only those missing or failed. The folder holds

- ``sweep.json`` (the plan) and ``runs/<id>/`` (each run's files: ``metrics.json``; the
  replay, graphs and figures only with ``artefacts``);
- ``points/<id>.json``: a finished point's record (values, seed, status, error, attempts,
  wall time and its scalar metrics flattened), written as it finishes;
- ``runs.csv``, ``summary.md`` and ``sweep_<KEY>.png`` (:mod:`drake_lmpc.sweep_report`).

Engines: :class:`LocalEngine` (the standard library's process pool, ``spawn`` start
method: a Drake process is not forked) and :class:`RayEngine` (Ray tasks on a local
instance or on the cluster at an address). A run that raises or overruns ``timeout`` is
recorded as failed with its error; a worker that dies costs only its own run, which is
tried once more on its own; while one sweep holds a folder's lock another is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "Axis",
    "LocalEngine",
    "RayEngine",
    "SweepError",
    "SweepPlan",
    "default_jobs",
    "flatten_metrics",
    "parse_axis",
    "run_dir",
    "run_point",
    "sweep",
]

NOT_SWEPT = ("interactive", "position-mpc-polytopes")  # a live session; one horizon, no run
RAY_INSTALL = 'pip install "drake-lmpc[ray]"'


class SweepError(RuntimeError):
    """A sweep that cannot start (its folder, its engine, its workers)."""


def default_jobs() -> int:
    """One worker a core this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return max(len(os.sched_getaffinity(0)), 1)
    return os.cpu_count() or 1


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class Axis:
    """One swept key and its values (YAML values: ``10``, ``0.5``, ``lab``, ``[1, 2]``)."""

    key: str
    values: tuple

    def __post_init__(self):
        if not self.key or self.key != self.key.strip():
            raise ValueError(f"--grid: a key must be a dotted field name, got {self.key!r}")
        if not self.values:
            raise ValueError(f"--grid {self.key}: give at least one value")


def _split_values(text: str) -> list[str]:
    """``text`` split at the commas outside brackets (``1,[0.1, 0.2],3``)."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += {"[": 1, "]": -1}.get(c, 0)
        if c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_axis(text: str) -> Axis:
    """``KEY=V1,V2,...`` (each value read as YAML) as an :class:`Axis`."""
    import yaml

    key, eq, values = text.partition("=")
    if not eq:
        raise ValueError(f"--grid {text!r}: expected KEY=V1,V2,...")
    out = []
    for v in _split_values(values):
        if not v:
            raise ValueError(f"--grid {text!r}: an empty value")
        try:
            out.append(yaml.safe_load(v))
        except yaml.YAMLError as e:
            raise ValueError(f"--grid {key.strip()}: {v!r} is not a YAML value ({e})") from None
    if len({json.dumps(v, sort_keys=True) for v in out}) != len(out):
        raise ValueError(f"--grid {key.strip()}: a value is given twice")
    return Axis(key.strip(), tuple(out))


@dataclass(frozen=True)
class SweepPlan:
    """A scenario, its base configuration mapping (``base``, from ``config_file`` if
    given), the ``axes``, the ``cases`` (mappings of keys to values, each a point of its
    own: a study's draws), ``seeds`` seeds, each run's ``duration`` (None: the whole
    scenario), whether runs write their ``artefacts`` and a per-run ``timeout`` (s)."""

    scenario: str
    axes: tuple = ()
    seeds: int = 1
    base: dict = field(default_factory=dict)
    config_file: str | None = None
    duration: float | None = None
    artefacts: bool = False
    timeout: float | None = None
    cases: tuple = ()

    def __post_init__(self):
        from drake_lmpc.runner import SCENARIOS

        if self.scenario not in SCENARIOS or self.scenario in NOT_SWEPT:
            swept = ", ".join(n for n in SCENARIOS if n not in NOT_SWEPT)
            raise ValueError(f"scenario {self.scenario!r} cannot be swept; choose one of: {swept}")
        keys = [a.key for a in self.axes]
        if len(set(keys)) != len(keys):
            raise ValueError(f"--grid: a key is swept twice ({', '.join(keys)})")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValueError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        for name in ("duration", "timeout"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0 seconds, got {v!r}")

    @property
    def keys(self) -> list:
        """The keys a point sets: the axes', then the cases' (first seen first)."""
        keys = {a.key: None for a in self.axes}
        for case in self.cases:
            keys.update(dict.fromkeys(k for k in case if k not in keys))
        return list(keys)

    @property
    def spec(self):
        from drake_lmpc.runner import SCENARIOS

        return SCENARIOS[self.scenario]

    def points(self) -> list[tuple[dict, int]]:
        """``(values, seed)`` of every point: the product of the axes, the cases and the
        seeds, in that order."""
        keys = [a.key for a in self.axes]
        grid = itertools.product(*(a.values for a in self.axes))
        return [({**case, **dict(zip(keys, v, strict=True))}, seed)
                for v in grid for case in (self.cases or ({},))
                for seed in range(self.seeds)]  # fmt: skip

    def mapping(self, values: dict, seed: int) -> dict:
        """The configuration mapping of a point: the base, the point's values, its seed."""
        m = {**self.base, **values}
        nested = m.get("realism")
        if "realism.seed" not in m and not (isinstance(nested, dict) and "seed" in nested):
            m["realism.seed"] = seed
        return m

    def options(self, seed: int) -> dict:
        return {"seed": seed} if "seed" in self.spec.options else {}

    def scenario_of(self, values: dict, seed: int, source: str = "--grid"):
        """The point's scenario dataclass (a ``ConfigError`` names a bad key or value)."""
        from drake_lmpc.config import scenario_from_mapping

        spec = self.spec
        return scenario_from_mapping(spec.scenario_class, self.mapping(values, seed),
                                     variable_length=spec.variable_length,
                                     source=source)  # fmt: skip

    def identity(self, s, seed: int) -> dict:
        """What names a point: the scenario, every field of its dataclass ``s``, the options,
        the duration."""
        return json.loads(json.dumps({
            "scenario": self.scenario,
            "config": dataclasses.asdict(s),
            "options": self.options(seed),
            "duration_s": self.duration,
        }, sort_keys=True, default=str))  # fmt: skip

    def validate(self) -> list[dict]:
        """Every point checked (its configuration built) before anything runs: a list of
        ``{"id", "values", "seed", "identity"}``; raises ``ConfigError``/``ValueError``."""
        self.scenario_of({}, 0, self.config_file or "the base configuration")
        for a in self.axes:  # each key on its own first, so that a message names one key
            for v in a.values:
                self.scenario_of({a.key: v}, 0, "--grid")
        for i, case in enumerate(self.cases):
            self.scenario_of(dict(case), 0, f"case {i}")
        out = []
        for values, seed in self.points():
            s = self.scenario_of(values, seed)
            identity = self.identity(s, seed)
            if self.seeds > 1 and s.realism.is_ideal and "seed" not in self.spec.options:
                raise ValueError(
                    f"--seeds {self.seeds}: {self.scenario} on the ideal robot draws nothing "
                    "from a seed, so its seeds would repeat one run; sweep a robot that does "
                    "(realism: lab) or use one seed"
                )
            text = json.dumps(identity, sort_keys=True)
            pid = hashlib.sha256(text.encode()).hexdigest()[:12]
            out.append({"id": pid, "values": values, "seed": seed, "identity": identity})
        if len({p["id"] for p in out}) != len(out):
            raise ValueError("two points of the grid are the same run (a value repeats another "
                             "after conversion, e.g. 1 and 1.0)")  # fmt: skip
        return out

    def record(self) -> dict:
        return {
            "scenario": self.scenario,
            "config_file": self.config_file,
            "base": self.base,
            "axes": [[a.key, list(a.values)] for a in self.axes],
            "cases": [dict(c) for c in self.cases],
            "seeds": self.seeds,
            "duration_s": self.duration,
            "artefacts": self.artefacts,
            "timeout_s": self.timeout,
        }


# --------------------------------------------------------------------------- a run


class RunTimeout(Exception):
    """A run overran its sweep's ``timeout``."""


@contextmanager
def _deadline(seconds: float | None):
    """Raise :class:`RunTimeout` in this (main) thread after ``seconds`` of wall time;
    yields a dict whose ``"expired"`` says whether it did (compiled code that the signal
    interrupts may re-raise it as another exception)."""
    state = {"expired": None}
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield state
        return

    def expire(signum, frame):
        state["expired"] = f"RunTimeout: timed out after {seconds:g} s"
        raise RunTimeout(state["expired"])

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield state
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def flatten_metrics(metrics: dict) -> dict:
    """The scalar metrics of a run as ``{"dotted.key": value}``: nested mappings joined by
    dots, lists of mappings by their ``name`` (else their index); lists of numbers and the
    ``run`` record are left out, but for its wall time."""
    out: dict = {}

    def walk(prefix: str, v) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}{k}.", x)
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                name = x.get("name")
                walk(f"{prefix}{name if isinstance(name, str) else i}.", x)
        elif v is None or isinstance(v, (bool, int, float, str)):
            out[prefix[:-1]] = v

    for k, v in metrics.items():
        if k != "run":
            walk(f"{k}.", v)
    run = metrics.get("run")
    if isinstance(run, dict) and "wall_time_s" in run:
        out["run.wall_time_s"] = run["wall_time_s"]
    return out


def _writable_run_dir(out: str, point: str) -> str:
    """``out``, or, on a worker that cannot write there (a cluster node without the
    driver's disk), a folder in its own temporary directory."""
    try:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        if os.access(Path(out).parent, os.W_OK | os.X_OK):
            return out
    except OSError:
        pass
    import tempfile

    return str(Path(tempfile.gettempdir()) / "drake-lmpc-sweep" / point)


def run_point(job: dict) -> dict:
    """One point (a worker's function): the scenario built from ``job["mapping"]`` and run
    into ``job["out"]`` (:func:`_writable_run_dir`); its status, error, wall time,
    flattened metrics and where its files are (host, folder). Errors are returned, not
    raised, so that every engine records them alike."""
    import socket

    started = time.perf_counter()
    deadline: dict = {}
    out = _writable_run_dir(job["out"], Path(job["out"]).name)
    try:
        with _deadline(job.get("timeout")) as deadline:
            from drake_lmpc.config import scenario_from_mapping
            from drake_lmpc.runner import SCENARIOS, run_scenario

            spec = SCENARIOS[job["scenario"]]
            s = scenario_from_mapping(spec.scenario_class, job["mapping"],
                                      variable_length=spec.variable_length)  # fmt: skip
            r = run_scenario(job["scenario"], out, scenario=s, duration=job["duration"],
                             options=job["options"], progress_stream=io.StringIO(),
                             artefacts=job["artefacts"])  # fmt: skip
        status, error, metrics = "ok", None, flatten_metrics(r.metrics)
    except Exception as e:  # noqa: BLE001 (the run's failure is its record)
        error = deadline.get("expired") or f"{type(e).__name__}: {e}"
        status, metrics = "failed", {}
    return {"status": status, "error": error, "metrics": metrics,
            "wall_s": time.perf_counter() - started, "pid": os.getpid(),
            "host": socket.gethostname(), "run_dir": out}  # fmt: skip


def _died(error: str) -> dict:
    return {"status": "failed", "error": error, "metrics": {}, "wall_s": None, "pid": None,
            "host": None, "run_dir": None}  # fmt: skip


# --------------------------------------------------------------------------- engines


class LocalEngine:
    """``workers`` worker processes of the standard library's process pool (spawn)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        if workers is not None and (isinstance(workers, bool) or workers < 1):
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers or default_jobs()
        self._pool: ProcessPoolExecutor | None = None

    def start(self, scenario: str, jobs: int) -> None:
        """Spawn the workers now, each importing ``scenario``'s modules, so that their
        start-up overlaps the sweep's validation instead of delaying the first runs."""
        if self._pool is None and jobs > 0:
            n = min(self.workers, jobs)
            self._pool = self._new_pool(n)
            for _ in range(n):  # a spawned worker per task
                self._pool.submit(_import_scenario, scenario)

    def close(self) -> None:
        """Stop workers that :meth:`start` spawned and no run used."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    @staticmethod
    def _new_pool(workers: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=workers,
                                   mp_context=multiprocessing.get_context("spawn"))  # fmt: skip

    def run(self, fn: Callable, jobs: dict, done: Callable[[str, dict, int], None]) -> None:
        """``done(id, fn(job), attempts)`` for every job, as they finish. Jobs in flight
        when a worker dies (which breaks the pool) run again one at a time, so that only
        the one whose worker died again is recorded as failed."""
        pending = dict(jobs)
        while pending:
            lost = self._round(fn, pending, self.workers, done, attempt=1)
            if len(lost) == len(pending) and not any(lost.values()):
                raise SweepError("the worker processes died before they ran anything (a "
                                 "script that starts a sweep must do so under "
                                 "`if __name__ == '__main__':`, as spawned workers import "
                                 "it)")  # fmt: skip
            pending = {}
            for key, started in lost.items():
                if started:
                    again = self._round(fn, {key: jobs[key]}, 1, done, attempt=2)
                    if again:
                        done(key, _died("its worker process died twice (killed, or the "
                                        "run crashed the interpreter)"), 2)  # fmt: skip
                else:
                    pending[key] = jobs[key]

    def _round(self, fn, jobs: dict, workers: int, done, attempt: int) -> dict:
        """Run ``jobs`` on one pool; the ids lost when it broke, each with whether it had
        started (its worker wrote its ``.running`` mark)."""
        lost: dict = {}
        pool, self._pool = self._pool, None
        if pool is None or attempt > 1:
            if pool is not None:
                pool.shutdown(wait=True)
            pool = self._new_pool(min(workers, len(jobs)))
        try:
            futures = {pool.submit(fn, job): key for key, job in jobs.items()}
            for future in as_completed(futures):
                key = futures[future]
                try:
                    result = future.result()
                except BrokenProcessPool:
                    lost[key] = Path(jobs[key]["mark"]).exists()
                    continue
                except Exception as e:  # noqa: BLE001 (fn does not raise; pickling might)
                    result = _died(f"{type(e).__name__}: {e}")
                done(key, result, attempt)
        except BaseException:  # interrupted: what has not started never will
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return lost


def _import_scenario(scenario: str) -> None:
    """A worker's warm-up: the modules that its runs of ``scenario`` import."""
    import importlib

    from drake_lmpc.runner import SCENARIOS

    importlib.import_module(SCENARIOS[scenario].module)


def _marked(job: dict) -> dict:
    """``run_point`` that leaves ``job["mark"]`` while it runs (a local pool's way to tell
    which jobs had started when a worker died)."""
    mark = Path(job["mark"])
    mark.write_text(str(os.getpid()))
    try:
        return run_point(job)
    finally:
        mark.unlink(missing_ok=True)


def import_ray(local: bool):
    """The ``ray`` module (a ``SweepError`` that says how to install it if it is missing).
    ``local``: a local instance is to be started, bound to this machine's loopback only
    (Ray's single-host mode) and without usage reports."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise SweepError(f"--ray needs Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


class RayEngine:
    """Ray tasks, one CPU each: on a local instance of ``workers`` CPUs (``address``
    None), or on the cluster at ``address`` (``HOST:PORT``, or ``auto``). The workers
    need drake-lmpc installed; a run writes its folder on the worker's disk and its record
    comes back to this process."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        self.address = address
        self.workers = workers
        self.startup_s: float | None = None
        self._ray = None  # the module, once connected
        self._ours = False  # whether this engine started the instance it is connected to

    def start(self, scenario: str | None = None, jobs: int = 0) -> None:
        """Connect (start the local instance, or join ``address``) unless connected: the
        sweep calls it before its validation, which then overlaps Ray's start-up."""
        import logging

        if self._ray is not None:
            return
        ray = import_ray(local=self.address is None)
        started = time.perf_counter()
        self._ours = not ray.is_initialized()
        if self._ours:
            if self.address is None:
                ray.init(num_cpus=self.workers or default_jobs(), include_dashboard=False,
                         logging_level=logging.WARNING, log_to_driver=False)  # fmt: skip
            else:
                ray.init(address=self.address, logging_level=logging.WARNING)
        self.startup_s = time.perf_counter() - started
        self._ray = ray

    def close(self) -> None:
        """Stop the local instance this engine started (an instance it found running, or
        a cluster, is left as it was)."""
        if self._ray is not None and self._ours:
            self._ray.shutdown()
        self._ray, self._ours = None, False

    def run(self, fn: Callable, jobs: dict, done: Callable[[str, dict, int], None]) -> None:
        self.start()
        ray, waiting = self._ray, []
        try:
            task = ray.remote(num_cpus=1, max_retries=1)(fn)  # a died worker: once more
            refs = {task.remote(job): key for key, job in jobs.items()}
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                for ref in ready:
                    try:
                        result, attempts = ray.get(ref), 1
                    except ray.exceptions.RayError as e:  # its worker died twice, say
                        text = re.sub(r"\x1b\[[0-9;]*m", "", str(e))  # no terminal colours
                        result, attempts = _died(f"{type(e).__name__}: {text}"), 2
                    done(refs[ref], result, attempts)
        except BaseException:  # interrupted: what has not started never will
            for ref in waiting:
                ray.cancel(ref)
            raise


# --------------------------------------------------------------------------- the sweep


@contextmanager
def _lock(out: Path):
    """Hold ``out/.lock`` (a second sweep on ``out`` is refused while it is held)."""
    import fcntl

    path = out / ".lock"
    f = open(path, "a+")  # noqa: SIM115 (held for the block)
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise SweepError(f"{out}: another sweep is running in it (pid {holder}); wait "
                             "for it to finish or choose another --out") from None  # fmt: skip
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield
    finally:
        f.close()


def _check_folder(out: Path, plan: SweepPlan) -> None:
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        try:
            before = json.loads((out / "sweep.json").read_text())
        except (OSError, ValueError):
            raise SweepError(f"{out}: holds files that are not a sweep; choose a new or empty "
                             "folder") from None  # fmt: skip
        if before.get("scenario") != plan.scenario:
            raise SweepError(f"{out}: holds a sweep of {before.get('scenario')!r}, not "
                             f"{plan.scenario!r}; choose another folder (sweeps of different "
                             "scenarios are never mixed)")  # fmt: skip


def _write_json(path: Path, data) -> None:
    """``data`` to ``path`` in one rename (a reader sees the old file or the new one)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    os.replace(tmp, path)


def run_dir(out: Path, point: str) -> Path:
    """The folder of a point's run: ``out/runs/<id>``."""
    return Path(out) / "runs" / point


def sweep(plan: SweepPlan, out, engine=None, progress: Callable | None = None) -> dict:
    """Run ``plan`` into ``out`` on ``engine`` (default: :class:`LocalEngine`); return
    ``{"records": [...] in the plan's order, "ran": n, "kept": n, "engine": ...}``.

    Every point is validated before anything runs. Points whose record in ``out`` says
    ``ok`` are kept; the others run. ``progress(done, failed, remaining, eta_s)`` is called
    as runs finish. ``runs.csv`` is rewritten after every run, the summary and figures at
    the end (also when interrupted)."""
    engine = engine if engine is not None else LocalEngine()
    engine.start(plan.scenario, len(plan.points()))  # workers start while we validate
    try:
        return _sweep(plan, Path(out).resolve(), engine, progress)
    finally:
        engine.close()


def _sweep(plan: SweepPlan, out: Path, engine, progress: Callable | None) -> dict:
    from drake_lmpc.sweep_report import write_csv, write_report

    points = plan.validate()
    _check_folder(out, plan)
    out.mkdir(parents=True, exist_ok=True)
    with _lock(out):
        (out / "points").mkdir(exist_ok=True)
        (out / "runs").mkdir(exist_ok=True)
        for stale in (out / "points").glob(".*.running"):  # left by a killed sweep
            stale.unlink()
        _write_json(out / "sweep.json", plan.record())
        records: dict = {}
        for p in points:
            try:
                r = json.loads((out / "points" / f"{p['id']}.json").read_text())
            except (OSError, ValueError):
                continue
            if r.get("status") == "ok" and r.get("identity") == p["identity"]:
                records[p["id"]] = r
        kept = len(records)
        todo = [p for p in points if p["id"] not in records]
        jobs = {}
        for p in todo:
            jobs[p["id"]] = {
                "scenario": plan.scenario,
                "mapping": plan.mapping(p["values"], p["seed"]),
                "options": plan.options(p["seed"]),
                "duration": plan.duration,
                "artefacts": plan.artefacts,
                "timeout": plan.timeout,
                "out": str(run_dir(out, p["id"])),
                "mark": str(out / "points" / f".{p['id']}.running"),
            }
        by_id = {p["id"]: p for p in points}
        started = time.perf_counter()
        counts = {"done": 0, "failed": 0}

        def done(key: str, result: dict, attempts: int) -> None:
            p = by_id[key]
            record = {"id": key, "values": p["values"], "seed": p["seed"], **result,
                      "attempts": attempts, "engine": engine.name,
                      "identity": p["identity"]}  # fmt: skip
            _write_json(out / "points" / f"{key}.json", record)
            records[key] = record
            counts["done"] += 1
            counts["failed"] += result["status"] != "ok"
            write_csv(out / "runs.csv", plan, [records[q["id"]] for q in points
                                               if q["id"] in records])  # fmt: skip
            if progress is not None:
                remaining = len(todo) - counts["done"]
                rate = (time.perf_counter() - started) / counts["done"]
                progress(counts["done"], counts["failed"], remaining, rate * remaining)

        fn = _marked if isinstance(engine, LocalEngine) else run_point
        try:
            if jobs:
                engine.run(fn, jobs, done)
        finally:
            ordered = [records[p["id"]] for p in points if p["id"] in records]
            write_csv(out / "runs.csv", plan, ordered)
            write_report(out, plan, ordered, missing=len(points) - len(ordered))
    return {"records": ordered, "ran": counts["done"], "kept": kept, "engine": engine.name,
            "points": len(points)}  # fmt: skip
