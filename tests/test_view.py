"""``uavarm view``: the viewer serves the robot, and headless Chromium renders it (WebGL on
SwiftShader): the scene's canvas shows the arm's links in their colour."""

from __future__ import annotations

import base64
import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshcat", reason="the viewer's extra view: uv sync --extra view")

from test_docs_site import DevTools, _chromium  # noqa: E402

from uavarm.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
WEBGL_FLAGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_CANVAS = """
(async () => {
  for (let i = 0; i < 100; i++) {
    const c = document.querySelector("canvas");
    if (c && c.width > 0) return {width: c.width, height: c.height};
    await new Promise(r => setTimeout(r, 100));
  }
  return null;
})()
"""


def _orange_pixels(png: bytes) -> int:
    """Pixels of the links' orange (lit or shaded) in a screenshot."""
    from matplotlib.image import imread

    img = (imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 150) & (g > 50) & (g < 0.75 * r) & (b < 0.35 * r)))


def test_viewer_renders_the_robot_in_chromium(tmp_path):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "uavarm.cli", "view", "quadrotor_2link",
                             "--port", str(port), "--seconds", "60"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/static/" in line, (line, proc.stderr.read())
        url = line.split(" at ", 1)[1].split(" ", 1)[0]
        browser = DevTools(_chromium(), tmp_path / "profile", tmp_path / "chromium.log",
                           flags=WEBGL_FLAGS)
        try:
            target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = browser.send("Target.attachToTarget",
                                   {"targetId": target, "flatten": True})["sessionId"]
            browser.send("Page.enable", session=session)
            browser.send("Runtime.enable", session=session)
            browser.send("Emulation.setDeviceMetricsOverride",
                         {"width": 800, "height": 600, "deviceScaleFactor": 1,
                          "mobile": False}, session=session)
            browser.send("Page.navigate", {"url": url}, session=session)
            browser.wait_event("Page.loadEventFired", session=session)
            canvas = browser.send("Runtime.evaluate", {"expression": _CANVAS,
                                                       "awaitPromise": True,
                                                       "returnByValue": True},
                                  session=session)["result"].get("value")
            assert canvas and canvas["width"] > 0, "no WebGL canvas on the viewer's page"
            orange = 0
            for _ in range(30):  # the scene arrives over the websocket
                time.sleep(0.5)
                shot = browser.send("Page.captureScreenshot", {"format": "png"},
                                    session=session)
                png = base64.b64decode(shot["data"])
                orange = _orange_pixels(png)
                if orange > 100:
                    break
            (tmp_path / "viewer.png").write_bytes(png)
        finally:
            browser.close()
        assert orange > 100, f"the arm's links do not show on the canvas ({orange} px)"
    finally:
        try:  # what the viewer inherited, for the message below
            masks = [ln.strip() for ln in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                     if ln.startswith(("SigBlk", "SigIgn"))]
        except OSError:
            masks = []
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
    assert code == 0, (masks, proc.stderr.read())


def test_port_in_use_is_one_line_and_exit_2(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", "quadrotor_2link", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"port {port}" in err and "in use" in err


def test_a_run_of_another_robot_is_refused(tmp_path, capsys):
    bad = tmp_path / "run.csv"
    bad.write_text("t_s,x_m\n0,0\n")
    assert main(["view", "quadrotor_2link", str(bad), "--port", str(_free_port())]) == 2
    assert "missing column" in capsys.readouterr().err


def _listeners(pid: int) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets that process ``pid`` listens on (Linux /proc)."""
    import ipaddress

    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    for table, size in (("tcp", 4), ("tcp6", 16)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            addr_hex, port_hex = f[1].split(":")
            raw = bytes.fromhex(addr_hex)
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            out.add((str(ipaddress.ip_address(raw if size == 16 else raw[:4])),
                     int(port_hex, 16)))
    return out


@pytest.mark.parametrize("host", [None, "::1"])
def test_the_viewer_listens_on_loopback_only(host):
    port = _free_port()
    argv = [sys.executable, "-m", "uavarm.cli", "view", "quadrotor_2link", "--port", str(port),
            "--seconds", "30"] + (["--host", host] if host else [])
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline()
        shown = "[::1]" if host == "::1" else "127.0.0.1"
        assert f"http://{shown}:{port}/static/" in line, (line, proc.stderr.read())
        listening = _listeners(proc.pid)
        assert (host or "127.0.0.1", port) in listening, listening
        # nothing on every interface, IPv4 or IPv6, and nothing off this machine
        import ipaddress

        assert all(ipaddress.ip_address(a).is_loopback for a, _ in listening), listening
    finally:
        proc.kill()
        proc.wait()
