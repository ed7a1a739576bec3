"""What a sweep shows: ``runs.csv`` (a row a point), ``summary.md`` and a figure per axis.

Rows: ``point``, ``status``, one column per key the points set (axes, cases), ``seed``,
``aims_met``, every scalar metric (:func:`~drake_lmpc.sweep.flatten_metrics`, in the
order the runs first give them; one named like a column of the sweep's own, e.g. a
scenario's ``seed``, is written as ``metrics.NAME``), then ``wall_s``, ``attempts``,
``engine``, ``host``, ``run_dir`` (where the run's files are), ``error``. An aim metric
is a scenario's ``aims.NAME.value`` (its limit ``aims.NAME.aim``); ``sweep_<KEY>.png``
draws each against axis ``KEY``: the median over the seeds as a line, each seed as a dot,
one line for each combination of the other axes' values.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["aim_names", "axis_figure", "write_csv", "write_report"]

_HEAD = ("point", "status")
_TAIL = ("wall_s", "attempts", "engine", "host", "run_dir", "error")


def _text(v) -> str:
    return json.dumps(v) if isinstance(v, (list, dict)) else str(v)


def _own(plan) -> tuple:
    return (*_HEAD, *plan.keys, "seed", "aims_met", *_TAIL)


def _column(plan, metric: str) -> str:
    return f"metrics.{metric}" if metric in _own(plan) else metric


def columns(plan, records: list) -> list:
    """The header of ``runs.csv``."""
    metrics: dict = {}
    for r in records:
        for k in r["metrics"]:
            metrics.setdefault(_column(plan, k), None)
    own = _own(plan)
    return [*own[: -len(_TAIL)], *metrics, *_TAIL]


def write_csv(path: Path, plan, records: list) -> None:
    """``runs.csv`` of ``records`` (in one rename)."""
    cols = columns(plan, records)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in records:
            row = {"point": r["id"], "status": r["status"], "seed": r["seed"],
                   "aims_met": r["metrics"].get("aims.all_met", ""),
                   **{k: _text(r["values"].get(k, "")) for k in plan.keys},
                   **{_column(plan, k): v for k, v in r["metrics"].items()},
                   "wall_s": r["wall_s"], "attempts": r["attempts"],
                   "engine": r["engine"], "host": r.get("host"), "run_dir": r.get("run_dir"),
                   "error": r["error"] or ""}  # fmt: skip
            w.writerow({k: "" if v is None else v for k, v in row.items()})
    os.replace(tmp, path)


def aim_names(records: list) -> list:
    """The aims the runs report (``aims.NAME.value``), in first-seen order."""
    names: dict = {}
    for r in records:
        for k in r["metrics"]:
            if k.startswith("aims.") and k.endswith(".value"):
                names.setdefault(k[len("aims."): -len(".value")], None)
    return list(names)


def _number(v) -> float:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return math.nan


def axis_figure(path: Path, plan, records: list, key: str) -> bool:
    """``sweep_<key>.png``: every aim metric against axis ``key``; False (nothing drawn)
    when no finished run reports an aim."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = [r for r in records if r["status"] == "ok"]
    aims = aim_names(ok)
    if not aims:
        return False
    axis = next(a for a in plan.axes if a.key == key)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in axis.values)
    xs = [float(v) for v in axis.values] if numeric else list(range(len(axis.values)))
    x_of = {_text(v): x for v, x in zip(axis.values, xs, strict=True)}
    others = [a.key for a in plan.axes if a.key != key]
    lines = sorted({tuple(_text(r["values"][k]) for k in others) for r in ok})
    cols = min(len(aims), 3)
    rows = math.ceil(len(aims) / cols)
    fig = Figure(figsize=(4.6 * cols, 3.4 * rows))  # no layout engine: 3x faster here
    FigureCanvasAgg(fig)
    ax = fig.subplots(rows, cols, squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.9, wspace=0.25,
                        hspace=0.45)  # fmt: skip
    for i, name in enumerate(aims):
        a = ax[i // cols, i % cols]
        for c, line in enumerate(lines):
            mine = [r for r in ok if tuple(_text(r["values"][k]) for k in others) == line]
            label = ", ".join(f"{k}={v}" for k, v in zip(others, line, strict=True)) or None
            pts = [(x_of[_text(r["values"][key])], _number(r["metrics"].get(f"aims.{name}.value")))
                   for r in mine]  # fmt: skip
            pts = [(x, y) for x, y in pts if not math.isnan(y)]
            if not pts:
                continue
            px, py = np.array(pts).T
            a.scatter(px, py, s=12, color=f"C{c}", alpha=0.5)
            mx = sorted(set(px))
            a.plot(mx, [np.median(py[px == x]) for x in mx], "-o", color=f"C{c}", ms=4,
                   label=label)  # fmt: skip
        limits = [r["metrics"].get(f"aims.{name}.aim") for r in ok]
        limit = next((v for v in limits if isinstance(v, (int, float))), None)
        if limit is not None:
            a.axhline(limit, color="k", ls="--", lw=0.8, label="aim")
        a.set_title(name, fontsize=9)
        a.set_xlabel(key)
        if not numeric:
            a.set_xticks(xs, [_text(v) for v in axis.values])
        elif len(xs) <= 12:
            a.set_xticks(xs)
    for j in range(len(aims), rows * cols):
        ax[j // cols, j % cols].set_visible(False)
    handles, labels = ax[0, 0].get_legend_handles_labels()
    if labels:
        ax[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{plan.scenario}: aims against {key} (median of {plan.seeds} seed(s); dots: "
                 "each run)")  # fmt: skip
    fig.savefig(path, dpi=100)
    return True


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return _text(v)


def write_report(out: Path, plan, records: list, missing: int = 0) -> list:
    """``summary.md`` and the axis figures into ``out``; the figure files written."""
    figures = []
    for a in plan.axes:
        path = out / f"sweep_{a.key}.png"
        if axis_figure(path, plan, records, a.key):
            figures.append(path.name)
    ok = [r for r in records if r["status"] == "ok"]
    failed = [r for r in records if r["status"] != "ok"]
    aims = aim_names(ok)
    lines = [
        f"# Sweep of {plan.scenario}",
        "",
        f"- base configuration: {plan.config_file or 'the scenario defaults'}"
        + (f" ({json.dumps(plan.base)})" if plan.base else ""),
        f"- duration: {'the whole scenario' if plan.duration is None else f'{plan.duration:g} s'}"
        f"; seeds: {plan.seeds}",
        f"- points: {len(records) + missing}: {len(ok)} ok, {len(failed)} failed"
        + (f", {missing} not run (interrupted)" if missing else ""),
        "",
        "| axis | values |",
        "|---|---|",
        *(f"| `{a.key}` | {', '.join(_text(v) for v in a.values)} |" for a in plan.axes),
        "",
    ]
    if aims:
        lines += ["## Aims over the finished runs", "",
                  "| aim | limit | met | median | worst |", "|---|---|---|---|---|"]  # fmt: skip
        for name in aims:
            vals = [_number(r["metrics"].get(f"aims.{name}.value")) for r in ok]
            vals = [v for v in vals if not math.isnan(v)]
            met = sum(r["metrics"].get(f"aims.{name}.met") is True for r in ok)
            limit = next((r["metrics"].get(f"aims.{name}.aim") for r in ok), None)
            worst = max(vals) if vals else None
            med = float(np.median(vals)) if vals else None
            lines.append(f"| {name} | {_fmt(limit)} | {met}/{len(ok)} | {_fmt(med)} | "
                         f"{_fmt(worst)} |")  # fmt: skip
        lines.append("")
        for a in plan.axes:
            lines += [f"## By `{a.key}`", "", "| value | runs | all aims met | "
                      + " | ".join(f"{n} (median)" for n in aims) + " |",
                      "|---" * (3 + len(aims)) + "|"]  # fmt: skip
            for v in a.values:
                mine = [r for r in ok if _text(r["values"][a.key]) == _text(v)]
                meds = []
                for n in aims:
                    vals = [_number(r["metrics"].get(f"aims.{n}.value")) for r in mine]
                    vals = [x for x in vals if not math.isnan(x)]
                    meds.append(_fmt(float(np.median(vals))) if vals else "-")
                met = sum(r["metrics"].get("aims.all_met") is True for r in mine)
                lines.append(f"| {_text(v)} | {len(mine)} | {met} | " + " | ".join(meds) + " |")
            lines.append("")
            if f"sweep_{a.key}.png" in figures:
                lines += [f"![aims against {a.key}](sweep_{a.key}.png)", ""]
    if failed:
        lines += ["## Failed runs", "", "| point | values | seed | error |", "|---|---|---|---|"]
        for r in failed:
            values = ", ".join(f"{k}={_text(v)}" for k, v in r["values"].items())
            error = (r["error"] or "").replace("|", "\\|").replace("\n", " ")
            lines.append(f"| {r['id']} | {values} | {r['seed']} | {error} |")
        lines.append("")
    (out / "summary.md").write_text("\n".join(lines))
    return figures
