"""The documentation site: ``mkdocs build --strict`` passes with and without a report, and the
default report renders in a real browser.

The browser is Debian's headless Chromium, driven over the Chrome DevTools Protocol through a
pipe (``--remote-debugging-pipe``: JSON messages ended by a NUL byte on file descriptors 3 and
4), so no driver or browser download is needed. The site is built from a copy of ``mkdocs.yml``
and ``docs/`` in a temporary folder and served from 127.0.0.1 on a free port.
"""

from __future__ import annotations

import base64
import fcntl
import functools
import http.server
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("uavarm", "planners")  # the packages the API reference is read from
BUILD_TIMEOUT = 180.0  # [s]
CDP_TIMEOUT = 30.0  # [s] for one DevTools command or event
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
)  # fmt: skip


# ---------------------------------------------------------------------------- building the site
def _site_copy(dest: Path, *, keep_reports: bool = True) -> Path:
    """``mkdocs.yml`` and ``docs/`` copied into ``dest``, the sources linked; returns dest."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(ROOT / "mkdocs.yml", dest / "mkdocs.yml")
    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "docs", dest / "docs", ignore=ignore)
    if not keep_reports:
        for folder in (dest / "docs" / "reports").iterdir():
            if folder.is_dir():
                shutil.rmtree(folder)
    for name in SOURCES:
        (dest / name).symlink_to(ROOT / name, target_is_directory=True)
    return dest


def _default_report(docs: Path) -> Path:
    """The default report's folder in the copied ``docs``, written here by the report's own
    writer in its quick mode (the same stages, figures and tables; shortened runs), so the
    browser checks what ``uavarm report`` writes, on a clean clone too."""
    from uavarm.report import ReportOptions, write_report
    from uavarm.scenario import load_scenario

    folder = docs / "reports" / "default"
    result = write_report(load_scenario(), folder, ReportOptions(quick=True))
    assert result.complete, result.failed
    return folder


def _build(project: Path, site: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(project / "mkdocs.yml"),
         "-d", str(site)],
        cwd=project, env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT)


def _assert_built(proc: subprocess.CompletedProcess) -> None:
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{log}"
    assert not re.search(r"^WARNING", log, re.MULTILINE), log


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, Path]:
    """(copied docs folder, built site) with a default report."""
    project = _site_copy(tmp_path_factory.mktemp("docs_project"))
    _default_report(project / "docs")
    site = project / "site_out"
    _assert_built(_build(project, site))
    return project / "docs", site


def test_site_builds_strict_with_a_report(built):
    docs, site = built
    for page in ("index.html", "getting-started/index.html", "concepts/planning/index.html",
                 "scenario/index.html", "cli/index.html", "api/uavarm/model/index.html",
                 "api/planners/ttc/index.html", "reports/index.html",
                 "reports/default/index.html"):
        assert (site / page).is_file(), page
    index = (site / "reports" / "index.html").read_text(encoding="utf-8")
    assert 'href="default/"' in index  # the marker became the list of reports
    api = (site / "api" / "uavarm" / "model" / "index.html").read_text(encoding="utf-8")
    assert "AerialManipulator" in api and "ee_position" in api  # rendered from the docstrings


def test_report_keeps_timings_out_of_the_tracked_files(built):
    """What git tracks of a report changes only with a result: the timings go to
    timings.json; metrics.json holds numbers or null, never "inf" or "nan" strings."""
    from uavarm.report import TIMING_KEYS

    docs, _ = built
    folder = docs / "reports" / "default"
    metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))

    def walk(v, path=""):
        if isinstance(v, dict):
            for k, x in v.items():
                assert k not in TIMING_KEYS, f"{path}.{k}"
                walk(x, f"{path}.{k}")
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, f"{path}[{i}]")
        else:
            assert v not in ("inf", "-inf", "nan", "Infinity", "NaN"), path

    walk(metrics)
    # figures no wider than the page shows them at 8 pt text or more (plots.MAX_WIDTH_IN)
    from matplotlib.image import imread

    from uavarm.plots import DPI, MAX_WIDTH_IN

    for png in folder.glob("*.png"):
        if png.stem.startswith("video_"):
            continue  # posters: frames of the videos, not figures
        width = imread(png).shape[1]
        assert width <= MAX_WIDTH_IN * DPI * 1.05, (png.name, width)
    timings = json.loads((folder / "timings.json").read_text(encoding="utf-8"))
    assert timings["seconds"] > 0 and set(timings["stage_seconds"]) >= {"plan", "videos"}
    header = (folder / "table1.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    assert not TIMING_KEYS & set(header)
    assert "on this machine (" not in (folder / "index.md").read_text(encoding="utf-8")
    ignored = subprocess.run(["git", "check-ignore", "-q", "docs/reports/default/timings.json"],
                             cwd=ROOT)
    assert ignored.returncode == 0, "timings.json must be ignored by git"
    # the plan's TTC: one number in the JSON, the CSV and the figure's data
    plan_csv = (folder / "plan.csv").read_text(encoding="utf-8").splitlines()
    col = plan_csv[0].split(",").index("ttc_s")
    ttc = [float(r.split(",")[col]) for r in plan_csv[1:]]
    assert min(ttc) == pytest.approx(metrics["plan"]["min_ttc_s"], rel=1e-8)


def test_site_builds_strict_without_a_report(tmp_path):
    project = _site_copy(tmp_path / "project", keep_reports=False)
    site = tmp_path / "site"
    _assert_built(_build(project, site))
    assert not (site / "reports" / "default").exists()
    index = (site / "reports" / "index.html").read_text(encoding="utf-8")
    assert "No report has been written" in index


# ---------------------------------------------------------------------------- the report's content
_FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
_MD_IMAGE = re.compile(r"!\[[^\]]*\]\([^)\s]+")
_HTML_IMAGE = re.compile(r"<img\b", re.IGNORECASE)
_TABLE_RULE = re.compile(r"^\s*\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)+\|?\s*$", re.MULTILINE)


def expected_content(markdown: str) -> tuple[int, int]:
    """(images, tables) a Markdown page holds outside code blocks."""
    text = _FENCE.sub("", markdown)
    images = len(_MD_IMAGE.findall(text)) + len(_HTML_IMAGE.findall(text))
    return images, len(_TABLE_RULE.findall(text))


def test_expected_content_counts_images_and_tables():
    page = ("# r\n\n![a](a.png)\n<img src='b.png'>\n\n| a | b |\n|---|:--:|\n| 1 | 2 |\n\n"
            "```\n![not](c.png)\n|---|---|\n```\n")
    assert expected_content(page) == (2, 1)


# ---------------------------------------------------------------------------- serving and Chromium
class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        pass


@pytest.fixture()
def served(built):
    """Base URL of the built site, served on 127.0.0.1 on a free port."""
    _, site = built
    handler = functools.partial(_QuietHandler, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def _high_fd(fd: int) -> int:
    """A copy of ``fd`` numbered 10 or above (clear of 3 and 4), the original closed."""
    high = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
    os.close(fd)
    return high


class DevTools:
    """A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe``."""

    def __init__(self, executable: str, profile: Path, log: Path,
                 flags: tuple[str, ...] = ()) -> None:
        to_browser_r, self._to_browser = (_high_fd(fd) for fd in os.pipe())
        self._from_browser, from_browser_w = (_high_fd(fd) for fd in os.pipe())
        # Chromium reads commands on fd 3 and writes replies and events on fd 4
        script = (f'exec "$0" "$@" 3<&{to_browser_r} 4>&{from_browser_w} '
                  f"{to_browser_r}<&- {from_browser_w}>&-")
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            ["/bin/bash", "-c", script, executable, *CHROMIUM_FLAGS, *flags,
             f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"],
            pass_fds=(to_browser_r, from_browser_w), stdin=subprocess.DEVNULL,
            stdout=self._log, stderr=subprocess.STDOUT)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._next_id = 0
        self._inbox: queue.Queue = queue.Queue()
        self.events: list[dict] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_browser, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                self._inbox.put(None)
                return
            buf += chunk
            *messages, buf = buf.split(b"\0")
            for m in messages:
                self._inbox.put(json.loads(m))

    def _next_message(self, deadline: float) -> dict:
        try:
            msg = self._inbox.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise TimeoutError("no answer from Chromium in time") from None
        if msg is None:
            raise ConnectionError(f"Chromium closed the pipe (exit code {self.proc.poll()})")
        return msg

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """Run one command and return its result (events that arrive meanwhile are kept)."""
        self._next_id += 1
        msg = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + CDP_TIMEOUT
        while True:
            reply = self._next_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def wait_event(self, method: str, session: str | None = None) -> dict:
        """The params of the first event ``method`` (of ``session``), already seen or next."""
        def match(ev: dict) -> bool:
            return ev.get("method") == method and (session is None
                                                   or ev.get("sessionId") == session)

        for ev in self.events:
            if match(ev):
                return ev.get("params", {})
        deadline = time.monotonic() + CDP_TIMEOUT
        while True:
            ev = self._next_message(deadline)
            if "method" in ev:
                self.events.append(ev)
                if match(ev):
                    return ev.get("params", {})

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except (ConnectionError, TimeoutError, RuntimeError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        for fd in (self._to_browser, self._from_browser):
            try:
                os.close(fd)
            except OSError:
                pass
        self._log.close()


# Runs in the page: waits for every image of the article, then reports images and tables.
_CHECK_PAGE = """
(async () => {
  const root = document.querySelector("article.md-content__inner") || document.body;
  const imgs = Array.from(root.querySelectorAll("img"));
  await Promise.all(imgs.map(img => img.complete ? null : new Promise(done => {
    img.addEventListener("load", done, {once: true});
    img.addEventListener("error", done, {once: true});
  })));
  const videos = Array.from(root.querySelectorAll("video"));
  await Promise.all(videos.map(v => v.readyState >= 1 ? null : new Promise(done => {
    v.addEventListener("loadedmetadata", done, {once: true});
    v.addEventListener("error", done, {once: true});
    setTimeout(done, 15000);
  })));
  const posters = await Promise.all(videos.map(v => new Promise(done => {
    if (!v.poster) { done(null); return; }
    const im = new Image();
    im.onload = () => done(im.naturalWidth);
    im.onerror = () => done(0);
    im.src = v.poster;
  })));
  const h1 = root.querySelector("h1");
  return {
    videos: videos.map((v, i) => ({src: v.currentSrc, duration: v.duration,
                                   ready: v.readyState, width: v.videoWidth,
                                   error: v.error ? v.error.code : null,
                                   poster_width: posters[i]})),
    wide_tables: Array.from(root.querySelectorAll("table")).filter(t => {
      const box = t.parentElement;
      const scrolls = ["auto", "scroll"].includes(getComputedStyle(box).overflowX);
      return t.getBoundingClientRect().right > root.getBoundingClientRect().right + 1
             && !(scrolls && box.getBoundingClientRect().right
                  <= root.getBoundingClientRect().right + 1);
    }).length,
    title: document.title,
    h1: h1 ? h1.textContent.trim() : "",
    images: imgs.map(img => ({src: img.currentSrc || img.src,
                              width: img.naturalWidth, height: img.naturalHeight})),
    tables: Array.from(root.querySelectorAll("table")).map(t => ({
      rows: t.rows.length, cols: t.rows.length ? t.rows[0].cells.length : 0})),
  };
})()
"""


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium is not installed: .ci/run installs Debian's chromium with apt-get, "
                    "which was not available here")
    return exe


def test_default_report_in_chromium(built, served, tmp_path):
    docs, _ = built
    markdown = (docs / "reports" / "default" / "index.md").read_text(encoding="utf-8")
    n_images, n_tables = expected_content(markdown)
    assert n_images >= 1 and n_tables >= 1, "the default report has no figure or no table"

    url = f"{served}/reports/default/"
    browser = DevTools(_chromium(), tmp_path / "profile", tmp_path / "chromium.log")
    try:
        target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.send("Target.attachToTarget",
                               {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Network", "Runtime"):
            browser.send(f"{domain}.enable", session=session)
        browser.send("Emulation.setDeviceMetricsOverride",
                     {"width": 1400, "height": 900, "deviceScaleFactor": 1, "mobile": False},
                     session=session)
        nav = browser.send("Page.navigate", {"url": url}, session=session)
        assert not nav.get("errorText"), nav
        browser.wait_event("Page.loadEventFired", session=session)
        page = browser.send("Runtime.evaluate", {"expression": _CHECK_PAGE,
                                                 "awaitPromise": True, "returnByValue": True},
                            session=session)
        assert "exceptionDetails" not in page, page
        found = page["result"]["value"]

        size = browser.send("Page.getLayoutMetrics", session=session)["cssContentSize"]
        shot = browser.send("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True,
            "clip": {"x": 0, "y": 0, "width": size["width"],
                     "height": min(size["height"], 16000), "scale": 1}}, session=session)
    finally:
        browser.close()

    png = base64.b64decode(shot["data"])
    (tmp_path / "default_report.png").write_bytes(png)
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000

    assert found["h1"], "the report page has no title"
    assert len(found["images"]) == n_images, found["images"]
    broken = [im for im in found["images"] if not (im["width"] > 0 and im["height"] > 0)]
    assert not broken, f"figures that did not load: {broken}"
    assert len(found["tables"]) == n_tables, found["tables"]
    # every video loads its metadata and has a length, its poster frame loads too
    n_videos = len(re.findall(r"<video\b", _FENCE.sub("", markdown)))
    assert n_videos >= 3 and len(found["videos"]) == n_videos, found["videos"]
    for v in found["videos"]:
        assert v["error"] is None and v["ready"] >= 1 and v["duration"] > 0, v
        assert v["width"] > 0 and v["poster_width"] > 0, v
    # no table runs past the page's column without a scroll bar of its own
    assert found["wide_tables"] == 0
    assert all(t["rows"] >= 2 and t["cols"] >= 1 for t in found["tables"]), found["tables"]

    # every request of the page to the local server succeeded (styles, scripts, figures)
    failed = [ev["params"] for ev in browser.events if ev.get("method") == "Network.loadingFailed"]
    bad = [ev["params"]["response"]["url"] for ev in browser.events
           if ev.get("method") == "Network.responseReceived"
           and ev["params"]["response"]["status"] >= 400]
    assert not failed and not bad, (failed, bad)
