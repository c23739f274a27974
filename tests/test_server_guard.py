"""Who may drive `lab serve` and what a client may send it (issue 14), with raw websocket clients: a foreign
Origin, a rebound Host or a missing token is refused; values from a client are checked before viser stores
them; a bad message is refused to its sender only, with no traceback, and the field shows the value in force;
a fuzz of every GUI input leaves the loop stepping."""

from __future__ import annotations

import math
import random
import time

import msgspec
import numpy as np
import pytest
from viser_raw import decode, encode, gui_update, gui_values, notifications, open_client, receive
from websockets.exceptions import InvalidStatus

from lab.errors import UserError
from lab.runtime import Pause, Play
from lab.server.guard import Access, GuiChecks, MessageGuard, check_integer, origins, probe_port


class _Req:
    def __init__(self, path: str = "/", **headers: str):
        from websockets.datastructures import Headers

        self.path = path
        self.headers = Headers(**{k.replace("_", "-"): v for k, v in headers.items()})


def test_host_origin_and_token_rules():
    a = Access("127.0.0.1", 8080, token="T")
    assert a.check(_Req("/?token=T", Host="127.0.0.1:8080")) is None
    assert a.check(_Req("/?token=T", Host="localhost:8080")) is None
    assert "Host" in a.check(_Req("/?token=T", Host="evil.example:8080"))  # DNS rebinding
    assert "Host" in a.check(_Req("/?token=T", Host="127.0.0.1:9999"))
    assert "Host" in a.check(_Req("/?token=T"))  # no Host at all
    assert "token" in a.check(_Req("/", Host="127.0.0.1:8080"))  # the page without its token
    assert a.check(_Req("/assets/index.js", Host="127.0.0.1:8080")) is None  # viser's public files
    up = {"Host": "127.0.0.1:8080", "Upgrade": "websocket"}
    assert a.check(_Req("/?token=T", Origin="http://127.0.0.1:8080", **up)) is None
    assert a.check(_Req("/", Origin="http://localhost:8080", Cookie="x=1; lab-token-8080=T", **up)) is None
    assert "token" in a.check(_Req("/", Origin="http://127.0.0.1:8080", Cookie="lab-token-8081=T", **up))
    assert "token" in a.check(_Req("/?token=X", Origin="http://127.0.0.1:8080", **up))
    for bad in ("http://evil.example", "http://127.0.0.1:8081", "null", "http://127.0.0.1:8080.evil.example",
                "file://", "http://evil.example:8080"):
        assert "Origin" in a.check(_Req("/?token=T", Origin=bad, **up)), bad
    assert a.check(_Req("/?token=T", **up)) is None  # not a web page: no Origin, the token decides
    b = Access("127.0.0.1", 8080, token="T", allow_origins=origins(["http://proxy.example:9000"]))
    assert b.check(_Req("/?token=T", Origin="http://proxy.example:9000", **up)) is None
    assert b.check(_Req("/?token=T", Origin="http://proxy.example:9000", **{**up, "Host": "proxy.example:9000"})) \
        is None  # a proxy that keeps its own Host
    assert Access("127.0.0.1", 8080, token=None).check(_Req("/", Origin="http://127.0.0.1:8080", **up)) is None
    wide = Access("0.0.0.0", 8080, token="T")
    assert wide.check(_Req("/?token=T", Host="10.1.2.3:8080")) is None  # an IP literal: no rebinding
    assert "Host" in wide.check(_Req("/?token=T", Host="evil.example:8080"))
    with pytest.raises(UserError, match="--allow-origin"):
        origins(["evil.example"])


def test_port_and_host_probes():
    import socket

    with pytest.raises(UserError, match=r"--port 70000: must be in \[0, 65535\]"):
        probe_port("127.0.0.1", 70000)
    with pytest.raises(UserError, match="--host 999.1.1.1: not a valid address"):
        probe_port("999.1.1.1", 8080)
    with pytest.raises(UserError, match="--host 192.0.2.7: not an address of this machine"):
        probe_port("192.0.2.7", 8080)  # TEST-NET: never on this machine (bind only, nothing is sent)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert probe_port("127.0.0.1", busy) > busy


def test_a_port_refused_for_permissions_is_reported_as_such(monkeypatch):
    import socket

    def refuse(self, addr):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(socket.socket, "bind", refuse)
    with pytest.raises(UserError, match="--port 80: permission refused"):
        probe_port("127.0.0.1", 80)


