"""The ``drake-lmpc`` command line: list, run (every scenario, briefly), graph, bench and
YAML scenario configurations, through the CLI entry point ``main``."""

import dataclasses
import json
import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from conftest import have, needs

from drake_lmpc.cli import STUDIES, main

ROOT = Path(__file__).resolve().parent.parent

# every scenario of the issue; the list is spelled out so a dropped one fails the tests
SCENARIOS = (
    "moving-target",
    "velocity-modulation",
    "joint-bounds",
    "joint-velocity-modulation",
    "back-and-forth",
    "velocity-cascade",
    "position-mpc-polytopes",
    "interactive",
)
# the blocks each scenario's diagram must show (the ch. 3 cascade tracks with the IK)
CH4_BLOCKS = ("TangentSpaceMPC", "TSIDController", "WorkspaceAnalyzer")
CH3_BLOCKS = ("TangentSpaceMPC", "DiffIKController", "WorkspaceAnalyzer")
# figures each run must leave (the live session has no thesis figure)
FIGURES = {
    "moving-target": {"fig_4_5.png", "fig_4_5_static.png"},
    "velocity-modulation": {"fig_3_9.png"},
    "joint-bounds": {"fig_5_11_motionless.png", "fig_5_12_joint_bounds.png"},
    "joint-velocity-modulation": {
        "fig_5_13_translation.png",
        "fig_5_14_reorientation.png",
        "fig_5_16_moving_target.png",
    },
    "back-and-forth": {
        "fig_5_13_back_and_forth_translation.png",
        "fig_5_13_back_and_forth_reorientation.png",
    },
    "velocity-cascade": {"fig_3_velocity_cascade.png"},
    "position-mpc-polytopes": {"fig_5_5.png", "fig_5_6.png", "fig_5_7.png"},
    "interactive": {"fig_interactive.png"},
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# how many diagrams each run simulates (variants and parts are diagrams of their own)
SIMULATED_DIAGRAMS = {
    "moving-target": 1,
    "velocity-modulation": 1,
    "joint-bounds": 3,
    "joint-velocity-modulation": 3,
    "back-and-forth": 2,
    "velocity-cascade": 1,
    "position-mpc-polytopes": 0,
    "interactive": 1,
}


def _svg_text(path: Path) -> str:
    """The text of an SVG file, after checking it parses as an <svg> document."""
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg"), root.tag
    return " ".join(t for t in root.itertext())


def test_list_names_every_scenario_with_its_thesis_figure(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    studies = [line.split()[1] for line in lines if line.startswith("study ")]
    assert studies == list(STUDIES)
    assert "Table 5.6" in lines[-len(STUDIES) + studies.index("smooth-stopping")]
    lines = [line for line in lines if not line.startswith("study ")]
    names = [line.split()[0] for line in lines]
    assert names == list(SCENARIOS)
    by_name = dict(zip(names, lines, strict=True))
    assert "Fig 4.5" in by_name["moving-target"]
    assert "Fig 3.9" in by_name["velocity-modulation"]
    assert "Fig 5.13" in by_name["back-and-forth"]
    assert "Figs 5.5-5.7" in by_name["position-mpc-polytopes"]
    for line in lines:
        assert len(line.split()) > 3  # a description, not just the name


def test_every_listed_study_is_a_command_with_its_reference(capsys):
    with pytest.raises(SystemExit) as e:
        main(["study", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for name, (_, reference) in STUDIES.items():
        assert name in text and reference in text, name


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_runs_briefly_and_leaves_its_results(name, tmp_path, capsys):
    out = tmp_path / name
    args = ["run", name, "--duration", "0.2" if name == "moving-target" else "0.3"]
    if name == "interactive":
        args += ["--realtime", "0"]  # as fast as possible; the sliders stay at their defaults
    assert main([*args, "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert str(out) in stdout  # says where the results went
    files = {p.name for p in out.iterdir()}
    assert {"metrics.json", "replay.html"} <= files
    assert FIGURES[name] <= files
    for png in FIGURES[name]:
        assert (out / png).read_bytes()[:8] == PNG_MAGIC
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["scenario"] == name
    assert set(metrics["run"]["files"]) == files
    # one graph per diagram the run simulated (a .dot and a warning without Graphviz)
    graphs = [g["file"] for g in metrics["run"]["diagrams"]]
    suffix = ".svg" if have("dot") else ".dot"
    assert graphs == [f"diagram{'' if k == 0 else f'_{k + 1}'}{suffix}" for k in range(len(graphs))]
    assert set(graphs) <= files
    assert len(graphs) == SIMULATED_DIAGRAMS[name]
    if name == "position-mpc-polytopes":
        return  # one horizon solved outside a Diagram: nothing to draw
    assert metrics["duration_s"] == pytest.approx(0.2 if name == "moving-target" else 0.3)
    for graph in graphs:
        text = _svg_text(out / graph) if suffix == ".svg" else (out / graph).read_text()
        for block in CH3_BLOCKS if name == "velocity-cascade" else CH4_BLOCKS:
            assert block in text
    html = (out / "replay.html").read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert "meshcat" in html.lower()


def test_run_keeps_the_existing_scenario_options(tmp_path):
    out = tmp_path / "grip"
    args = ["run", "moving-target", "--duration", "0.1", "--hold", "grip", "--seed", "4"]
    assert main([*args, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["seed"] == 4
    assert m["scenario"]["hold_model"] == "grip"
    assert m["run"]["options"] == {"seed": 4, "hold": "grip"}


def test_realtime_paces_the_simulation(tmp_path):
    out = tmp_path / "paced"
    assert (
        main(
            ["run", "velocity-cascade", "--duration", "0.4", "--realtime", "0.5"]
            + ["--out", str(out)]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    # 0.4 s simulated at half real time take at least 0.8 s of wall time
    assert m["realtime_factor"] <= 0.52
    assert m["run"]["realtime"] == 0.5


def test_meshcat_flag_prints_the_live_url_and_still_writes_the_replay(tmp_path, capsys):
    out = tmp_path / "live"
    args = ["run", "velocity-cascade", "--duration", "0.1", "--meshcat", "--out", str(out)]
    assert main(args) == 0  # stdin is not a terminal: it does not wait for the viewer
    stdout = capsys.readouterr().out
    assert "Meshcat: http://" in stdout
    assert (out / "replay.html").stat().st_size > 0


# --------------------------------------------------------------------------- graph


@needs("dot")
def test_graph_svg_is_valid_and_names_the_three_blocks(tmp_path, capsys):
    out = tmp_path / "cascade.svg"
    assert main(["graph", "joint-bounds", "--format", "svg", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    text = _svg_text(out)
    for block in CH4_BLOCKS:
        assert block in text


def test_graph_dot_writes_the_graphviz_text(tmp_path):
    out = tmp_path / "cascade.dot"
    assert main(["graph", "velocity-cascade", "--format", "dot", "--out", str(out)]) == 0
    text = out.read_text()
    assert text.lstrip().startswith("digraph")
    for block in CH3_BLOCKS:
        assert block in text


@needs("dot")
def test_graph_png_is_an_image(tmp_path):
    out = tmp_path / "cascade.png"
    assert main(["graph", "moving-target", "--format", "png", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


# --------------------------------------------------------------------------- config


def _yaml(tmp_path, text: str) -> Path:
    p = tmp_path / "scenario.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("scenario", "text", "expected"),
    [
        # unknown key: named, with the allowed ones
        ("back-and-forth", "hold_s: 1.0\nholds: 2\n", ["'holds'", "allowed keys", "hold_s"]),
        # wrong type: the key and the expected type
        ("back-and-forth", "hold_s: long\n", ["hold_s", "expected a number"]),
        ("moving-target", "operator_harmonics: 2.5\n", ["operator_harmonics", "integer"]),
        ("velocity-cascade", "targets: 3\n", ["targets", "sequence"]),
        ("back-and-forth", "capacity_sets: 3\n", ["capacity_sets", "boolean"]),
        # wrong shape
        ("moving-target", "static_position: [0.4, 0.1]\n", ["static_position", "3 elements"]),
        # out of range: the key and the range, from the dataclass's own check
        ("back-and-forth", "hold_s: -1\n", ["hold_s", "> 0"]),
        ("joint-bounds", "R_q_low: 1.5\n", ["R_q_low", "[0, 1]"]),
        ("velocity-cascade", "mpc_period_s: 0.5\n", ["mpc_period_s", "[0.001, 0.1]"]),
        ("moving-target", "hold_model: squeeze\n", ["hold_model", "force", "grip"]),
        ("joint-velocity-modulation", "factors: [1.0, 2.0]\n", ["factors", "[0, 1]"]),
        # the robot: a preset by name, its fields by dotted key, each checked
        ("moving-target", "realism: space\n", ["realism", "ideal", "lab", "'space'"]),
        ("moving-target", "realism.payload_kg: 5\n", ["realism.payload_kg", "[0.0, 3.0] kg"]),
        ("moving-target", "realism.mass: 1\n", ["realism.mass", "unknown key", "payload_kg"]),
        ("moving-target", "realism: {preset: lab, seed: -1}\n", ["realism.seed", ">= 0"]),
        ("moving-target", "observer: maybe\n", ["observer", "boolean"]),
        # the controller's tuning: keys of its MpcConfig / TsidConfig, checked by them
        ("moving-target", "mpc.horizon: 3\n", ["mpc.horizon", "unknown key", "horizon_steps"]),
        ("moving-target", "mpc.horizon_steps: 0\n", ["mpc.horizon_steps", "integer >= 1"]),
        ("moving-target", "mpc: {weights: {pose: [1, 2]}}\n", ["mpc.weights.pose", "6-vector"]),
        ("moving-target", "tsid.gains.kp: fast\n", ["tsid.gains.kp", "expected a number"]),
        ("moving-target", "tsid: 3\n", ["tsid", "mapping of TsidConfig fields"]),
        ("velocity-cascade", "tsid.gains.kp: 100\n", ["tsid", "chapter-3 cascade has no TSID"]),
        # not a mapping at all
        ("back-and-forth", "- 1\n- 2\n", ["expected a mapping"]),
    ],
)
def test_a_bad_config_is_refused_by_name(scenario, text, expected, tmp_path, capsys):
    cfg = _yaml(tmp_path, text)
    out = tmp_path / "out"
    status = main(["run", scenario, "--config", str(cfg), "--out", str(out)])
    assert status != 0
    err = capsys.readouterr().err
    for word in expected:
        assert word in err, err
    assert not (out / "metrics.json").exists()  # refused before anything ran


def test_a_bad_config_exits_non_zero_from_the_console(tmp_path):
    cfg = _yaml(tmp_path, "hold_s: 0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "drake_lmpc.cli", "graph", "back-and-forth", "--config", str(cfg)]
        + ["--out", str(tmp_path / "g.svg")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "hold_s must be finite and > 0" in proc.stderr


def test_a_valid_config_changes_the_run(tmp_path):
    cfg = _yaml(
        tmp_path,
        "# two targets, 0.2 s each, re-planned at 100 Hz\n"
        "targets:\n"
        "  - [[0.45, 0.15, 0.35], [0.2, 0.0, 0.3]]\n"
        "  - [[0.45, -0.15, 0.35], [-0.2, 0.0, -0.3]]\n"
        "hold_s: 0.2\n"
        "mpc_period_s: 0.01\n",
    )
    out = tmp_path / "configured"
    assert main(["run", "velocity-cascade", "--config", str(cfg), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"]["hold_s"] == 0.2
    assert len(m["scenario"]["targets"]) == 2
    assert m["config"]["mpc_period_s"] == 0.01  # it reached the cascade
    assert m["duration_s"] == pytest.approx(0.4)  # 2 targets x 0.2 s
    assert [r["target"] for r in m["requests"]] == ["0", "1"]
    assert m["run"]["config_file"] == str(cfg.resolve())


def test_the_controllers_tuning_reaches_the_run_and_its_record(tmp_path):
    cfg = _yaml(tmp_path, "mpc.horizon_steps: 3\nmpc:\n  v_max: 0.1\ntsid:\n  gains.kp: 120.0\n")
    out = tmp_path / "tuned"
    assert main(["run", "moving-target", "--duration", "0.2", "--config", str(cfg),
                 "--out", str(out)]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["mpc"]["horizon_steps"] == 3
    assert m["config"]["mpc"]["v_max"] == [0.1] * 6
    assert m["config"]["tsid"]["kp"] == [120.0] * 6
    assert m["config"]["mpc"]["limits_source"] == "Table 4.2, v_max changed by the configuration"
    assert m["config"]["tsid"]["gains_source"] == "Table 4.1, gains.kp changed by the configuration"
    assert m["run"]["scenario_config"]["mpc"]["items"] == [["v_max", 0.1], ["horizon_steps", 3]]


# --------------------------------------------------------------------------- results


def _quick_run(out, *extra):
    return main(["run", "velocity-cascade", "--duration", "0.1", *extra, "--out", str(out)])


def test_an_unwritable_out_is_refused_before_anything_runs(tmp_path, capsys, monkeypatch):
    """(permission bits do not stop root, who runs CI: the access check's answer is forced)"""
    import drake_lmpc.results as results

    monkeypatch.setattr(results.os, "access", lambda path, mode: False)
    started = []
    monkeypatch.setattr("drake_lmpc.viz.make_meshcat", lambda: started.append(1))
    assert _quick_run(tmp_path / "run") == 2
    assert "not writable" in capsys.readouterr().err
    assert not started  # refused before the run began


def test_another_scenarios_run_is_never_mixed_or_overwritten(tmp_path, capsys):
    out = tmp_path / "shared"
    assert _quick_run(out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    status = main(["run", "moving-target", "--duration", "0.1", "--out", str(out)])
    assert status == 2
    assert "holds a run of 'velocity-cascade'" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # the same scenario replaces its own run, as a whole
    (out / "stale.png").write_bytes(b"x")
    assert _quick_run(out) == 0
    assert not (out / "stale.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_a_folder_of_other_files_is_refused(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert _quick_run(out) == 2
    assert "not a drake-lmpc run" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me"


def test_an_interrupt_while_writing_keeps_the_previous_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert _quick_run(out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("drake_lmpc.viz.write_replay", interrupted)
    assert _quick_run(out) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_the_exit_status_says_whether_the_aims_were_met(tmp_path, monkeypatch):
    from drake_lmpc import runner
    from drake_lmpc.cli import EXIT_CODES

    real = runner.SCENARIOS["velocity-cascade"].run

    def missing(out, s, duration, progress, meshcat, realtime, options):
        metrics = real(out, s, duration, progress, meshcat, realtime, options)
        metrics["aims"] = {"final_error_mm": {"met": False}}
        (Path(out) / "metrics.json").write_text(json.dumps(metrics, default=str))
        return metrics

    spec = runner.SCENARIOS["velocity-cascade"]
    monkeypatch.setitem(
        runner.SCENARIOS, "velocity-cascade", dataclasses.replace(spec, run=missing)
    )
    cfg = _yaml(tmp_path, "hold_s: 0.05\n")
    args = ["run", "velocity-cascade", "--config", str(cfg)]
    assert main([*args, "--out", str(tmp_path / "a")]) == EXIT_CODES["aims_missed"] == 1
    # cut short by --duration, its aims are not judged
    assert main([*args, "--duration", "0.05", "--out", str(tmp_path / "b")]) == 0


@pytest.mark.parametrize(
    "text, expected",
    [("", "empty"), ("# nothing but a comment\n", "empty"), ("hold_s: 1\nhold_s: 2\n", "twice")],
)
def test_an_empty_or_duplicate_key_config_is_refused(text, expected, tmp_path, capsys):
    cfg = _yaml(tmp_path, text)
    out = tmp_path / "out"
    assert main(["run", "velocity-cascade", "--config", str(cfg), "--out", str(out)]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------- bench


def test_bench_lists_the_benchmarks(capsys):
    assert main(["bench"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()[:3]]
    assert names == ["mpc_solve", "closed_loop", "polytopes"]


def test_bench_runs_a_benchmark_with_given_arguments():
    proc = subprocess.run(
        [sys.executable, "-m", "drake_lmpc.cli", "bench", "polytopes", "--", "--calls", "20"],
        capture_output=True,
        text=True,
        timeout=300,
        # from the root of a clone, as a user runs it (with a non-editable install the
        # package is in site-packages and benchmarks/ is only in the clone)
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert "polytopes.py --calls 20" in proc.stderr
    assert "zonotope_hrep, 20 calls per cell" in proc.stdout
    assert "6x7 (J)" in proc.stdout


# --------------------------------------------------------------------------- diagrams/


DIAGRAM_SCRIPTS = (
    "velocity_modulation",
    "moving_target",
    "joint_bounds",
    "joint_velocity_modulation",
    "position_mpc_polytopes",
    "me2_horizon",
    "back_and_forth",
    "velocity_cascade",
)


@pytest.mark.parametrize("name", DIAGRAM_SCRIPTS)
def test_each_experiment_script_names_its_thesis_figure(name):
    import ast
    import re

    path = ROOT / "diagrams" / f"{name}.py"
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc and re.search(r"(Figs?|Table) \d\.\d+", doc), doc
    assert f"python diagrams/{name}.py" in doc  # how to run it


@pytest.mark.parametrize("name", DIAGRAM_SCRIPTS)
def test_each_experiment_script_is_its_cli_command(name):
    """``python diagrams/NAME.py`` is ``drake-lmpc run|study …`` (the one registry): its
    help is the command's, with the command's options."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "diagrams" / f"{name}.py"), "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"usage: drake-lmpc (run|study) [a-z0-9-]+ ", proc.stdout), proc.stdout
    assert "--out" in proc.stdout


def test_an_experiment_script_runs_like_the_command(tmp_path):
    out = tmp_path / "script"
    script = ROOT / "diagrams" / "joint_bounds.py"
    argv = [sys.executable, str(script), "--duration", "0.3", "--out", str(out)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["scenario"] == "joint-bounds"
    assert metrics["duration_s"] == pytest.approx(0.3)


@pytest.mark.parametrize("bad", [0, -1.0, math.inf, math.nan, "2", True, None])
def test_require_positive_names_the_field_and_the_range(bad):
    from dataclasses import dataclass

    from drake_lmpc.config import require_positive

    @dataclass
    class Fields:
        a: object = 1.0
        b: object = 2

    require_positive(Fields(a=np.float64(0.5), b=3), "a", "b")  # numbers > 0 pass
    with pytest.raises(ValueError, match=r"^b must be finite and > 0, got "):
        require_positive(Fields(b=bad), "a", "b")


def test_a_run_collects_the_diagrams_it_simulated_once_each_in_order():
    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.robot import HOME_Q, PandaKinematics
    from drake_lmpc.runs import simulate, simulated_diagrams

    target = PandaKinematics().ee_pose(HOME_Q)
    a, b = build_cascade(), build_cascade()
    with simulated_diagrams() as seen:
        for d in (a, b, a):
            simulate(d, 0.002, target, horizons="none")
        assert len(seen) == 2 and seen[0] is a and seen[1] is b
    with simulated_diagrams() as inner:
        pass
    assert inner == [] and len(seen) == 2  # each block its own list, closed on exit
