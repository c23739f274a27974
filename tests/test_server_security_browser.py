"""Only the lab's own page may drive it (issue 14), in a real browser: a page from another origin -- even one
that knows the token, in a browser that holds the lab's cookie -- cannot open the lab's websocket, so it sends
no command; a DNS-rebound name is refused; the lab's own page keeps working. Eight pages at once are served."""

from __future__ import annotations

import json
import os
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from lab.server.browser import ARGS, chromium_path

if chromium_path() is None:  # CI installs it (.ci/run); there the tests must run
    if os.environ.get("CI"):
        raise RuntimeError("chromium is required for the browser tests in CI")
    pytest.skip("chromium is not installed", allow_module_level=True)

playwright_api = pytest.importorskip("playwright.sync_api")
STEP = re.compile(r"step (\d+) · trial (\d+)")

ATTACK_JS = """
async (urls) => {
  const attempt = (url) => new Promise((resolve) => {
    let ws;
    try { ws = new WebSocket(url, [%(protocol)s]); } catch (e) { resolve('throw'); return; }
    ws.binaryType = 'arraybuffer';
    ws.onopen = () => {
      for (const bytes of %(commands)s) ws.send(new Uint8Array(bytes));
      setTimeout(() => resolve('open'), 1000);
    };
    ws.onerror = () => resolve('error');
    ws.onclose = (e) => resolve('close ' + e.code);
    setTimeout(() => resolve('timeout'), 15000);
  });
  const out = [];
  for (const u of urls) out.push(await attempt(u));
  return out;
}
"""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from lab.server.app import start

    lab = start("random-walk", port=0, seed=0, rate_hz=5.0, record_dir=tmp_path_factory.mktemp("recordings"))
    yield lab
    lab.stop()


@pytest.fixture(scope="module")
def evil_site():
    """Another origin on this machine: http://evil.example:PORT (chromium resolves the name to 127.0.0.1)."""

    class Page(BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802
            body = b"<html><body><h1>a site the user visits</h1></body></html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://evil.example:{httpd.server_address[1]}"
    httpd.shutdown()


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), headless=True,
                              args=[*ARGS, "--host-resolver-rules=MAP evil.example 127.0.0.1"])
        yield b
        b.close()


def open_page(context, url: str):
    page = context.new_page()
    page.goto(url)
    page.get_by_text(STEP).first.wait_for(timeout=60000)
    return page


def test_a_page_from_another_origin_cannot_connect_or_send_a_command(lab, browser, evil_site):
    import viser
    from viser_raw import gui_update  # noqa: I001

    context = browser.new_context(viewport={"width": 1024, "height": 700})
    own = open_page(context, lab.url)  # the user has the lab open: the browser holds the lab's cookie
    d = lab.dashboard
    commands = [list(gui_update(d.run_buttons._impl.uuid, "Pause")),
                list(gui_update(d.record_path._impl.uuid, "stolen.rrd")),
                list(gui_update(d.record_buttons._impl.uuid, "Start"))]
    js = ATTACK_JS % {"protocol": json.dumps(f"viser-v{viser.__version__}"), "commands": json.dumps(commands)}
    mode0, refused0 = lab.runtime.frame.mode, len(lab.access.refused)
    clients0 = len(lab.server.get_clients())
    evil = context.new_page()
    evil.goto(f"{evil_site}/")
    token = lab.access.token
    urls = [f"ws://127.0.0.1:{lab.port}/?token={token}",  # a page that even knows the token
            f"ws://127.0.0.1:{lab.port}/",  # relying on the browser's cookie
            f"ws://localhost:{lab.port}/?token={token}",
            f"ws://evil.example:{lab.port}/?token={token}"]  # DNS rebinding: the lab under the attacker's name
    results = evil.evaluate(js, urls)
    assert all(r in ("error", "close 1006") for r in results), results
    # the lab's page loaded under a rebound name is refused too
    resp = evil.goto(f"http://evil.example:{lab.port}/?token={token}")
    assert resp.status == 403
    time.sleep(1.0)
    # not one message from those pages reached viser: every accepted one came from the lab's own page
    assert set(lab.guard.accepted_from) <= {lab.base_url, f"http://localhost:{lab.port}"}, lab.guard.accepted_from
    assert len(lab.server.get_clients()) == clients0
    assert lab.runtime.frame.mode == mode0 and lab.runtime.recorder is None
    assert not (d.record_dir / "stolen.rrd").exists()
    refusals = lab.access.refused[refused0 - len(lab.access.refused):] if refused0 else lab.access.refused
    assert any("Origin 'http://evil.example" in r for r in refusals), refusals
    assert any("Host 'evil.example" in r for r in refusals), refusals
    # the lab's own page still drives it
    own.get_by_role("button", name="Pause").click()
    lab.runtime.wait_for(lambda f: f.mode == "paused", timeout=20)
    own.get_by_role("button", name="Play").click()
    lab.runtime.wait_for(lambda f: f.mode != "paused", timeout=20)
    context.close()


def test_the_page_without_its_token_is_refused_with_a_pointer_to_the_url(lab, browser):
    context = browser.new_context()
    page = context.new_page()
    resp = page.goto(lab.base_url + "/")
    assert resp.status == 403 and "token" in page.content()
    context.close()


def test_eight_pages_at_once(lab, browser, capfd):
    context = browser.new_context(viewport={"width": 900, "height": 600})
    pages = [open_page(context, lab.url) for _ in range(8)]
    assert len(lab.server.get_clients()) >= 8
    n = lab.runtime.frame.step
    lab.runtime.wait_for(lambda f: f.step > n + 5, timeout=30)
    for p in pages:
        p.close()
    context.close()
    t0 = time.monotonic()
    while lab.server.get_clients() and time.monotonic() - t0 < 15:
        time.sleep(0.1)
    assert not lab.server.get_clients()
    assert "Traceback" not in capfd.readouterr().err
