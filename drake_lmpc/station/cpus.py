"""The CPUs a real-time process runs on (Linux): the controller's loop on a core of its
own, the driver and the hub on the others, as a robot's control machine isolates its
control loop.

A loop that must answer every 1 ms status within the period loses periods whenever the
scheduler moves it, or puts another busy process beside it, on its core
(``benchmarks/realtime.py`` measures both ways, ``--no-pin``). ``drake-lmpc run --cpus``,
``driver-sim --cpus`` and ``lcm-hub --cpus`` take a list such as ``0``, ``1,3`` or ``2-3``.
"""

from __future__ import annotations

import os

__all__ = ["allowed_cpus", "machine_cpus", "parse_cpus", "pin_cpus"]


def _threads() -> list[int]:
    """The ids of this process's threads (``/proc/self/task``), or ``[0]``: the calling
    thread, where the system does not list them."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except (OSError, ValueError):
        return [0]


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
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # the thread ended meanwhile
            pass
    return sorted(cpus)
