"""The 3D scene: the camera geometry; the robotB view frames the robot (its projected bounding box, from the
camera the browser reports, spans at least a quarter of the canvas) on a floor seen from above, and
"Frame camera" brings it back after the user orbits away; the pendulum's energy gauge and torque arrow;
the race's legs drawn side by side in their colours."""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest

from app.dashboard import Dashboard, PresenterGate, TrainingSession
from app.dashboard.camera import look_at_rotation, project, side_view, width_fraction, wxyz_to_matrix
from app.dashboard.meshes import icosphere
from app.dashboard.pendulum_drawing import (
    PIVOT_HEIGHT,
    ROD_LENGTH,
    PendulumDrawing,
    RacePendulums,
    bob_height,
    torque_arrow,
)
from app.dashboard.race import RACE_COLORS
from app.dashboard.robot_drawing import ANCHOR_X, GHOST_LANE, RobotDrawing
from app.dashboard.rollouts import follow_line
from app.dashboard.scene import scene_legend
from app.presets import MASS_SPRING_GUIDED, PENDULUM_GUIDED
from sims.pendulum_model import HANGING_ANGLE
from sims.robots import GROUND_HEIGHT
from tests.dashboard.browser_support import CHROMIUM, FROZEN_REPLAY, open_page

pytestmark = pytest.mark.timeout(240)
WAIT_S = 120.0


