"""The Python examples in README.md run as written and do what the text says."""

import re
from pathlib import Path

import numpy as np

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def _block(marker: str) -> str:
    found = [b for b in BLOCKS if marker in b]
    assert len(found) == 1, f"expected one README python block using {marker}"
    return found[0]


def test_cascade_example_reaches_its_target():
    scope: dict = {}
    exec(_block("simulate(build_cascade()"), scope)
    lin, ang = scope["log"].target_error()
    assert lin[-1] < 2e-3 and ang[-1] < 0.01


def test_meshcat_example_writes_a_replay_that_holds_the_scene(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(_block("write_replay"), scope)
    page = (tmp_path / "replay.html").read_text()
    assert "<html" in page.lower() and len(page) > 100_000  # the meshes and the recording
    assert scope["m"].HasPath("/drake_lmpc/horizon/line")
    assert scope["m"].HasPath("/drake_lmpc/twist_polytope")
    lin, _ = scope["log"].target_error()
    assert lin[-1] < lin[0]  # it moved towards the target


def test_mpc_example_plans_a_valid_horizon():
    scope: dict = {}
    exec(_block("AccelerationMPC"), scope)
    horizon = scope["horizon"]
    assert horizon.ok
    assert np.isfinite(scope["X_t"].GetAsMatrix4()).all()
    assert np.linalg.norm(scope["v_t"]) > 0