def test_the_message_guard_accepts_only_what_the_page_sends():
    g = MessageGuard(GuiChecks())
    ok = encode({"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 3], "fov": 1.0,
                 "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0, 0, 0],
                 "up_direction": [0, 0, 1]})
    assert type(g.parse(ok)).__name__ == "ViewerCameraMessage"
    probes = {
        "share": encode({"type": "ShareUrlRequest"}),  # would open a public tunnel to the lab
        "upload": encode({"type": "FileTransferStartUpload", "source_component_uuid": "x", "transfer_uuid": "y",
                          "filename": "../../etc/passwd", "mime_type": "text/plain", "part_count": 1,
                          "size_bytes": 3}),
        "nan": encode({"type": "ViewerCameraMessage", "wxyz": [math.nan, 0, 0, 0], "position": [0, 0, 3],
                       "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800,
                       "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}),
        "short": encode({"type": "TransformControlsUpdateMessage", "name": "/gizmo/ball", "wxyz": [1, 0, 0],
                         "position": [0, 0, 0]}),
        "extra": encode({"type": "GuiUpdateMessage", "uuid": "u", "updates": {}, "evil": 1}),
        "missing": encode({"type": "GuiUpdateMessage", "uuid": "u"}),
        "updates": encode({"type": "GuiUpdateMessage", "uuid": "u", "updates": "value"}),
        "uuid": encode({"type": "GuiUpdateMessage", "uuid": 5, "updates": {}}),
        "huge": encode({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": "x" * 300000}}),
        "deep": encode({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": [[[[[[1]]]]]]}}),
        "big int": encode({"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": 2**63}}),
        "not a map": encode([1, 2, 3]),
        "garbage": b"\xc1\xff\x00garbage",
        "text": "a text frame",
    }
    for name, raw in probes.items():
        with pytest.raises(UserError):
            g.parse(raw)
            pytest.fail(f"probe {name} accepted")


def test_gui_checks_by_input_type_and_a_strict_seed():
    import viser

    server = viser.ViserServer(port=0, verbose=False)
    try:
        checks = GuiChecks()
        seed = checks.expect(server.gui.add_number("Seed", 0, step=1, min=0, max=2**32 - 1),
                             lambda v: check_integer(v, "Seed", 0, 2**32 - 1))
        num = server.gui.add_number("x", 0.5, step=0.1)
        drop = server.gui.add_dropdown("d", ("a", "b"))
        text = server.gui.add_text("t", "")
        box = server.gui.add_checkbox("c", False)
        assert checks.check(seed, 3.0) == 3 and checks.check(seed, 2**32 - 1) == 2**32 - 1
        for bad in (10**23, 1.5, -1, "abc", None, True, math.inf, [1]):
            with pytest.raises(UserError, match="Seed"):
                checks.check(seed, bad)
        assert checks.check(num, 2) == 2.0
        for bad in (math.nan, math.inf, "1", None, False, 1e300):
            with pytest.raises(UserError):
                checks.check(num, bad)
        assert checks.check(drop, "b") == "b"
        for bad in ("c", 1, None, ["a"]):
            with pytest.raises(UserError):
                checks.check(drop, bad)
        with pytest.raises(UserError):
            checks.check(text, "x" * 5000)
        with pytest.raises(UserError):
            checks.check(box, "yes")
    finally:
        server.stop()


# -- against a running lab -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from lab.server.app import start

    lab = start("random-walk", port=0, seed=0, rate_hz=10.0, record_dir=tmp_path_factory.mktemp("recordings"))
    yield lab
    lab.stop()


def inputs(lab) -> dict[str, object]:
    """label -> handle of every GUI input of the page."""
    return {h.label: h for h in lab.server.gui._gui_input_handle_from_uuid.values()}


def test_raw_clients_with_a_foreign_origin_a_rebound_host_or_no_token_are_refused(lab):
    n = lab.runtime.frame.step
    for kw in ({"origin": "http://evil.example"}, {"origin": "null"}, {"token": None}, {"token": "guess"},
               {"host": f"evil.example:{lab.port}"}):
        with pytest.raises(InvalidStatus, match="403"):
            open_client(lab, **kw)
    assert len(lab.server.get_clients()) == 0
    ws = open_client(lab)  # the lab's own origin with the token
    try:
        assert receive(ws, 1.0)
    finally:
        ws.close()
    assert lab.runtime.frame.step >= n


def test_a_bad_value_is_refused_to_its_sender_only_and_the_field_shows_the_value_in_force(lab, capfd):
    seed = inputs(lab)["Seed"]
    uuid = seed._impl.uuid
    s0 = lab.runtime.frame.seed
    bystander = open_client(lab)
    sender = open_client(lab)
    try:
        receive(bystander, 1.0)
        receive(sender, 1.0)
        sender.send(gui_update(uuid, 1e23))  # a 23-digit seed (a page sends a float): once wedged every page
        got = receive(sender, 1.5)
        assert any("Seed" in n and "[0, 4294967295]" in n for n in notifications(got)), notifications(got)
        assert gui_values(got, uuid) == [s0]  # the field shows the seed in force again
        assert not notifications(receive(bystander, 0.5))  # the other client heard nothing
        assert seed.value == s0 and lab.runtime.frame.seed == s0
        sender.send(gui_update(uuid, 1.5))
        assert any("Seed 1.5" in n for n in notifications(receive(sender, 1.5)))
        sender.send(gui_update(uuid, "abc"))
        assert any("'abc' is not a number" in n for n in notifications(receive(sender, 1.5)))
        speed = inputs(lab)["Speed"]
        sender.send(gui_update(speed._impl.uuid, "bogus"))
        sender.send(gui_update(uuid, None))
        sender.send(gui_update(speed._impl.uuid, "x2", prop="options"))  # only the value may be set
        time.sleep(1.0)
        assert speed.value in speed.options and seed.value == s0
        # a value of the right type that the loop refuses: the field shows the value in force again, for all
        diameter = inputs(lab)["Ball diameter (m)"]
        d0 = diameter.value
        sender.send(gui_update(diameter._impl.uuid, 5.0))
        got = receive(sender, 2.0)
        assert any("ball diameter = 5.0" in n for n in notifications(got))
        assert diameter.value == d0 and gui_values(got, diameter._impl.uuid)[-1] == d0
        # a valid change to the other camera-noise field is not blocked by a stale refused one
        pixel, miss = inputs(lab)["Camera noise (grey levels)"], inputs(lab)["Missed detections (probability)"]
        sender.send(gui_update(pixel._impl.uuid, -3.0))
        receive(sender, 1.5)
        assert pixel.value >= 0
        sender.send(gui_update(miss._impl.uuid, 0.25))
        assert not notifications(receive(sender, 1.5))
        assert lab.runtime.frame.last.percept is not None and miss.value == 0.25
        # a page opened afterwards connects (nothing unserialisable was stored)
        late = open_client(lab)
        assert any(m["type"] == "GuiNumberMessage" and m["value"] == s0 for m in receive(late, 2.0)
                   if m.get("uuid") == uuid)
        late.close()
    finally:
        sender.close()
        bystander.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err, err


def test_a_seed_change_says_that_learning_is_discarded(lab):
    seed = inputs(lab)["Seed"]
    ws = open_client(lab)
    try:
        receive(ws, 1.0)
        n = lab.runtime.frame.session
        ws.send(gui_update(seed._impl.uuid, 7))
        got = receive(ws, 3.0)
        texts = notifications(got) + [m.get("content", "") for m in got if m.get("type") == "GuiUpdateMessage"
                                      for m in [m["updates"]] if isinstance(m, dict)]
        assert any("discarded" in t for t in texts), texts
        f = lab.runtime.wait_for(lambda f: f.session > n, timeout=10)
        assert f.seed == 7 and "discarded" in f.notice.text
    finally:
        ws.close()


def _fuzz_values(rng: random.Random, handle) -> list:
    opts = list(getattr(handle, "options", ()) or ())
    pool = [None, True, False, 0, -1, 1, 2**31, 2**32, 2**64 - 1, -2**63, 1e23, -1e30, 0.5, -0.0, 1e308, math.nan,
            math.inf, -math.inf, "", "abc", "x" * 2000, "../../etc/passwd", "/etc/x.rrd", "~/x.rrd", "a\x00b", [],
            [1, 2], {"a": 1}, [[[[[[]]]]]], {"value": None}, b"\xff\x00"]
    pool += opts
    if opts:
        pool += [rng.choice(opts)] * 3
    return [rng.choice(pool), rng.uniform(-1e6, 1e6), rng.randint(-2**40, 2**40)]


def fuzz(lab, n: int, seed: int = 0) -> dict:
    """n random property values of every GUI input, sent by one raw client; returns what happened."""
    rng = random.Random(seed)
    handles = list(inputs(lab).values())
    uuids = [h._impl.uuid for h in handles] + ["no-such-uuid"]
    props = ["value"] * 32 + ["label", "options", "visible", "disabled", "hint", "min", "uuid", "__class__"]
    ws = open_client(lab)
    sent = 0
    try:
        receive(ws, 0.5)
        while sent < n:
            h = rng.choice(handles + [None])
            uuid = h._impl.uuid if h is not None else rng.choice(uuids)
            value = rng.choice(_fuzz_values(rng, h))
            kind = rng.random()
            if kind < 0.85:
                raw = encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {rng.choice(props): value}})
            elif kind < 0.9:
                raw = encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": value})
            elif kind < 0.95:
                raw = encode({"type": rng.choice(["TransformControlsUpdateMessage", "ScenePointerMessage",
                                                  "ViewerCameraMessage", "NoSuchMessage", None]),
                              "name": "/gizmo/ball", "wxyz": [value] * 4, "position": [value, 0, 0]})
            else:
                raw = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
            ws.send(raw)
            sent += 1
            if sent % 25 == 0:
                receive(ws, 0.05)  # keep the socket drained, like a page
        receive(ws, 1.0)
    finally:
        ws.close()
    return {"sent": sent}


def test_fuzzing_every_gui_input_leaves_the_loop_stepping(lab, capfd):
    """A few hundred random values (a fixed seed) of every GUI input: no traceback, the loop steps after."""
    import gc

    errors: list[dict] = []  # exceptions of viser's tasks (asyncio would log them when the task is collected)
    loop = lab.server._event_loop
    loop.call_soon_threadsafe(loop.set_exception_handler, lambda _loop, context: errors.append(context))
    lab.runtime.call(Play("realtime"))
    refused0, accepted0 = lab.guard.refused, lab.guard.accepted
    fuzz(lab, 300, seed=0)
    gc.collect()
    time.sleep(0.5)
    assert not errors, errors[:3]
    for h in inputs(lab).values():  # every value stored is one the checks allow
        if not h._impl.is_button:
            assert lab.guard.checks.check(h, h.value) == h.value, (h.label, h.value)
    lab.runtime.call(Play("realtime"), timeout=120)  # after the scenario loads the fuzz asked for
    n = lab.runtime.frame.step
    lab.runtime.wait_for(lambda f: f.step > n + 5, timeout=20)
    assert lab.guard.refused - refused0 > 100  # most of them
    assert lab.guard.accepted - accepted0 > 0  # and some valid ones went through
    ws = open_client(lab)  # a new page still connects and gets the GUI
    try:
        assert any(m.get("type") == "GuiNumberMessage" for m in receive(ws, 2.0))
    finally:
        ws.close()
    f = lab.runtime.frame
    assert 0 <= f.seed <= 2**32 - 1 and np.isfinite(f.last.snapshot.ball_diameter)
    for h in inputs(lab).values():  # every stored value is one a page could have set
        msgspec.msgpack.encode(h.value)
    err = capfd.readouterr().err
    assert "Traceback" not in err, err[:3000]
    lab.runtime.call(Pause())
    lab.runtime.call(Play("realtime"))


def test_the_scenario_picker_takes_only_its_names(lab, capfd):
    scen = inputs(lab)["Scenario"]
    name = lab.runtime.frame.scenario.name
    ws = open_client(lab)
    try:
        receive(ws, 0.5)
        for bad in ("/etc/passwd", "../scenarios/ch3-shoot", "scenarios/ch3-shoot.toml", "nope", 5):
            ws.send(gui_update(scen._impl.uuid, bad))
            got = notifications(receive(ws, 1.2))
            assert any("not one of the choices" in t for t in got), (bad, got)
            assert "TOML" not in " ".join(got) and "exist" not in " ".join(got)  # nothing about files leaks
        assert lab.runtime.frame.scenario.name == name and scen.value == name
    finally:
        ws.close()
    assert "Traceback" not in capfd.readouterr().err


def test_many_clients_connect_and_leave_without_traces(lab, capfd):
    """8 raw clients at once, then 30 connect / disconnect cycles: no traceback, the loop steps, no client
    state is left behind (the RSS is measured by `lab bench --clients`)."""
    clients = [open_client(lab) for _ in range(8)]
    for c in clients:
        assert receive(c, 0.3) is not None
    assert len(lab.server.get_clients()) == 8
    for c in clients:
        c.close()
    for _ in range(30):
        c = open_client(lab)
        receive(c, 0.1)
        c.close()
    n = lab.runtime.frame.step
    lab.runtime.wait_for(lambda f: f.step > n + 3, timeout=20)
    t0 = time.monotonic()
    while lab.server.get_clients() and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not lab.server.get_clients() and not lab.server._websock_server._client_state_from_id
    assert "Traceback" not in capfd.readouterr().err


def test_decode_reads_a_batch():
    import zstandard

    inner = msgspec.msgpack.encode({"messages": [{"type": "X"}], "timestampSec": 0.0, "binaryBufferLengths": []})
    comp = zstandard.ZstdCompressor().compress(inner)
    raw = len(inner).to_bytes(8, "little") + len(comp).to_bytes(8, "little") + comp
    assert decode(raw) == [{"type": "X"}]


def test_every_recording_path_probe_from_a_client_is_refused(lab, tmp_path, capfd):
    """The page gives a file name only; recordings go into the record folder, never over a file, never
    through a symlink."""
    rec_dir = lab.dashboard.record_dir
    name_box, buttons = inputs(lab)["Recording name"], inputs(lab)["Recording"]
    outside = tmp_path / "victim.rrd"
    outside.write_bytes(b"precious")
    (rec_dir / "link.rrd").symlink_to(outside)
    (rec_dir / "taken.rrd").write_bytes(b"earlier recording")
    home_probe = tmp_path / "home"
    home_probe.mkdir()
    probes = {"/etc/x.rrd": "plain file name", "~/x.rrd": "plain file name", "../x.rrd": "plain file name",
              f"{tmp_path}/x.rrd": "plain file name", "a/b.rrd": "plain file name", "..rrd": "plain file name",
              ".hidden.rrd": "plain file name", "x.txt": "ending in .rrd", "x" * 300 + ".rrd": "plain file name",
              "taken.rrd": "already exists", "link.rrd": "already exists", "nul\x00.rrd": "plain file name",
              "": "plain file name"}
    ws = open_client(lab)
    try:
        receive(ws, 0.5)
        for probe, why in probes.items():
            ws.send(gui_update(name_box._impl.uuid, probe))
            ws.send(gui_update(buttons._impl.uuid, "Start"))
            got = notifications(receive(ws, 1.5))
            assert any(why in t for t in got), (probe, got)
            assert lab.runtime.recorder is None, probe
        ws.send(gui_update(name_box._impl.uuid, "fine"))  # a name without its suffix gets it
        ws.send(gui_update(buttons._impl.uuid, "Start"))
        lab.runtime.wait_for(lambda f: f.recording is not None and f.recording.active, timeout=10)
        ws.send(gui_update(buttons._impl.uuid, "Stop"))
        lab.runtime.wait_for(lambda f: f.recording is not None and not f.recording.active, timeout=10)
    finally:
        ws.close()
    assert outside.read_bytes() == b"precious" and (rec_dir / "taken.rrd").read_bytes() == b"earlier recording"
    assert (rec_dir / "fine.rrd").stat().st_size > 0
    assert not list(home_probe.iterdir()) and not (rec_dir.parent / "x.rrd").exists()
    assert "Traceback" not in capfd.readouterr().err


def test_a_scenario_switch_shows_at_once_that_it_is_loading(lab):
    """Every page sees 'loading scenario X ... discarded' before the new scenario is there (ch3-shoot takes
    tens of seconds to build on a loaded machine), then the loop's 'loaded ...' notice."""
    scen = inputs(lab)["Scenario"]
    target = "ch4-navigate" if lab.runtime.frame.scenario.name != "ch4-navigate" else "random-walk"
    sender, bystander = open_client(lab), open_client(lab)
    try:
        receive(sender, 0.5)
        receive(bystander, 0.5)
        n = lab.runtime.frame.session
        sender.send(gui_update(scen._impl.uuid, target))
        texts: list[str] = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not any(t.startswith("⚠️ loaded") or "ℹ️ loaded" in t for t in texts):
            receive(sender, 0.05)  # a page reads what it is sent
            for m in receive(bystander, 0.2):
                if m.get("type") == "GuiUpdateMessage" and isinstance(m["updates"].get("_markdown"), str):
                    texts.append(m["updates"]["_markdown"])  # a markdown's content, as viser sends it
        loading = [i for i, t in enumerate(texts) if f"loading scenario {target}" in t and "discarded" in t]
        loaded = [i for i, t in enumerate(texts) if f"loaded {target}" in t]
        assert loading and loaded and loading[0] < loaded[0], texts
        assert lab.runtime.wait_for(lambda f: f.session > n, timeout=30).scenario.name == target
    finally:
        sender.close()
        bystander.close()
