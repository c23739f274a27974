"""`lab bench --serve`: the dashboard's targets measured with a real browser (issue 5).

1. The loop alone in fast mode, no server: steps per second (the baseline).
2. The same loop with the viser server, the dashboard and one chromium page connected (the Cameras tab open):
   steps per second, and what the page receives -- websocket message batches per second, camera-image
   updates per second seen in the page's DOM, the canvas's frames per second (animation frames in which WebGL
   drew) and the page's animation frames per second -- and how often the dashboard pushed a frame.
3. Ball moves: clicks on the floor, and drags of the ball's gizmo (shown by a click on the ball; its x arrow,
   0.5 m), each until the world's ball is where the page put it: latency from the click (from the drag's last
   mouse move) to the world, and the loop's share (from a command's submission to the published frame of the
   step that applied it).

The CPU each part used (the loop thread, the dashboard thread, the other server threads, chromium) and the
loop's CPU per step with and without the page separate the server's own overhead from the competition for
the machine's cores. Needs playwright and Debian's chromium (the test extra and `apt-get install chromium`).
Numbers depend on the machine and on what else runs: the browser renders in software on the loop's cores.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np

from lab.errors import UserError
from lab.runtime import Runtime
from lab.world.commands import MoveBall, MoveRobot

# Installed before the page loads: a WebGL draw call marks the current animation frame as drawn, so that the
# canvas's frame rate counts the frames the 3D view was rendered in (viser renders on demand: an idle page
# still runs requestAnimationFrame at the display rate without drawing). The websocket's batches are counted
# in the page as the messages its main thread gets from viser's websocket worker: Playwright's own
# ``framereceived`` events copy every frame (images and all) through the devtools pipe to its driver on the
# browser's core (issue 23; the counts agree, the saving was within the noise).
_DRAWS_JS = """
(() => {
  window.__labWsBatches = 0;
  const W = window.Worker;
  if (W) window.Worker = class extends W {
    constructor(...args) { super(...args); this.addEventListener('message', () => { window.__labWsBatches++; }); }
  };
  window.__labDrew = false;
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    for (const name of ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced']) {
      const f = C.prototype[name];
      if (f) C.prototype[name] = function (...args) { window.__labDrew = true; return f.apply(this, args); };
    }
  }
})();
"""

_COUNTERS_JS = """
() => {
  window.__lab = {imgs: 0, raf: 0, drawn: 0};
  const seen = new WeakSet();
  const obs = new MutationObserver((ms) => { for (const m of ms) if (m.attributeName === 'src') window.__lab.imgs++; });
  const watch = () => document.querySelectorAll("img[src^='blob:']").forEach((el) => {
    if (!seen.has(el)) { seen.add(el); obs.observe(el, {attributes: true}); }
  });
  watch(); setInterval(watch, 200);
  const tick = () => {
    window.__lab.raf++;
    if (window.__labDrew) { window.__lab.drawn++; window.__labDrew = false; }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}
"""


def _cpu_s(tids: list[int], proc: str = "self") -> float:
    """CPU seconds (user + system) of some threads (/proc/PID/task/TID/stat)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for tid in tids:
        try:
            fields = Path(f"/proc/{proc}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        except OSError:
            pass
    return total / tick


def _descendants(pid: int | None = None) -> list[int]:
    """Process ids of every descendant of a process (default: this one): the bench's own browser and its
    playwright driver, not the chromium of anybody else on the machine."""
    pid = os.getpid() if pid is None else pid
    children: dict[int, list[int]] = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _tids(pid: int | str) -> list[int]:
    try:
        return [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:
        return []


def _chromium_cpu_by_kind() -> dict[str, float]:
    """CPU seconds of this process's browser (every descendant process: chromium and playwright's driver) by
    kind of process (chromium's ``--type=``): ``gpu`` (software WebGL here: the 3D canvas's drawing),
    ``renderer`` (the page's JavaScript, layout, image decoding), ``other`` (the browser process, utilities,
    playwright's driver)."""
    out = {"gpu": 0.0, "renderer": 0.0, "other": 0.0}
    for p in _descendants():
        try:
            cmd = Path(f"/proc/{p}/cmdline").read_bytes()
        except OSError:
            continue
        kind = "gpu" if b"--type=gpu-process" in cmd else "renderer" if b"--type=renderer" in cmd else "other"
        out[kind] += _cpu_s(_tids(p), str(p))
    return out


def pin(pids: list[int], cpu: int | set[int]) -> int:
    """Pin every thread of some processes to one core (or a set of cores) (``sched_setaffinity`` per thread: on
    Linux it sets one thread; threads and processes started later inherit their creator's); returns how many
    were pinned."""
    cpus = {cpu} if isinstance(cpu, int) else set(cpu)
    n = 0
    for pid in pids:
        for tid in _tids(pid):
            try:
                os.sched_setaffinity(tid, cpus)
                n += 1
            except OSError:  # the thread ended meanwhile
                pass
    return n


def _cpu_snapshot() -> dict[str, float]:
    """CPU seconds so far: the loop thread, the dashboard thread, the rest of this process, chromium."""
    ids = {t.name: t.native_id for t in threading.enumerate()}
    loop = _cpu_s([ids["lab-loop"]]) if "lab-loop" in ids else 0.0
    dash = _cpu_s([ids["lab-dashboard"]]) if "lab-dashboard" in ids else 0.0
    t = os.times()
    by_kind = _chromium_cpu_by_kind()
    return {"loop": loop, "dashboard": dash, "process": t.user + t.system, "chromium": sum(by_kind.values()),
            **{f"chromium_{k}": v for k, v in by_kind.items()}}


def _steps_per_s(rt: Runtime, seconds: float) -> float:
    f0 = rt.frame
    t0 = time.perf_counter()
    time.sleep(seconds)
    f1 = rt.frame
    return (f1.step - f0.step) / (time.perf_counter() - t0)


def bench_serve(scenario: str = "random-walk", seconds: float = 8.0, rate_hz: float = 15.0, clicks: int = 12,
                seed: int = 0, pinned: bool = False, settle_s: float = 20.0) -> dict:
    """See the module docstring. ``pinned``: the lab (every thread of this process) on core 0, the browser
    (chromium and playwright's driver) on core 1, so that the server's own cost shows apart from the
    browser's drawing (issue 23); both cores must exist and be allowed. ``settle_s``: the page's rates and the
    loop's share are measured again (``*_settled``) in a second window of ``seconds`` that starts this long
    after the first ends -- a page that has run for half a minute, as a user's does, apart from its first
    seconds (0: no second window)."""
    import importlib.util

    from lab.server.browser import chromium_path

    if importlib.util.find_spec("playwright") is None:
        raise UserError("lab bench --serve needs playwright: pip install -e '.[test]'")
    if chromium_path() is None:
        raise UserError("lab bench --serve needs chromium: apt-get install -y chromium")
    out: dict[str, float | int | str] = {"scenario": scenario, "seconds": seconds, "dashboard_rate_hz": rate_hz,
                                         "settle_s": settle_s,
                                         "pinned": "lab on core 0, browser on core 1" if pinned else "no"}
    if not pinned:
        return _bench_serve(out, scenario, seconds, rate_hz, clicks, seed, pinned, settle_s)
    allowed = os.sched_getaffinity(0)
    if not {0, 1} <= allowed:
        raise UserError(f"lab bench --serve --pin: needs cores 0 and 1, this process may use {sorted(allowed)}")
    pin([os.getpid()], 0)
    try:
        return _bench_serve(out, scenario, seconds, rate_hz, clicks, seed, pinned, settle_s)
    finally:  # the next run (--runs N) starts where this one did
        pin([os.getpid()], allowed)


def _bench_serve(out: dict, scenario: str, seconds: float, rate_hz: float, clicks: int, seed: int,
                 pinned: bool, settle_s: float = 0.0) -> dict:
    from playwright.sync_api import sync_playwright

    from lab.server.app import start
    from lab.server.browser import launch

    # 1. the loop alone
    rt = Runtime(scenario, seed, mode="fast").start()
    time.sleep(1.0)
    cpu0, n0 = _cpu_snapshot()["loop"], rt.frame.step
    out["steps_per_s_no_client"] = round(_steps_per_s(rt, seconds), 1)
    cpu, n = _cpu_snapshot()["loop"] - cpu0, rt.frame.step - n0
    out["loop_cpu_ms_per_step_no_client"] = round(cpu / max(n, 1) * 1e3, 3)
    rt.stop()
    # 2. with the dashboard and one browser
    lab = start(scenario, port=0, seed=seed, mode="fast", rate_hz=rate_hz)
    try:
        with sync_playwright() as p:
            browser = launch(p)  # pinned only once the page is up: see below
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(_DRAWS_JS)
            page.goto(lab.url)
            page.locator("canvas:visible").first.wait_for(timeout=60000)
            page.get_by_role("tab", name="Cameras").click(timeout=60000)  # waits out the first render
            page.locator("img[src^='blob:']").first.wait_for(timeout=30000)
            page.evaluate(_COUNTERS_JS)
            if pinned:  # not before: a browser moved to one core while its GPU process starts leaves the
                pin(_descendants(), 1)  # page unanswering for minutes (software WebGL's workers, issue 23)
            time.sleep(2.0)
            c0 = page.evaluate("() => ({...window.__lab, ws: window.__labWsBatches})")
            r0, f0, t0 = lab.dashboard.refreshes, lab.runtime.frame, time.perf_counter()
            cpu0 = _cpu_snapshot()
            time.sleep(seconds)
            c1 = page.evaluate("() => ({...window.__lab, ws: window.__labWsBatches})")
            r1, f1, dt = lab.dashboard.refreshes, lab.runtime.frame, time.perf_counter() - t0
            cpu1 = _cpu_snapshot()
            cpu = {k: (cpu1[k] - cpu0[k]) / dt for k in cpu0}
            out["cores_used_by_loop_thread"] = round(cpu["loop"], 2)
            out["cores_used_by_dashboard_thread"] = round(cpu["dashboard"], 2)
            out["cores_used_by_other_server_threads"] = round(cpu["process"] - cpu["loop"] - cpu["dashboard"], 2)
            out["cores_used_by_chromium"] = round(cpu["chromium"], 2)
            for kind in ("gpu", "renderer", "other"):  # where the browser's share goes
                out[f"cores_used_by_chromium_{kind}"] = round(cpu[f"chromium_{kind}"], 2)
            out["load_average_1min"] = round(os.getloadavg()[0], 2)
            out["loop_cpu_ms_per_step_one_client"] = round(cpu["loop"] * dt / max(f1.step - f0.step, 1) * 1e3, 3)
            n_imgs = page.locator("img[src^='blob:']").count()
            out.update(_window(c0, c1, f0, f1, dt, n_imgs, out["steps_per_s_no_client"]))
            out["dashboard_pushes_per_s"] = round((r1 - r0) / dt, 1)
            out["dashboard_push_ms"] = round(lab.dashboard.refresh_s / max(lab.dashboard.refreshes, 1) * 1e3, 2)
            out.update(getattr(lab.dashboard, "cost", dict)())  # the push's own split
            out["page_ws_messages_per_s"] = round((c1["ws"] - c0["ws"]) / dt, 1)
            out["page_image_elements"] = n_imgs
            out["page_animation_frames_per_s"] = round((c1["raf"] - c0["raf"]) / dt, 1)  # the page's own rate
            if settle_s > 0:  # the same page once it has run a while
                time.sleep(settle_s)
                c0, f0, t0 = page.evaluate("() => ({...window.__lab})"), lab.runtime.frame, time.perf_counter()
                time.sleep(seconds)
                c1, f1, dt = page.evaluate("() => ({...window.__lab})"), lab.runtime.frame, time.perf_counter() - t0
                out.update({f"{k}_settled": v for k, v in
                            _window(c0, c1, f0, f1, dt, n_imgs, out["steps_per_s_no_client"]).items()})
            # 3. ball moves by floor clicks and gizmo drags
            try:
                _ball_moves(lab, page, clicks, out)
            except Exception as e:  # report what was measured so far
                out["ball_moves_error"] = f"{type(e).__name__}: {e}"
            browser.close()
    finally:
        lab.stop()
    out["targets"] = ("page >= 10 Hz: image updates and websocket batches; loop >= 75 % of no-client steps/s; "
                      "dragged ball in the world within 100 ms")
    return out


def _window(c0: dict, c1: dict, f0, f1, dt: float, n_imgs: int, no_client: float) -> dict[str, float]:
    """One measured window: the loop's steps per second and share, the page's image updates (each) and the
    canvas's frames with a draw, per second, from the page's counters and the frames at its ends."""
    steps = round((f1.step - f0.step) / dt, 1)
    return {"steps_per_s_one_client": steps, "client_over_no_client": round(steps / no_client, 3),
            "page_image_updates_per_s_each": round((c1["imgs"] - c0["imgs"]) / dt / max(n_imgs, 1), 1),
            "page_canvas_frames_per_s": round((c1["drawn"] - c0["drawn"]) / dt, 1)}


def _ball_moves(lab, page, clicks: int, out: dict) -> None:
    """Floor clicks and gizmo drags until the world's ball is where the page put it (section 3)."""
    from lab.server.browser import canvas_point

    client = next(iter(lab.server.get_clients().values()))
    points = [np.array([-1.6, -1.0, 0.0]), np.array([-0.8, -0.4, 0.0])]
    page.get_by_role("tab", name="World").click(timeout=60000)
    e2e, loop, missed = [], [], 0
    for k in range(clicks):
        target = points[k % 2]
        xy = canvas_point(page, client.camera, target)
        t_click = time.perf_counter()
        page.mouse.click(*xy)
        try:
            lab.runtime.wait_for(lambda f, t=target: f.last.snapshot.ball is not None and np.hypot(
                f.last.snapshot.ball[0] - t[0], f.last.snapshot.ball[1] - t[1]) < 0.1, timeout=5)
            e2e.append(time.perf_counter() - t_click)
        except TimeoutError:
            missed += 1
        time.sleep(0.3)
    drags, drag_missed = [], 0
    for k in range(clicks):  # drag the ball's gizmo by its x arrow, 0.5 m either way
        lab.runtime.call(MoveRobot(1.7, 1.2, 0.0))  # the robot and its gizmo out of the way
        lab.runtime.call(MoveBall(-1.0 + 0.5 * (k % 2), -0.6))
        time.sleep(0.5)  # the page draws the ball where it now is
        s = lab.runtime.frame.last.snapshot
        ball = np.array([s.ball[0], s.ball[1], s.ball_diameter / 2])
        page.mouse.click(*canvas_point(page, client.camera, ball))  # the click that shows its drag handle
        time.sleep(0.5)
        step = 0.5 if k % 2 == 0 else -0.5
        grab = canvas_point(page, client.camera, ball + [0.3, 0.0, 0.0])
        dest = canvas_point(page, client.camera, ball + [0.3 + step, 0.0, 0.0])
        page.mouse.move(*grab)
        page.mouse.down()
        for j in range(1, 9):
            page.mouse.move(grab[0] + (dest[0] - grab[0]) * j / 8, grab[1] + (dest[1] - grab[1]) * j / 8)
        t_last = time.perf_counter()
        page.mouse.up()
        try:
            lab.runtime.wait_for(lambda f, x=ball[0] + step: abs(f.last.snapshot.ball[0] - x) < 0.03,
                                 timeout=5)
            drags.append(time.perf_counter() - t_last)
        except TimeoutError:
            drag_missed += 1
    out["ball_drags"] = clicks
    out["ball_drags_missed"] = drag_missed
    if drags:
        out["ball_drag_to_world_ms_median"] = round(float(np.median(drags)) * 1e3, 1)
        out["ball_drag_to_world_ms_max"] = round(float(np.max(drags)) * 1e3, 1)
    loop_missed = 0
    for k in range(clicks):  # the loop's share: from submit() to the first frame with the ball there
        target = points[k % 2]
        t_sub = time.perf_counter()
        lab.runtime.submit(MoveBall(float(target[0]), float(target[1])))
        try:  # in fast mode the robot can be where the ball goes and push it away at once: a miss
            lab.runtime.wait_for(lambda f, t=target: np.hypot(f.last.snapshot.ball[0] - t[0],
                                                              f.last.snapshot.ball[1] - t[1]) < 0.05, timeout=5)
            loop.append(time.perf_counter() - t_sub)
        except TimeoutError:
            loop_missed += 1
        time.sleep(0.1)
    out["ball_clicks"] = clicks
    out["ball_clicks_missed"] = missed
    if e2e:
        out["ball_click_to_world_ms_median"] = round(float(np.median(e2e)) * 1e3, 1)
        out["ball_click_to_world_ms_max"] = round(float(np.max(e2e)) * 1e3, 1)
    out["ball_commands_missed"] = loop_missed
    if loop:
        out["ball_command_to_world_ms_median"] = round(float(np.median(loop)) * 1e3, 2)
        out["ball_command_to_world_ms_max"] = round(float(np.max(loop)) * 1e3, 2)


# -- soak and client churn (issue 14) --------------------------------------------------------------------------


def rss_mib(pid: str = "self") -> float:
    """Resident set size of a process (MiB), from /proc/PID/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _chromium_rss_mib() -> float:
    total = 0.0
    for d in Path("/proc").glob("[0-9]*"):
        try:
            if b"chromium" in (d / "cmdline").read_bytes():
                total += rss_mib(d.name)
        except (OSError, ValueError):
            pass
    return total


class _TracebackCounter:
    """Counts tracebacks written to stderr while it is installed (viser, asyncio and our threads print there)."""

    def __init__(self) -> None:
        self.count = 0
        self.first = ""

    def __enter__(self) -> _TracebackCounter:
        import sys

        self._stderr = sys.stderr
        counter = self

        class Tee:
            def write(self, text: str) -> int:
                if "Traceback (most recent call last)" in text:
                    counter.count += 1
                if counter.count and len(counter.first) < 2000:
                    counter.first += text
                return counter._stderr.write(text)

            def flush(self) -> None:
                counter._stderr.flush()

            def __getattr__(self, name: str):
                return getattr(counter._stderr, name)

        sys.stderr = Tee()
        return self

    def __exit__(self, *exc) -> None:
        import sys

        sys.stderr = self._stderr


def _open_lab_page(browser, url: str, timeout_ms: int = 120000):
    import re

    page = browser.new_page(viewport={"width": 1024, "height": 700})
    page.goto(url, timeout=timeout_ms)
    page.get_by_text(re.compile(r"step \d+ · trial \d+")).first.wait_for(timeout=timeout_ms)
    return page


def bench_soak(minutes: float, scenario: str = "ch3-shoot", seed: int = 0, sample_s: float = 30.0,
               out_dir: Path | None = Path("runs") / "bench") -> dict:
    """`lab bench --soak MINUTES`: the scenario in fast mode with one chromium page connected; the RSS of
    this process (loop, learner, dashboard, viser) at the start, after 5 minutes and at the end."""
    import gc
    import json
    import sys

    from playwright.sync_api import sync_playwright

    from lab.heap import trim_heap
    from lab.server.app import start
    from lab.server.browser import launch

    lab = start(scenario, port=0, seed=seed, mode="fast")
    check_min = 5.0 if minutes > 5.0 else minutes / 2
    samples: list[dict] = []
    out: dict = {"scenario": scenario, "seed": seed, "minutes": minutes}
    try:
        with sync_playwright() as p, _TracebackCounter() as tb:
            browser = launch(p)
            page = _open_lab_page(browser, lab.url)
            t0 = time.monotonic()
            end = t0 + minutes * 60
            nxt = t0
            while True:
                now = time.monotonic()
                if now >= nxt or now >= end:
                    gc.collect()
                    trim_heap()  # what is live, not where the 30 s housekeeping trim happens to be
                    f = lab.runtime.frame
                    samples.append({"t_min": round((now - t0) / 60, 3), "rss_mib": round(rss_mib(), 2),
                                    "chromium_rss_mib": round(_chromium_rss_mib(), 1), "step": f.step,
                                    "trial": f.trial, "load_1min": round(os.getloadavg()[0], 2)})
                    s = samples[-1]
                    sys.stderr.write(f"soak {s['t_min']:6.2f} min  rss {s['rss_mib']:8.2f} MiB  trial {s['trial']}"
                                     f"  step {s['step']}  load {s['load_1min']}\n")
                    nxt += sample_s
                    if now >= end:
                        break
                time.sleep(max(0.0, min(nxt, end) - time.monotonic()))
            alive = page.get_by_text("step").first.is_visible()
            browser.close()
        first = samples[0]
        i_at = min(range(len(samples)), key=lambda i: abs(samples[i]["t_min"] - check_min))
        at, last = samples[i_at], samples[-1]
        at3 = float(np.median([s["rss_mib"] for s in samples[max(i_at - 1, 0):i_at + 2]]))
        end3 = float(np.median([s["rss_mib"] for s in samples[-3:]]))
        out.update({
            "rss_start_mib": first["rss_mib"], "checkpoint_min": at["t_min"], "rss_checkpoint_mib": at["rss_mib"],
            "rss_end_mib": last["rss_mib"],
            "growth_checkpoint_to_end_pct": round(100 * (last["rss_mib"] - at["rss_mib"]) / at["rss_mib"], 2),
            # one sample can fall on a transient (a learner's temporaries of 20-30 MiB for a moment): the median
            # of three samples (the checkpoint's and its neighbours; the last three) reads the level
            "rss_checkpoint_median3_mib": round(at3, 2), "rss_end_median3_mib": round(end3, 2),
            "growth_checkpoint_to_end_median3_pct": round(100 * (end3 - at3) / at3, 2),
            "trials": last["trial"], "steps": last["step"],
            "steps_per_s": round((last["step"] - first["step"]) / max((last["t_min"] - first["t_min"]) * 60, 1e-9),
                                 1),
            "chromium_rss_start_mib": first["chromium_rss_mib"], "chromium_rss_end_mib": last["chromium_rss_mib"],
            "tracebacks": tb.count, "page_alive": bool(alive), "messages_refused": lab.guard.refused,
            "load_1min_mean": round(float(np.mean([s["load_1min"] for s in samples])), 2),
            "target": "RSS growth from minute 5 to the end < 5 %"})
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            path = out_dir / f"soak-{scenario}-{minutes:g}min.json"
            path.write_text(json.dumps({**out, "samples": samples}, indent=1))
            out["samples_file"] = str(path)
    finally:
        lab.stop()
    return out


def bench_clients(scenario: str = "random-walk", pages: int = 8, cycles: int = 100, seed: int = 0) -> dict:
    """`lab bench --clients`: ``pages`` chromium pages at once, then ``cycles`` page connect / disconnect
    cycles; tracebacks printed, whether the loop still steps, and this process's RSS before and after."""
    import gc

    from playwright.sync_api import sync_playwright

    from lab.heap import trim_heap
    from lab.server.app import start
    from lab.server.browser import launch

    lab = start(scenario, port=0, seed=seed, mode="fast")
    out: dict = {"scenario": scenario, "pages_at_once": pages, "cycles": cycles}
    try:
        with sync_playwright() as p, _TracebackCounter() as tb:
            browser = launch(p)
            _open_lab_page(browser, lab.url).close()  # warm: the first connection's one-time allocations
            time.sleep(3.0)
            gc.collect()
            trim_heap()  # as the server's housekeeping does every 30 s: what is live, not the trim's phase
            rss0 = rss_mib()
            t0 = time.monotonic()
            opened = [_open_lab_page(browser, lab.url) for _ in range(pages)]
            out["clients_connected_at_once"] = len(lab.server.get_clients())
            out["rss_with_pages_mib"] = round(rss_mib(), 2)
            for pg in opened:
                pg.close()
            out["pages_at_once_s"] = round(time.monotonic() - t0, 1)
            t1 = time.monotonic()
            for _ in range(cycles):
                _open_lab_page(browser, lab.url).close()
            out["cycles_s"] = round(time.monotonic() - t1, 1)
            browser.close()
            time.sleep(3.0)
            gc.collect()
            trim_heap()
            rss1 = rss_mib()
            n = lab.runtime.frame.step
            time.sleep(2.0)
            out.update({"rss_before_mib": round(rss0, 2), "rss_after_mib": round(rss1, 2),
                        "rss_change_pct": round(100 * (rss1 - rss0) / rss0, 2),
                        "loop_alive": lab.runtime.frame.step > n,
                        "clients_left": len(lab.server.get_clients()), "tracebacks": tb.count,
                        "load_1min": round(os.getloadavg()[0], 2),
                        "target": "no traceback, loop alive, RSS back within 5 %"})
            if tb.count:
                out["first_traceback"] = tb.first[:500]
    finally:
        lab.stop()
    return out
