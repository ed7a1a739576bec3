"""Meshcat scene, replay page, live server and sliders, with real Drake, Meshcat and Chromium."""

import base64
import json
import os
import re
import select
import shutil
import subprocess
import time
import urllib.request

import numpy as np
import pytest
from conftest import needs
from matplotlib.image import imread
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from drake_lmpc import interactive, viz
from drake_lmpc.diagram import CascadeConfig, build_cascade, build_velocity_cascade
from drake_lmpc.mpc import MpcConfig, Polyhedron
from drake_lmpc.robot import HOME_Q, PandaKinematics
from drake_lmpc.runs import simulate
from drake_lmpc.workspace import HumanVelocityModulation, ReachableSet, TwistCapacity

CHROMIUM = shutil.which("chromium")
HUMAN = np.array([0.9, 0.5, 0.6])


@pytest.fixture(scope="module")
def home():
    return PandaKinematics().ee_pose(HOME_Q)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, home):
    """A 0.3 s cascade run with every drawn source active, recorded into replay.html."""
    meshcat = viz.make_meshcat()
    sources = (TwistCapacity(), ReachableSet(), HumanVelocityModulation(d_m=0.25, d_M=0.8))
    diagram = build_cascade(CascadeConfig(workspace_sources=sources), meshcat=meshcat)
    target = home.multiply(RigidTransform(RollPitchYaw(0.3, -0.2, 0.3), [0.15, 0.2, -0.15]))
    viz.start_recording(meshcat)
    log = simulate(diagram, 0.3, target, humans=HUMAN)
    path = viz.write_replay(meshcat, tmp_path_factory.mktemp("replay") / "replay.html")
    return meshcat, diagram, log, path


