"""Dashboard pictures and learner views, on hand-made snapshots of the contract (no browser)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from fake_learners import ch3_snapshot, hierarchy_snapshot

from lab.errors import UserError
from lab.learn.snapshots import Escalation
from lab.sense.vision import Blob
from lab.server import draw
from lab.server.dashboard import format_target, parse_target
from lab.server.field3d import Billboard, boxes_mesh, floor_hit, quat_yaw, segments_mesh, yaw_quat
from lab.server.views import GenericView, view_for
from lab.server.views.ch3 import Ch3View
from lab.server.views.hierarchy import HierarchyView
from lab.world.physics import Pose


def test_state_borders_and_the_current_state_of_fig_3_7():
    state = np.array([[0, 0, 1], [0, 0, 1], [2, 2, 1]])
    edge = draw.state_boundaries(state)
    assert edge.tolist() == [[False, True, False], [True, True, False], [False, True, False]]
    img = draw.projection_image(np.zeros_like(state), state, current_state=1, cell=1)
    # rows are flipped (y up): state 1 is the right column; its cells are outlined in white
    assert (img[:, 2] == 255).all() and not (img[:, 0] == 255).all(axis=-1).any()


def test_annotation_marks_centroids_and_lost_sides():
    img = np.zeros((120, 160, 3), np.uint8)
    blobs = {"ball": Blob(True, 10, 130.0, 90.0, contour=np.array([[128, 88], [132, 88], [132, 92], [128, 92]])),
             "goal": Blob(False, lost=-1)}
    out = draw.annotate(img, blobs, scale=2)
    assert out.shape == (240, 320, 3)
    assert tuple(out[181, 261]) == draw.OBJECT_COLORS["ball"]  # centroid cross at ((130 + .5) * 2, (90 + .5) * 2)
    arrow = (out[:30, :40] == draw.OBJECT_COLORS["goal"]).all(axis=-1)
    assert arrow.any() and not (out[:30, 280:] == draw.OBJECT_COLORS["goal"]).all(axis=-1).any()  # left edge


def test_image_space_shows_goals_current_and_target():
    img = draw.image_space_image((4, 4), np.array([[0.25, 0.5]]), np.array([7]), (0.75, 0.25), (0.5, 0.5),
                                 active=[7], size=(101, 101))
    assert tuple(img[50, 25]) == (220, 30, 30)  # the active module's goal, filled red
    assert tuple(img[25, 75]) == (0, 150, 0)  # the current situation
    assert tuple(img[50, 50]) == draw.TARGET_COLOR


def test_bars_and_timeline():
    b = draw.bars_image(np.array([1.0, 0.0]), ["0", "1"], highlight=0, size=(40, 30))
    assert (b[10:16, 3] == (220, 30, 30)).all() and (b[:14, 22] == 250).all()
    t = draw.timeline_image(np.array([[1.0, np.nan], [0.0, 1.0]]), row_height=1, width=4)
    assert t.shape == (2, 4, 3) and tuple(t[1, 2]) == (255, 255, 255) and t[0, 2, 0] == 40


def test_target_text_round_trip_and_errors():
    t = parse_target("perspective/goal: 0.5, 0.4; omni/goal: 0.25 0.75")
    assert t == {"perspective/goal": (0.5, 0.4), "omni/goal": (0.25, 0.75)}
    assert parse_target(format_target(t)) == t
    with pytest.raises(UserError, match="must look like camera/object: x, y"):
        parse_target("perspective/goal 0.5")


def test_scene_geometry_helpers():
    assert quat_yaw(yaw_quat(1.2)) == pytest.approx(1.2)
    assert floor_hit(np.array([0, 0, 2.0]), np.array([1, 0, -1.0])) == pytest.approx([2, 0, 0])
    assert floor_hit(np.array([0, 0, 2.0]), np.array([1, 0, 1.0])) is None
    b = Billboard("perspective", np.array([0.0, 2.0, 1.0]), 2.0, 1.0)
    t, (u, v) = b.hit(np.array([0.5, 0.0, 1.25]), np.array([0.0, 1.0, 0.0]))
    assert t == pytest.approx(2.0) and (u, v) == pytest.approx((0.75, 0.25))


def test_field_lines_and_walls_as_single_meshes():
    # a 2 m line along x, 0.1 m wide: a quad from x = -0.05 to 2.05 (square caps), y = +-0.05, at z = 0.003
    v, f = segments_mesh(np.array([[[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]]), 0.1, 0.003)
    assert v.shape == (4, 3) and f.shape == (2, 3)
    assert v[:, 0].min() == pytest.approx(-0.05) and v[:, 0].max() == pytest.approx(2.05)
    assert sorted(v[:, 1]) == pytest.approx([-0.05, -0.05, 0.05, 0.05]) and np.allclose(v[:, 2], 0.003)
    assert set(f.ravel()) == {0, 1, 2, 3}
    # a wall along y from (1, 0) to (1, 3), 0.5 m high, 0.04 thick: its box spans x 0.98..1.02, y 0..3, z 0..0.5
    q = np.array([[1.0, 0.0, 0.0], [1.0, 3.0, 0.0], [1.0, 3.0, 0.5], [1.0, 0.0, 0.5]])
    v, f = boxes_mesh([q, q + [1.0, 0.0, 0.0]], 0.04)
    assert v.shape == (16, 3) and f.shape == (24, 3) and f.max() == 15
    assert v[:8].min(axis=0) == pytest.approx([0.98, 0.0, 0.0]) and v[:8].max(axis=0) == pytest.approx(
        [1.02, 3.0, 0.5])
    assert v[8:, 0].min() == pytest.approx(1.98)


@pytest.fixture(scope="module")
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_views_are_found_by_snapshot_type():
    assert view_for(ch3_snapshot()) is Ch3View
    assert view_for(hierarchy_snapshot()) is HierarchyView
    assert view_for({"torques": (0, 0)}) is GenericView


def test_ch3_view_shows_segments_data_and_splits(server):
    v = Ch3View(server.gui)
    v.update(ch3_snapshot(step=10, n_split=2))
    assert "| F | 2 | 120 |" in v.segments.content and "| LF | 1 | 40 |" in v.segments.content
    assert v.splits.content.count("split by model") == 2 and "**states** 3" in v.summary.content
    assert v.projection.image.shape == (10 * 26, 12 * 26, 3)
    v.remove()


def test_hierarchy_view_follows_modules_and_layers(server):
    v = HierarchyView(server.gui)
    v.update(hierarchy_snapshot(active=1, target={"perspective/goal": (0.7, 0.3)}, events=("module 3 added",)))
    assert set(v.spaces) == {("perspective", "goal"), ("omni", "goal")} and set(v.layers) == {0, 1}
    assert "| 0 bottom | 4 | 1 | 2304 |" in v.table.content and "**activated**" in v.strategy.content
    assert "module 3 added" in v.events.content
    v.update(hierarchy_snapshot(active=None, n_bottom=6))  # modules added
    assert v.layers[0].ids == [0, 1, 2, 3, 4, 5] and "| 0 bottom | 6 | - |" in v.table.content
    assert v.layers[0].timeline.image.shape[0] == 6 * 6
    v.remove()


def test_clicks_on_a_camera_board_set_targets_and_on_the_floor_move_things(server):
    from lab.config import load_scenario
    from lab.server.field3d import FieldScene
    from lab.world.commands import MoveBall, MoveRobot

    sent, targets = [], []
    scene = FieldScene(server, sent.append, lambda cam, xy: targets.append((cam, xy)))
    scene.build(load_scenario("random-walk"))
    b = scene.billboards["omni"]
    eye = np.array([b.centre[0] + 0.2 * b.width, -4.0, b.centre[2] - 0.25 * b.height])
    scene._click(eye, np.array([0.0, 1.0, 0.0]))
    assert targets == [("omni", pytest.approx((0.7, 0.75)))] and sent == []
    scene._click(np.array([0.0, -3.0, 3.0]), np.array([0.0, 1.0, -1.0]) / np.sqrt(2))
    assert sent == [MoveBall(0.0, pytest.approx(0.0))]
    scene.floor_click = "place robot"
    scene._click(np.array([1.0, -3.0, 3.0]), np.array([0.0, 1.0, -1.0]) / np.sqrt(2))
    assert isinstance(sent[-1], MoveRobot) and sent[-1].x == pytest.approx(1.0)


def test_a_click_on_the_ball_or_the_robot_shows_its_drag_handle_and_one_on_the_floor_hides_it(server):
    """The gizmos are drawn only on demand (issue 23): hidden at first, a click on an object shows its own
    (where it is) and hides the other's, a click on the floor hides it again and then moves the ball."""
    from lab.config import load_scenario
    from lab.runtime import build_session
    from lab.server.field3d import FieldScene
    from lab.world.commands import MoveBall

    sent = []
    scene = FieldScene(server, sent.append, lambda cam, xy: None)
    sess = build_session("random-walk", seed=0)
    scene.build(load_scenario("random-walk"))
    assert not scene.ball_gizmo.visible and not scene.robot_gizmo.visible
    sess.sim.world.reset(Pose(-1.0, 0.5, 0.0), (1.0, -0.5))
    frame = SimpleNamespace(session=scene.session, last=SimpleNamespace(snapshot=sess.sim.world.snapshot),
                            trail=np.zeros((0, 2)))
    scene.update(frame, None, None)
    down = np.array([0.0, 0.0, -1.0])
    scene._click(np.array([1.0, -0.5, 3.0]), down)  # straight down onto the ball
    assert scene.handles == "ball" and scene.ball_gizmo.visible and not scene.robot_gizmo.visible
    assert tuple(scene.ball_gizmo.position[:2]) == pytest.approx((1.0, -0.5)) and sent == []
    scene._click(np.array([-0.9, 0.55, 3.0]), down)  # onto the robot's body
    assert scene.handles == "robot" and scene.robot_gizmo.visible and not scene.ball_gizmo.visible
    assert tuple(scene.robot_gizmo.position[:2]) == pytest.approx((-1.0, 0.5)) and sent == []
    scene._click(np.array([-0.7, 0.5, 3.0]), down)  # on the shown handle's arrows: kept
    assert scene.handles == "robot" and sent == []
    scene._click(np.array([0.0, 1.2, 3.0]), down)  # the floor: hidden, and the ball goes there
    assert scene.handles is None and not scene.robot_gizmo.visible and not scene.ball_gizmo.visible
    assert sent == [MoveBall(0.0, pytest.approx(1.2))]


def test_hierarchy_view_says_when_a_higher_module_keeps_control(server):
    """With the commitment of the strategy a layer whose module could handle the situation is passed over
    while a higher module's commanded action runs; the view says so, and compares Q with the threshold."""
    v = HierarchyView(server.gui)
    snap = hierarchy_snapshot(active=1)
    chain = (Escalation(0, 1, 0.6, 0.3, False, True), Escalation(1, 100, 0.2, 0.3, True, True))
    v.update(dataclasses.replace(snap, strategy=chain))
    assert "layer 0: module 1, Q 0.60 ≥ 0.30 → passed over (a higher module keeps control)" in v.strategy.content
    assert "layer 1: module 100, Q 0.20 < 0.30 → **activated** (keeps control" in v.strategy.content
    v.remove()