def wait_until(condition, timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def test_a_side_view_frames_an_object_at_the_fraction_and_place_asked():
    for fraction, screen_x, aspect in ((1 / 3, -0.4, 816 / 760), (0.6, 0.0, 1.6), (0.25, 0.3, 0.8)):
        pose = side_view((0.5, 0.0, 0.2), 0.15, fraction=fraction, screen_x=screen_x, aspect=aspect)
        box = np.array([[0.425, 0.0, 0.2], [0.575, 0.0, 0.2]])
        rotation = look_at_rotation(np.array(pose.position), np.array(pose.look_at))
        screen = project(box, pose.position, rotation, pose.fov, aspect)
        assert math.isclose(
            width_fraction(box, pose.position, rotation, pose.fov, aspect), fraction, rel_tol=1e-9
        )
        assert math.isclose(screen[:, 0].mean(), screen_x, abs_tol=1e-9)
        assert pose.position[2] > pose.look_at[2]  # from above: the floor is seen as a floor
    with pytest.raises(ValueError, match="fraction = 0 is invalid"):
        side_view((0, 0, 0), 1.0, fraction=0)


def test_the_rotation_of_a_viser_camera_matches_look_at():
    rotation = look_at_rotation(np.array([0.3, -1.0, 0.5]), np.array([0.0, 0.0, 0.2]))
    w = math.sqrt(max(0.0, 1 + np.trace(rotation))) / 2
    wxyz = np.array(
        [w, (rotation[2, 1] - rotation[1, 2]) / (4 * w), (rotation[0, 2] - rotation[2, 0]) / (4 * w),
         (rotation[1, 0] - rotation[0, 1]) / (4 * w)]
    )  # fmt: skip
    assert np.allclose(wxyz_to_matrix(wxyz), rotation)


def test_the_followed_line_is_the_robots_centre_without_its_sway():
    steps = np.arange(600)
    x = 0.2 + 0.001 * steps + 0.01 * np.sin(steps / 5.0)  # walking right, swaying
    points = np.stack([np.stack([x, x + 0.1], axis=1), np.zeros((600, 2))], axis=-1)
    follow = follow_line(points, 0.004)
    assert follow.shape == (600,)
    middle = slice(100, 500)
    assert np.abs(follow[middle] - (0.25 + 0.001 * steps[middle])).max() < 0.004  # sway averaged out
    vertices, faces = icosphere(0.01)
    assert np.allclose(np.linalg.norm(vertices, axis=1), 0.01, rtol=1e-5) and faces.max() < len(vertices)


def test_the_energy_gauge_and_the_torque_arrow():
    assert math.isclose(bob_height(HANGING_ANGLE, 0.0), -ROD_LENGTH, rel_tol=1e-9)  # all the energy missing
    assert math.isclose(bob_height(0.0, 0.0), 0.0, abs_tol=1e-12)  # the target: at rest, horizontal
    assert bob_height(HANGING_ANGLE, 10.0) > bob_height(HANGING_ANGLE, 5.0)

    def span(command: float) -> float:
        """The arc's sweep from the top of the hub, counter-clockwise in the swing plane (x, z)."""
        end = torque_arrow(command)[-3, 1]
        return (math.degrees(math.atan2(end[2] - PIVOT_HEIGHT, end[0])) - 90.0 + 180.0) % 360.0 - 180.0

    # A positive command turns the rod counter-clockwise (q grows), as the dynamics' k_j·u does.
    assert math.isclose(span(1.0), 150.0, abs_tol=1e-6) and math.isclose(span(-0.5), -75.0, abs_tol=1e-6)
    assert math.isclose(span(0.0), 0.0, abs_tol=1e-6) and math.isclose(span(3.0), 150.0, abs_tol=1e-6)


def test_the_legend_names_the_colours():
    robot = scene_legend(MASS_SPRING_GUIDED, overlay=True)
    assert all(word in robot for word in ("extending", "contracting", "passive", "ghost"))
    assert "the reality model" in robot  # the ghost of a run evaluated on the simulator
    pendulum = scene_legend(PENDULUM_GUIDED, overlay=False)
    assert "target energy" in pendulum and "motor torque" in pendulum
    race = scene_legend(PENDULUM_GUIDED, overlay=False, racers=("guided", "vanilla", "cma"))
    assert "rgb(214,39,40)" in race and "Vanilla-ES" in race


@pytest.fixture(scope="module")
def robot_dashboard(tmp_path_factory):
    session = TrainingSession(MASS_SPRING_GUIDED, tmp_path_factory.mktemp("runs"), autostart=True)
    dashboard = Dashboard(session, port=0, gate=PresenterGate(), replay_speed=FROZEN_REPLAY)
    dashboard.start()
    yield dashboard
    dashboard.stop()


def drawn_robot(dashboard: Dashboard) -> RobotDrawing:
    """The robot drawing once it replays a trained centroid (not the robot at rest)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        drawing, pair = dashboard.scene.drawing, dashboard.replays.latest()
        if isinstance(drawing, RobotDrawing) and pair is not None and drawing.drawn_points is not None:
            return drawing
        time.sleep(0.2)
    raise AssertionError("the robot was never drawn from a rollout")


def browser_camera(dashboard: Dashboard):
    """The camera the page last reported: position, rotation, fov, aspect."""
    (client,) = dashboard.server.get_clients().values()
    camera = client.camera
    return np.array(camera.position), wxyz_to_matrix(np.array(camera.wxyz)), camera.fov, camera.aspect


def canvas_aspect(page) -> float:
    return page.evaluate(
        "() => { const c = document.querySelector('canvas'); return c.clientWidth / c.clientHeight; }"
    )


def camera_when(dashboard: Dashboard, condition, timeout: float = 30.0):
    """The page's camera once ``condition(camera)`` holds (a new pose reaches the page and comes back in
    its next report), or the last one reported after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not condition(camera := browser_camera(dashboard)) and time.monotonic() < deadline:
        time.sleep(0.2)
    return camera


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_robotB_view_frames_the_robot_and_frame_camera_brings_it_back(browser, robot_dashboard):
    # Not the 1280 × 760 window the first camera is framed for (camera.DEFAULT_ASPECT): the page's own
    # canvas, once reported, must be framed again (it once was left at a fifth of a wider canvas).
    page = open_page(browser, f"http://127.0.0.1:{robot_dashboard.port}", 1600, 700)
    drawing = drawn_robot(robot_dashboard)
    robot_dashboard.session.pause()  # a trained robot is drawn: the browser's software WebGL gets the cores
    points = drawing.drawn_points

    def framed(camera) -> bool:
        return 0.25 <= width_fraction(points, *camera) <= 0.5

    def settled(camera) -> bool:
        """The camera was reported for the canvas as it is laid out now (the control panel docks after
        the first report, which is for the whole window)."""
        return abs(camera[3] - canvas_aspect(page)) < 0.01 and framed(camera)

    camera = camera_when(robot_dashboard, settled)
    position, rotation, fov, aspect = camera
    assert abs(aspect - canvas_aspect(page)) < 0.01, (aspect, canvas_aspect(page))
    assert framed(camera), f"the robot spans {width_fraction(points, *camera):.0%} of the view's width"
    centre = project(points, position, rotation, fov, aspect).mean(axis=0)
    assert -0.8 < centre[0] < 0.0 and -0.8 < centre[1] < 0.8  # left of the control panel, on screen
    # The floor is seen from above: its depth (front edge to the ghost lane's far side) spans screen height.
    floor = np.array([[ANCHOR_X, -0.1, GROUND_HEIGHT], [ANCHOR_X, GHOST_LANE + 0.1, GROUND_HEIGHT]])
    floor_screen = project(floor, position, rotation, fov, aspect)
    assert floor_screen[1, 1] - floor_screen[0, 1] > 0.05
    # Orbit away with the mouse; Frame camera puts the robot back in the frame.
    canvas = page.locator("canvas").first.bounding_box()
    page.mouse.move(canvas["x"] + 200, canvas["y"] + 380)
    page.mouse.down()
    page.mouse.move(canvas["x"] + 520, canvas["y"] + 200, steps=4)
    page.mouse.up()
    page.mouse.wheel(0, 1500)
    moved = camera_when(robot_dashboard, lambda camera: not np.allclose(camera[0], position, atol=0.05))
    assert not np.allclose(moved[0], position, atol=0.05), "orbiting did not move the camera"
    page.get_by_role("button", name="Frame camera").click()
    camera = camera_when(robot_dashboard, lambda camera: np.allclose(camera[0], position, atol=1e-3))
    assert np.allclose(camera[0], position, atol=1e-3) and framed(camera), "Frame camera did not frame it"
    page.set_viewport_size({"width": 1000, "height": 760})  # a narrower window is framed again
    camera = camera_when(robot_dashboard, settled)
    assert camera[3] < aspect - 0.1 and settled(camera), (camera[3], width_fraction(points, *camera))
    page.close()