def _commands(html: str) -> list[bytes]:
    """The msgpack commands the static page replays (base64 data URLs)."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [base64.b64decode(b) for b in blobs]


def test_scene_paths_exist_after_a_run(recorded):
    meshcat, diagram, log, _ = recorded
    root = viz.ROOT
    for path in (
        "table/top_visual",
        "target",
        "target/brick/visual",
        "humans/h0/proxy/torso_visual",
        "horizon/line",
        "horizon/knot_0",
        "humans/h0/body",
        "humans/h0/d_m",
        "humans/h0/d_M",
        "twist_polytope",
        "reachable_set",
    ):
        assert meshcat.HasPath(f"{root}/{path}"), path
    scene = diagram.GetSubsystemByName("MeshcatScene")
    # initialisation + every 40 ms of 0.3 s: each drawing of the re-planned horizon is one
    # version of the line; the polytope shapes are recomputed at t = 0 and 0.2 s
    assert scene.publish_count == 1 + 8
    assert meshcat.HasPath(f"{root}/horizon/line/v7")
    for name in ("twist_polytope", "reachable_set"):
        assert meshcat.HasPath(f"{root}/{name}/v1")
        assert not meshcat.HasPath(f"{root}/{name}/v2")
    assert len(log.horizons) > 8


def test_the_velocity_cascade_draws_its_scene_too(home):
    meshcat = viz.make_meshcat()
    diagram = build_velocity_cascade(meshcat=meshcat)
    target = home.multiply(RigidTransform([0.0, 0.1, 0.0]))
    log = simulate(diagram, 0.05, target)
    scene = diagram.GetSubsystemByName("MeshcatScene")
    assert scene.publish_count == 1 + 2  # t = 0 (initialisation and periodic), 0.04
    for path in ("target", "horizon/line", "horizon/knot_15", "humans/h0/d_M"):
        assert meshcat.HasPath(f"{viz.ROOT}/{path}"), path
    # no capacity source configured: nothing drawn there
    assert not meshcat.HasPath(f"{viz.ROOT}/twist_polytope")
    assert len(log.horizons) >= 2


def test_replay_page_is_self_contained_and_holds_the_animation(recorded):
    *_, path = recorded
    html = path.read_text(encoding="utf-8")
    # no script fetched from a server: three.js and meshcat are inline
    assert not re.search(r"<script[^>]*\bsrc=", html)
    commands = _commands(html)
    animation = [c for c in commands if b"set_animation" in c]
    assert len(animation) == 1
    for needle in (
        b"/drake_lmpc/target",
        b"/drake_lmpc/humans/h0",
        b"/drake_lmpc/horizon/line/v",
        b"/drake_lmpc/twist_polytope/v",
        b"/drake_lmpc/reachable_set/v",
        b"/drake_lmpc/horizon/knot_0",
        b"visible",
    ):
        assert needle in animation[0], needle
    # the geometry itself: a triangle mesh for each drawn polytope
    assert any(b"/drake_lmpc/reachable_set/v0" in c and b"set_object" in c for c in commands)
    assert any(b"set_target" in c for c in commands)  # the default camera target


class _DevTools:
    """Headless Chromium driven over ``--remote-debugging-pipe`` (fds 3 and 4, JSON
    messages separated by NUL bytes): stdlib only, no browser-automation package."""

    def __init__(self, profile):
        to_r, self._to = os.pipe()
        self._from, from_w = os.pipe()

        def child():  # the pipe ends at fds 3 and 4, inheritable
            a, b = os.dup(to_r), os.dup(from_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        cmd = [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--use-gl=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-gpu",
            "--disable-background-networking",
            "--hide-scrollbars",
            f"--user-data-dir={profile}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            cmd,
            preexec_fn=child,
            close_fds=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_r)
        os.close(from_w)
        self._buf, self._id = b"", 0

    def call(self, method, session=None, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._to, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            ready, _, _ = select.select([self._from], [], [], 60)
            chunk = os.read(self._from, 1 << 20) if ready else b""
            if not chunk:
                raise RuntimeError(f"{method}: no answer from chromium")
            self._buf += chunk

    def close(self):
        try:
            self.call("Browser.close")
        except RuntimeError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to)
        os.close(self._from)


def _screenshot(html_path, png_path, ready="true", settle=1.5):
    """An 800×600 PNG of the page, taken ``settle`` s after the JavaScript ``ready`` holds.

    ``--screenshot`` alone fires at the load event, before Meshcat has applied the
    page's commands (a half-drawn scene); with ``--virtual-time-budget`` Chromium 156
    stalled in about one run in three once the replay's animation played. Driving it
    over DevTools lets the test wait for the scene itself."""
    browser = _DevTools(png_path.parent / f"profile-{png_path.stem}")
    try:
        page = browser.call("Target.createTarget", url="about:blank")["targetId"]
        s = browser.call("Target.attachToTarget", targetId=page, flatten=True)["sessionId"]
        browser.call(
            "Emulation.setDeviceMetricsOverride",
            s,
            width=800,
            height=600,
            deviceScaleFactor=1,
            mobile=False,
        )
        browser.call("Page.navigate", s, url=html_path.as_uri())
        condition = (
            f"document.readyState === 'complete' && typeof viewer !== 'undefined' && ({ready})"
        )
        deadline = time.monotonic() + 60
        while not browser.call("Runtime.evaluate", s, expression=condition)["result"].get("value"):
            assert time.monotonic() < deadline, f"the page never satisfied {ready!r}"
            time.sleep(0.2)
        time.sleep(settle)
        png = browser.call("Page.captureScreenshot", s, format="png")["data"]
    finally:
        browser.close()
    png_path.write_bytes(base64.b64decode(png))
    return imread(png_path)[..., :3]


@needs("chromium")
def test_replay_renders_in_headless_chromium(recorded, tmp_path):
    *_, path = recorded
    empty = tmp_path / "empty.html"
    empty.write_text(viz.make_meshcat().StaticHtml(), encoding="utf-8")
    # the animation is among the last commands of the page: wait until it is loaded
    shot = _screenshot(path, tmp_path / "replay.png", ready="viewer.animator.actions.length > 0")
    blank = _screenshot(empty, tmp_path / "empty.png")
    assert shot.shape == blank.shape == (600, 800, 3)
    differs = np.abs(shot - blank).max(axis=2) > 0.05
    # robot, shells and polytopes seen from the default camera cover much of the view
    assert differs.mean() > 0.2
    # and the centre of the view is not the background any more
    assert differs[150:450, 200:600].mean() > 0.3
    # Meshcat's own page is grey; the coloured pixels are the scene's (polytopes, shells,
    # human, triads): measured 8 % against 0.05 % for the empty page
    saturation = shot.max(axis=2) - shot.min(axis=2)
    assert (saturation > 0.15).mean() > 0.03
    assert ((blank.max(axis=2) - blank.min(axis=2)) > 0.15).mean() < 0.01
    assert blank.std() > 0.05  # the empty page did render (its gradient and grid)


def _evaluate(html_path, profile, expressions):
    """The values of JavaScript ``expressions`` in the page once its animation is loaded."""
    browser = _DevTools(profile)
    try:
        page = browser.call("Target.createTarget", url="about:blank")["targetId"]
        s = browser.call("Target.attachToTarget", targetId=page, flatten=True)["sessionId"]
        browser.call("Page.navigate", s, url=html_path.as_uri())
        ready = (
            "document.readyState === 'complete' && typeof viewer !== 'undefined' && "
            "viewer.animator.actions.length > 0"
        )
        deadline = time.monotonic() + 60
        while not browser.call("Runtime.evaluate", s, expression=ready)["result"].get("value"):
            assert time.monotonic() < deadline, "the replay never loaded its animation"
            time.sleep(0.2)
        return [
            browser.call("Runtime.evaluate", s, expression=e, returnByValue=True)["result"]["value"]
            for e in expressions
        ]
    finally:
        browser.close()


def _placed(path: str) -> str:
    """JavaScript: the pose of the scene object at ``path`` in Meshcat's (Drake's) world, as
    a row-major 4×4 matrix."""
    parts = json.dumps(path.strip("/").split("/"))
    return (
        "(() => { const root = viewer.scene_tree.object; root.updateMatrixWorld(true);"
        f" const o = viewer.scene_tree.find({parts}).object;"
        " const m = root.matrixWorld.clone().invert().multiply(o.matrixWorld);"
        " return m.transpose().elements; })()"
    )


@needs("chromium")
def test_replay_draws_the_brick_at_the_target_the_table_and_the_person(recorded, tmp_path):
    _, _, log, path = recorded
    brick, table, person = _evaluate(
        path,
        tmp_path / "profile",
        [_placed("/drake_lmpc/target/brick/visual"), _placed("/drake_lmpc/table"),
         _placed("/drake_lmpc/humans/h0/proxy")],  # fmt: skip
    )
    X_target = log.X_target[-1]  # constant over the run
    np.testing.assert_allclose(np.reshape(brick, (4, 4)), X_target, atol=1e-6)  # float32
    np.testing.assert_allclose(np.reshape(table, (4, 4)), viz.X_WORLD_TABLE.GetAsMatrix4())
    X_person = np.reshape(person, (4, 4))
    assert X_person[2, 3] == pytest.approx(viz.FLOOR_Z, abs=1e-6)  # standing on the floor
    np.testing.assert_allclose(X_person[:2, 3], HUMAN[:2], atol=1e-6)  # below the point
    facing = X_person[:2, 0] @ -HUMAN[:2] / np.linalg.norm(HUMAN[:2])
    assert facing == pytest.approx(1.0, abs=1e-6)  # towards the robot's base


def test_live_server_answers_on_localhost(recorded):
    meshcat, *_ = recorded
    with urllib.request.urlopen(meshcat.web_url(), timeout=10) as reply:
        assert reply.status == 200
        body = reply.read().decode("utf-8", "replace")
    assert "<html" in body.lower() and "meshcat" in body.lower()


def test_polytope_mesh_of_a_cube_empty_and_flat_sets():
    P = Polyhedron.symmetric_box([0.1, 0.2, 0.3])
    V, F = viz.polytope_mesh(P.C, P.d)
    assert V.shape == (8, 3) and F.shape == (12, 3)
    assert np.allclose(np.sort(np.abs(V), axis=0), [[0.1, 0.2, 0.3]] * 8)
    # a box off the origin (the interior point comes from the LP)
    V, _ = viz.polytope_mesh(P.C, P.d + P.C @ np.array([1.0, 0, 0]))
    assert np.allclose(V.mean(axis=0), [1.0, 0, 0])
    assert viz.polytope_mesh(*_box_rows([0.1, 0.2, 0.0])) is None  # flat
    C, d = _box_rows([0.1, 0.1, 0.1])
    assert viz.polytope_mesh(np.vstack((C, [1, 0, 0])), np.append(d, -0.2)) is None  # empty
    with pytest.raises(ValueError, match="clip"):
        viz.polytope_mesh(C, d, clip=0.0)


def _box_rows(bound):
    P = Polyhedron.symmetric_box(bound)
    return P.C, P.d


def test_linear_part_projects_full_sets_and_cuts_pinned_ones():
    box6 = Polyhedron.symmetric_box([0.1, 0.2, 0.3, 1.0, 1.0, 1.0])
    # |x + ω_x| <= 0.05 as well: with ω = 0 (a cut) x <= 0.05; projected, ω_x = −1 allows 0.1
    shear = Polyhedron([[1, 0, 0, 1, 0, 0], [-1, 0, 0, -1, 0, 0]], [0.05, 0.05])
    V, _ = viz.polytope_mesh(*viz.linear_part(box6.intersect(shear)))
    assert V[:, 0].max() == pytest.approx(0.1)
    assert np.abs(V[:, 1:]).max(axis=0) == pytest.approx([0.2, 0.3])
    # ω pinned to 0 (translation_only): no interior in 6-D, so the set is cut at ω = 0
    pinned = Polyhedron.box([-0.1, -0.2, -0.3, 0, 0, 0], [0.1, 0.2, 0.3, 0, 0, 0])
    V, _ = viz.polytope_mesh(*viz.linear_part(pinned))
    assert np.allclose(V.max(axis=0), [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="dim 2"):
        viz.linear_part(Polyhedron.symmetric_box([1.0, 1.0]))


def test_live_controls_sliders_drive_their_outputs(home):
    meshcat = viz.make_meshcat()
    scale = interactive.VelocityScale()
    controls = interactive.LiveControls(meshcat, home, period=0.05, velocity_scale=scale)
    sim = Simulator(controls)
    sim.Initialize()
    ctx = controls.GetMyContextFromRoot(sim.get_context())

    def out(name):
        return controls.GetOutputPort(name).Eval(ctx)

    assert out("R_qd")[0] == 1.0
    assert np.allclose(out("target_pose").translation(), home.translation(), atol=5e-3)
    meshcat.SetSliderValue("R_qd", 0.3)
    meshcat.SetSliderValue("R_q", 0.6)
    meshcat.SetSliderValue("velocity scale", 0.25)
    meshcat.SetSliderValue("target x [m]", 0.45)
    meshcat.SetSliderValue("target yaw [rad]", 0.5)
    meshcat.SetSliderValue("human y [m]", -1.2)
    assert out("R_qd")[0] == 1.0  # latched: nothing changes before the next update
    sim.AdvanceTo(0.051)
    assert out("R_qd")[0] == pytest.approx(0.3)
    assert out("R_q")[0] == pytest.approx(0.6)
    assert out("velocity_scale")[0] == pytest.approx(0.25)
    assert scale.value == pytest.approx(0.25)
    X = out("target_pose")
    assert X.translation()[0] == pytest.approx(0.45)
    assert RollPitchYaw(X.rotation()).yaw_angle() == pytest.approx(0.5)
    assert out("human_positions")[1] == pytest.approx(-1.2)


def test_interactive_velocity_scale_reaches_the_analyzer():
    meshcat = viz.make_meshcat()
    diagram = interactive.build_interactive(meshcat)
    meshcat.SetSliderValue("velocity scale", 0.5)
    sim = Simulator(diagram)
    sim.set_target_realtime_rate(0.0)
    sim.Initialize()
    sim.AdvanceTo(0.02)
    twist = diagram.GetOutputPort("constraints").Eval(sim.get_context()).twist
    twist = twist if isinstance(twist, Polyhedron) else twist[-1]
    v_max = np.asarray(MpcConfig().v_max, dtype=float)
    for i in range(6):
        row = np.zeros(6)
        row[i] = 1.0
        hit = np.all(np.isclose(twist.C, row), axis=1)
        assert np.isclose(twist.d[hit], 0.5 * v_max[i]).any(), i
    assert meshcat.HasPath(f"{viz.ROOT}/twist_polytope")
    with pytest.raises(ValueError, match="duration"):
        interactive.run_interactive(meshcat, 0.0)


def test_bad_arguments_name_the_argument_and_range(tmp_path):
    with pytest.raises(ValueError, match=r"port .*\[1024, 65535\]"):
        viz.make_meshcat(80)
    with pytest.raises(ValueError, match=r"velocity scale .*\[0, 1\]"):
        interactive.VelocityScale(1.5)
    meshcat = viz.make_meshcat()
    with pytest.raises(ValueError, match=r"\.html"):
        viz.write_replay(meshcat, tmp_path / "replay.txt")
    with pytest.raises(ValueError, match="d_m < d_M"):
        viz.MeshcatScene(meshcat, d_m=1.0, d_M=0.5)


def test_run_interactive_records_what_the_sliders_asked_and_the_robot_did():
    meshcat = viz.make_meshcat()
    history: list = []
    interactive.run_interactive(meshcat, 0.1, realtime=0.0, history=history)
    h = np.array(history)
    assert h.shape[1] == 10 and 9 <= len(h) <= 12  # every 10 ms
    assert np.isfinite(h).all()
    assert np.allclose(h[:, 8:], 1.0)  # the factor sliders start at 1
    assert np.all(np.diff(h[:, 0]) > 0)
    with pytest.raises(TypeError, match="history must be a list"):
        interactive.run_interactive(meshcat, 0.1, realtime=0.0, history=())
