"""The dashboard's own cost (issue 23): a push sends only what changed, a picture shown twice is encoded once,
a learner view built through the outbox behaves like one built on viser directly, and a page that does not
take its messages makes the dashboard drop frames (and lower its rate, saying so) instead of queueing them.

What a push sends is read where every page gets it from: viser's broadcast buffer (its message counter and
its messages), and, for the slow page, a raw websocket client (tests/viser_raw.py)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
import viser
from fake_learners import hierarchy_snapshot
from viser_raw import CAMERA, decode

from lab.server.outbox import Outbox, ViewContext, ViewGui
from lab.server.views.hierarchy import HierarchyView


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def buffer(server):
    return server._websock_server._broadcast_buffer


def queued(server, fn) -> list:
    """The messages that ``fn()`` queued for every page."""
    b = buffer(server)
    first = b.message_counter
    fn()
    return [b.message_from_id[i] for i in range(first, b.message_counter) if i in b.message_from_id]


def picture(seed: int, shape=(60, 80, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, shape, dtype=np.uint8)


def test_an_unchanged_picture_is_neither_encoded_nor_sent_again(server):
    out = Outbox()
    img = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png")
    out.set(img, "image", picture(1))
    assert len(queued(server, out.apply)) == 1 and out.encoded == 1
    out.set(img, "image", picture(1))  # another array, the same pixels
    assert len(out) == 0 and queued(server, out.apply) == [] and out.encoded == 1 and out.unchanged == 1
    changed = picture(1)
    changed[0, 0] ^= 1  # one pixel
    out.set(img, "image", changed)
    sent = queued(server, out.apply)
    assert len(sent) == 1 and out.encoded == 2
    import cv2

    shown = cv2.imdecode(np.frombuffer(sent[0].updates["_data"], np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert np.array_equal(shown, changed) and np.array_equal(img.image, changed)  # PNG: exact


def test_a_picture_drawn_into_again_is_sent_again(server):
    out = Outbox()
    img = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png")
    buf = picture(2)
    out.set(img, "image", buf)
    out.apply()
    buf[:] = 7  # the caller reuses its array
    out.set(img, "image", buf)
    assert len(queued(server, out.apply)) == 1 and out.encoded == 2


def test_one_picture_in_the_gui_and_on_a_board_is_encoded_once(server):
    out = Outbox()
    gui = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), format="jpeg", jpeg_quality=80)
    board = server.scene.add_image("/board", np.zeros((8, 8, 3), np.uint8), render_width=1.0, render_height=1.0,
                                   format="jpeg", jpeg_quality=80)
    img = picture(3)
    out.set(gui, "image", img)
    out.set(board, "image", img)
    sent = queued(server, out.apply)
    assert out.encoded == 1 and out.shared == 1
    datas = [m.updates["_data"] if hasattr(m, "updates") else None for m in sent]
    assert len(sent) == 2 and datas[0] == datas[1] and datas[0][:2] == b"\xff\xd8"  # the same JPEG bytes
    board.remove()


def test_unchanged_poses_texts_and_plots_are_not_sent(server):
    out = Outbox()
    node = server.scene.add_frame("/thing", show_axes=False)
    md = server.gui.add_markdown("")
    label = server.scene.add_label("/label", "a")

    def round_() -> None:
        out.set(node, "position", (1.0, 2.0, 0.0))
        out.set(node, "wxyz", np.array([1.0, 0.0, 0.0, 0.0]))  # as it was made
        out.set(md, "content", "**hello**")
        out.set(label, "text", "b")

    round_()
    assert len(queued(server, out.apply)) == 3  # position, content, text
    round_()
    assert len(out) == 0 and queued(server, out.apply) == [] and out.unchanged == 1 + 4
    assert tuple(node.position) == (1.0, 2.0, 0.0) and md.content == "**hello**" and label.text == "b"
    node.remove()
    label.remove()


def test_a_removed_handle_is_skipped(server):
    out = Outbox()
    img = server.gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png")
    out.set(img, "image", picture(4))
    img.remove()
    assert queued(server, out.apply) == []


def test_the_heaviest_learner_view_through_the_outbox_sends_nothing_for_an_unchanged_snapshot(server):
    """The ch. 4 view, as the dashboard runs it (ViewGui): its elements are made on viser, its pictures go
    through the outbox; a second push of the same snapshot sends nothing, a new one only what changed."""
    out = Outbox()
    box = server.gui.add_folder("learner")
    v = HierarchyView(ViewGui(server.gui, ViewContext(lambda fn: fn(), out, box)))
    snap = hierarchy_snapshot(active=1, target={"perspective/goal": (0.7, 0.3)})
    v.update(snap)
    first = queued(server, out.apply)
    assert len(first) >= 8 and out.encoded >= 8  # tables, two image spaces, three pictures per layer
    assert "| 0 bottom | 4 | 1 | 2304 |" in v.table.content  # read back through the proxy
    v.layers[0].history.clear()  # the timeline scrolls with every update: keep it equal for this check
    v.layers[1].history.clear()
    encoded = out.encoded
    v.update(snap)
    assert queued(server, out.apply) == [] and out.encoded == encoded
    v.layers[0].history.clear()
    v.layers[1].history.clear()
    v.update(hierarchy_snapshot(active=2, target={"perspective/goal": (0.7, 0.3)}))  # another active module
    again = queued(server, out.apply)
    assert 0 < len(again) < len(first)
    v.remove()
    assert box._impl.removed is False and v.folder._real._impl.removed


# -- a slow page -----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab():
    from lab.server.app import start

    server = start("random-walk", port=0, seed=0, mode="fast", rate_hz=15.0)
    yield server
    server.stop()


def slow_client(lab):
    """A websocket to the lab that reads nothing (a tiny receive buffer and a one-message queue), so the
    server's sends block as soon as the socket's buffers are full."""
    import viser as v
    from websockets.sync.client import connect

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", lab.port))
    before = set(lab.server.get_clients())
    ws = connect(f"ws://127.0.0.1:{lab.port}/?token={lab.access.token}", sock=sock, origin=lab.base_url,
                 subprotocols=[f"viser-v{v.__version__}"], max_size=None, max_queue=1, open_timeout=10)
    ws.send(CAMERA)
    t0 = time.monotonic()
    while not set(lab.server.get_clients()) - before and time.monotonic() - t0 < 10:
        time.sleep(0.02)
    return ws


def test_a_page_that_takes_nothing_makes_the_dashboard_drop_frames_not_queue_them(lab):
    d = lab.dashboard
    ws = slow_client(lab)
    try:
        t0 = time.monotonic()
        while d.dropped < 10 and time.monotonic() - t0 < 60:
            time.sleep(0.1)
        assert d.dropped >= 10, "no frame was dropped for a page that reads nothing"
        pushes, steps, dropped = d.refreshes, lab.runtime.frame.step, d.dropped
        time.sleep(2.0)
        assert lab.runtime.frame.step > steps + 100  # the loop goes on
        # and the dashboard waits for the page (a push slips through when the socket's buffers drain a little;
        # a dashboard that queued would have pushed ~30 times)
        assert d.refreshes - pushes <= 5 and d.dropped > dropped
        assert d.rate_hz < d.max_rate_hz and "lowered from 15 Hz" in d._rate_note()
        # the page reads again: what was waiting is a few batches, not every push since it stopped
        batches, t1 = [], time.monotonic()
        while time.monotonic() - t1 < 20:
            try:
                batches.append(decode(ws.recv(timeout=1.0)))
            except TimeoutError:
                break
            if d.refreshes > pushes + 3:
                break
        assert d.refreshes > pushes + 3, "the dashboard did not push again once the page read"
    finally:
        ws.close()
    assert len(batches) < 60  # a backlog of every push would be ~15 a second for the whole wait


def test_the_dashboard_lowers_its_rate_when_pushes_cost_too_much_and_says_so(lab):
    from lab.server import dashboard as dash

    d = lab.dashboard
    saved = d._cost_avg, d.rate_hz
    try:
        d._cost_avg = None
        for _ in range(20):
            d._adapt(0.02)  # 20 ms of CPU per push: 10 % of a core allows 5 pushes a second
        assert d.rate_hz == pytest.approx(dash.BUDGET / 0.02, rel=0.05) and d.rate_hz < 0.5 * d.max_rate_hz
        assert f"page updates at {dash.BUDGET / 0.02:.0f} Hz, lowered from 15 Hz" in d._rate_note()
        for _ in range(60):
            d._adapt(0.001)  # cheap again: back up to the rate asked for
        assert d.rate_hz == d.max_rate_hz and d._rate_note() == ""
    finally:
        d._cost_avg, d.rate_hz = saved