@contextlib.contextmanager
def paused_dashboard(config, runs_dir):
    """A dashboard on ``config``'s session, paused, once its first run exists; stopped afterwards."""
    session = TrainingSession(config, runs_dir, autostart=False)
    dashboard = Dashboard(session, port=0, gate=PresenterGate())
    dashboard.start()
    try:
        session.wait_until(lambda snapshot: len(snapshot.runs) == 1, WAIT_S)
        yield session, dashboard
    finally:
        dashboard.stop()


def test_a_race_draws_its_three_legs_side_by_side_in_their_colours(tmp_path):
    config = PENDULUM_GUIDED.replace(episodes_budget=45)
    with paused_dashboard(config, tmp_path / "runs") as (session, dashboard):
        session.race()
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and not isinstance(dashboard.scene.drawing, RacePendulums):
            time.sleep(0.2)
        drawing = dashboard.scene.drawing
        assert isinstance(drawing, RacePendulums), f"the scene draws {type(drawing).__name__}"
        legs = dashboard.replays.latest_race()
        assert [leg.algo for leg in legs] == ["guided", "vanilla", "cma"]
        assert [leg.label for leg in legs] == ["Guided-ES", "Vanilla-ES", "CMA-ES"]
        assert len(drawing.rigs) == 3 and len({rig.offset_x for rig in drawing.rigs}) == 3
        # The captions are written by the scene's next frame after the drawing was made.
        assert wait_until(
            lambda: all(
                caption.text.startswith(leg.label)
                for caption, leg in zip(drawing.captions, legs, strict=True)
            )
        ), [caption.text for caption in drawing.captions]
        assert set(RACE_COLORS) == {leg.algo for leg in legs}
        # Each leg's replay follows its own training; once the race is over the scene shows the run again.
        first = {leg.label: leg.replay for leg in legs}
        assert wait_until(
            lambda: any(leg.replay is not first[leg.label] for leg in dashboard.replays.latest_race() or legs)
        ), "no leg was redrawn as the race went on"
        session.wait_until(lambda snapshot: snapshot.race is not None and snapshot.race.finished, WAIT_S)
        assert wait_until(lambda: type(dashboard.scene.drawing) is PendulumDrawing)


