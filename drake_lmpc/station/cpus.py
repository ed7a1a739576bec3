"""The CPUs a real-time process runs on (Linux): the controller's loop on a core of its
own, the driver and the hub on the others, as a robot's control machine isolates its
control loop.

A loop that must answer every 1 ms status within the period loses periods whenever the
scheduler moves it, or puts another busy process beside it, on its core
(``benchmarks/realtime.py`` measures both ways, ``--no-pin``). ``drake-lmpc run --cpus``,
``driver-sim --cpus`` and ``lcm-hub --cpus`` take a list such as ``0``, ``1,3`` or ``2-3``.

On its core, a loop at the default (time-shared) policy still yields to every other task
that wakes there: kernel threads, e.g. a memory monitor that takes a millisecond now and
then (``benchmarks/jitter.py`` counts such gaps). ``--rt-priority N`` runs the process
under ``SCHED_FIFO`` at priority N, as libfranka's own loop runs; only with OpenBLAS on the
calling thread (``OPENBLAS_NUM_THREADS=1``): OpenBLAS's worker threads spin-wait for each
other, and beside a real-time thread on its CPU they never run (the loop hangs in its
first large solve).
"""

from __future__ import annotations

import os

__all__ = [
    "allowed_cpus",
    "check_realtime_blas",
    "machine_cpus",
    "parse_cpus",
    "pin_cpus",
    "scheduling",
    "set_realtime_priority",
]

_REALTIME = {getattr(os, "SCHED_FIFO", -1): "fifo", getattr(os, "SCHED_RR", -2): "rr"}


def _threads() -> list[int]:
    """The ids of this process's threads (``/proc/self/task``), or ``[0]``: the calling
    thread, where the system does not list them."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except (OSError, ValueError):
        return [0]


def _on_every_thread(set_one) -> None:
    """``set_one(tid)`` for each thread of this process (one that ended meanwhile skipped)."""
    for tid in _threads():
        try:
            set_one(tid)
        except OSError:  # the thread ended meanwhile
            pass


def allowed_cpus() -> list[int] | None:
    """The CPUs this process's threads may run on now, all of them together (None where
    the system does not say): a pinned loop whose helper threads may run elsewhere shows
    it."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpus = set(os.sched_getaffinity(0))
    for tid in _threads():
        try:
            cpus |= os.sched_getaffinity(tid)
        except OSError:  # the thread ended meanwhile
            pass
    return sorted(cpus)


def _ranges(cpus) -> str:
    """``[0, 1, 2, 5]`` as ``0-2,5``."""
    out, cpus = [], sorted(cpus)
    start = prev = cpus[0]
    for c in cpus[1:] + [None]:
        if c is not None and c == prev + 1:
            prev = c
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = c
    return ",".join(out)


def machine_cpus() -> list[int]:
    """The CPUs this machine has (a process may be moved to any of them)."""
    return list(range(os.cpu_count() or 1))


def parse_cpus(text: str, field: str = "--cpus") -> frozenset[int]:
    """The CPUs ``text`` names (``"0"``, ``"1,3"``, ``"2-3"``), each one this machine has;
    a ``ValueError`` names ``field`` and the machine's CPUs."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError(f"{field}: pinning to CPUs needs Linux (os.sched_setaffinity)")
    have = machine_cpus()
    cpus: set[int] = set()
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            first = last = -1
        if first < 0 or last < first:
            raise ValueError(f"{field} must be a list of CPUs such as 0, 1,3 or 2-3 (this "
                             f"machine has {_ranges(have)}), got {text!r}")  # fmt: skip
        cpus.update(range(first, last + 1))
    if not cpus <= set(have):
        raise ValueError(f"{field} must name CPUs this machine has ({_ranges(have)}), "
                         f"got {text!r}")  # fmt: skip
    return frozenset(cpus)


def pin_cpus(text: str, field: str = "--cpus") -> list[int]:
    """Run this process, every thread of it (the BLAS libraries' worker threads, started
    when numpy and scipy load, would otherwise stay free to run beside the driver), and
    the threads and processes it starts from now on, on the CPUs ``text`` names
    (:func:`parse_cpus`); returns them. CPUs that the machine has but this process may
    not use (a container's share) are refused with what it may use."""
    cpus = parse_cpus(text, field)
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as e:
        raise ValueError(f"{field}: this process may not run on {text!r} ({e.strerror}); "
                         f"it runs on {_ranges(allowed_cpus())}") from None  # fmt: skip
    _on_every_thread(lambda tid: os.sched_setaffinity(tid, cpus))
    return sorted(cpus)


def scheduling() -> str | None:
    """This process's scheduling policy: ``"fifo N"`` or ``"rr N"`` (real time at priority
    N), ``"other"`` (time-shared: the default, and batch or idle), None where the system
    does not say."""
    if not hasattr(os, "sched_getscheduler"):
        return None
    policy = os.sched_getscheduler(0)
    if policy in _REALTIME:
        return f"{_REALTIME[policy]} {os.sched_getparam(0).sched_priority}"
    return "other"


def _blas_on_one_thread() -> bool:
    """Whether OpenBLAS runs on the calling thread only: told so by its environment
    variables (read when numpy loads), or a process with no thread besides the main one."""
    for name in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"):
        if os.environ.get(name, "").strip():
            return os.environ[name].strip() == "1"
    return len(_threads()) == 1


_BLAS_HANG = (
    "OpenBLAS's worker threads spin-wait for each other, and beside a real-time thread on "
    "its CPU they never run: the loop would hang in its first large solve. Start the "
    "program with OPENBLAS_NUM_THREADS=1 in its environment"
)


def check_realtime_blas(what: str = "this process") -> None:
    """Refuse to go on under a real-time policy (``--rt-priority``, or ``chrt`` around the
    program) while OpenBLAS keeps worker threads (the module doc)."""
    policy = scheduling()
    if policy not in (None, "other") and not _blas_on_one_thread():
        raise RuntimeError(f"{what} runs under the real-time policy {policy!r}, and "
                           f"{_BLAS_HANG}.")  # fmt: skip


def set_realtime_priority(priority: int, field: str = "--rt-priority") -> str:
    """Run every thread of this process, and those it starts from now on, under
    ``SCHED_FIFO`` at ``priority`` (1 to the system's maximum, 99 on Linux); returns
    :func:`scheduling`. Refused, naming the fix, where OpenBLAS keeps worker threads or
    the process may not raise its priority."""
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError(f"{field}: real-time priorities need Linux (os.sched_setscheduler)")
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= top:
        raise ValueError(f"{field} must be an integer in [1, {top}], got {priority!r}")
    if not _blas_on_one_thread():
        raise ValueError(f"{field}: {_BLAS_HANG}.")
    param = os.sched_param(priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, param)
    except PermissionError:
        raise ValueError(
            f"{field}: this process may not run at a real-time priority (it needs "
            "CAP_SYS_NICE or a real-time priority limit: `ulimit -r`, or an rtprio line in "
            "/etc/security/limits.conf)"
        ) from None
    _on_every_thread(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, param))
    return scheduling()