def test_step_draws_the_iterations_perturbed_policies_as_faint_ghosts(tmp_path):
    """After Step, the 2P candidates θ ± ε_i the iteration evaluated are rolled out and drawn as thin rods
    at their own angles, the cheaper of each antithetic pair green; training again removes them."""
    config = PENDULUM_GUIDED.replace(episodes_budget=10_000)
    with paused_dashboard(config, tmp_path / "runs") as (session, dashboard):
        session.step()
        assert wait_until(lambda: len(getattr(dashboard.replays.latest(), "candidates", ())) > 0)
        pair = dashboard.replays.latest()
        policy = session.latest_policy()
        assert policy.stepped and pair.iterations_done == policy.iterations_done == 1
        assert len(pair.candidates) == 2 * config.pairs == len(policy.candidates)
        assert all(replay.source == pair.solid.source for replay in pair.candidates)
        # θ+ε and θ−ε are different policies: their swings differ from each other and from the centroid's.
        finals = [float(replay.angles[-1]) for replay in pair.candidates]
        assert len({round(angle, 6) for angle in finals}) == len(finals)
        drawing = dashboard.scene.drawing
        assert wait_until(lambda: drawing.candidates.node is not None)
        rods = drawing.candidates.node.points
        assert rods.shape == (2 * config.pairs, 2, 3)
        tips = rods[:, 1] - rods[:, 0]
        assert np.allclose(np.linalg.norm(tips, axis=1), ROD_LENGTH)
        assert wait_until(lambda: f"{2 * config.pairs} tries θ ± ε" in drawing.captions["candidates"].text)
        costs = np.array([replay.cost for replay in pair.candidates])
        plus, minus = costs[: config.pairs], costs[config.pairs :]
        greener = drawing.candidates.node.colors[:, 0, 1] > drawing.candidates.node.colors[:, 0, 0]
        assert np.array_equal(greener, np.concatenate([plus < minus, minus < plus]))
        session.start()
        assert wait_until(lambda: dashboard.replays.latest().iterations_done > 1)
        assert dashboard.replays.latest().candidates == ()
        assert wait_until(lambda: drawing.candidates.node is None)


def test_the_robots_perturbed_policies_walk_in_a_lane_of_their_own():
    """The robot drawing puts each candidate's springs at its own masses, in the lane between the solid
    robot and the ghost (a real viser scene; the rollouts are the simulator's)."""
    import viser

    from app.dashboard.robot_drawing import CANDIDATE_LANE
    from app.dashboard.rollouts import ReplayPair, _robot_replay
    from sims import mass_spring
    from sims.robots import get_robot

    robot = get_robot("robotB")
    rng = np.random.default_rng(0)

    def replay(scale: float):
        params = {name: rng.normal(size=shape) * scale for name, shape in robot.param_shapes.items()}
        rollout = mass_spring.simulate(robot, params, toi=False)
        stretch = np.zeros((len(rollout.x), robot.n_springs))
        return _robot_replay("robotB", "simulator", float(rollout.loss), np.asarray(rollout.x), stretch)

    solid, candidates = replay(0.0), tuple(replay(0.3) for _ in range(4))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        drawing = RobotDrawing(server.scene, "robotB")
        pair = ReplayPair(1, 1, solid, None, candidates)
        drawing.draw(pair, clock=0.5, labels_changed=True)
        springs = drawing.candidates.node.points
        assert springs.shape == (4 * robot.n_springs, 2, 3)
        assert np.allclose(springs[..., 1], CANDIDATE_LANE)
        frame = int(0.5 / solid.dt)
        first = candidates[0].points[frame]
        assert np.allclose(springs[0, 0, [0, 2]], first[robot.anchors[0][0]])
        assert "this step's 4 tries" in drawing.captions["candidates"].text
        costs = [replay.cost for replay in candidates]
        green = drawing.candidates.node.colors[:: robot.n_springs, 0, 1] > 150
        assert list(green) == [costs[i] < costs[(i + 2) % 4] for i in range(4)]
        drawing.draw(ReplayPair(1, 2, solid, None), clock=0.6, labels_changed=True)
        assert drawing.candidates.node is None and drawing.captions["candidates"].text == ""
    finally:
        server.stop()
