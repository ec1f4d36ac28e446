"""The recording renders in rerun's web viewer (served by ``hydrocascade.replay.serve_web``).

Headless Chromium with software WebGL takes a screenshot of the viewer page; the
test then checks that the viewer really drew the recording (plots in the series
colours, the arm in the 3D view), compared with an empty page and with the
viewer's own loading screen. Set HYDROCASCADE_SCREENSHOT_DIR to keep the PNGs.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import synthetic_run as synth  # tests/synthetic_run.py (pytest puts tests/ on sys.path)

from hydrocascade.replay import replay, serve_web, web_viewer_url

CHROMIUM = next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser"))
                 if p), None)
WINDOW = (1400, 900)
# colours the recording draws: series (tab10 blue and orange), link capsules (MJCF rgba)
SERIES_BLUE = (31, 119, 180)
SERIES_ORANGE = (255, 127, 14)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _kill_group(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            continue
    # children left in the group after the leader exited
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _read_png(path: Path) -> np.ndarray:
    """RGB uint8 (h, w, 3) of a PNG (Pillow if present, else a minimal decoder)."""
    try:
        from PIL import Image

        return np.asarray(Image.open(path).convert("RGB"))
    except ImportError:
        pass
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, width = 8, b"", 0
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            width, height = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
            depth, ctype = body[8], body[9]
            assert depth == 8 and ctype in (2, 6) and body[12] == 0
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    bpp = 3 if ctype == 2 else 4
    raw = zlib.decompress(idat)
    stride = width * bpp
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, dtype=np.int32)
        for x in range(stride):
            a = cur[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 0:
                p = 0
            elif f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            else:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[x] = (line[x] + p) & 0xFF
        out[y] = cur
        prev = cur
    return out.reshape(height, width, bpp)[:, :, :3]


_CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", f"--window-size={WINDOW[0]},{WINDOW[1]}",
    "--disable-background-networking", "--disable-component-update", "--no-first-run",
    "--disable-sync", "--disable-breakpad", "--disable-crash-reporter",
]


def _screenshot(url: str, out: Path, budget_ms: int, timeout_s: float = 240.0,
                attempts: int = 2) -> Path:
    """One-shot ``chromium --screenshot`` after ``budget_ms`` of virtual time. A headless
    chromium now and then never exits (even for about:blank, which takes 2 s): after
    ``timeout_s`` it is killed and started afresh, ``attempts`` times in all."""
    for attempt in range(1, attempts + 1):
        with tempfile.TemporaryDirectory(prefix="hc-chromium-") as profile:
            cmd = [CHROMIUM, *_CHROMIUM_FLAGS, f"--virtual-time-budget={budget_ms}",
                   f"--user-data-dir={profile}", f"--screenshot={out}", url]
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            try:
                proc.wait(timeout=timeout_s)
                break
            except subprocess.TimeoutExpired:
                if attempt == attempts:
                    pytest.fail(f"chromium took more than {timeout_s} s for {url}, "
                                f"{attempts} times")
            finally:
                _kill_group(proc)
    assert out.is_file() and out.stat().st_size > 0, f"chromium wrote no screenshot of {url}"
    return out


class _DevTools:
    """Headless chromium driven over the DevTools protocol: screenshots in real time.

    (``--virtual-time-budget`` does not count the viewer's WebAssembly start-up, so
    a one-shot ``--screenshot`` catches the loading screen or the plots depending
    on the machine's load; polling real screenshots does not depend on that.)
    """

    def __init__(self, start_timeout: float = 60.0) -> None:
        import json
        import time
        import urllib.request

        from websockets.sync.client import connect

        self._json = json
        self._profile = tempfile.TemporaryDirectory(prefix="hc-chromium-")
        cmd = [CHROMIUM, *_CHROMIUM_FLAGS, "--remote-debugging-address=127.0.0.1",
               "--remote-debugging-port=0", f"--user-data-dir={self._profile.name}",
               "about:blank"]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            port_file = Path(self._profile.name) / "DevToolsActivePort"
            deadline = time.monotonic() + start_timeout
            while not (port_file.is_file() and port_file.read_text().strip()):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("chromium did not open its DevTools port")
                time.sleep(0.1)
            port = int(port_file.read_text().split()[0])
            req = urllib.request.Request(f"http://127.0.0.1:{port}/json/new?about:blank",
                                         method="PUT")
            with urllib.request.urlopen(req, timeout=10) as r:
                page = json.load(r)
            self.ws = connect(page["webSocketDebuggerUrl"], max_size=None, proxy=None,
                              open_timeout=10, legacy=True)
            self._id = 0
            self.call("Page.enable")
        except BaseException:
            self.close()
            raise

    def call(self, method: str, timeout: float = 60.0, **params):
        self._id += 1
        self.ws.send(self._json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = self._json.loads(self.ws.recv(timeout=timeout))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def navigate(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def screenshot(self, out: Path, timeout: float = 60.0) -> Path:
        """A screenshot of the page; retried while chromium swaps the page's renderer after
        a navigation (then, for a moment, "Not attached to an active page")."""
        import base64
        import time

        deadline = time.monotonic() + timeout
        while True:
            try:
                data = self.call("Page.captureScreenshot", format="png")["data"]
                break
            except RuntimeError as e:
                if "Not attached to an active page" not in str(e) or \
                        time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        out.write_bytes(base64.b64decode(data))
        return out

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            try:
                ws.close()
            except Exception:  # noqa: BLE001
                pass
        _kill_group(self.proc)
        self._profile.cleanup()


def _stats(img: np.ndarray) -> dict:
    flat = img.reshape(-1, 3).astype(np.int32)
    colours = np.unique(flat[:, 0] << 16 | flat[:, 1] << 8 | flat[:, 2]).size

    def near(rgb, tol=12, region=flat):
        return int(np.sum(np.all(np.abs(region - np.array(rgb)) <= tol, axis=1)))

    left = img[:, : int(0.4 * img.shape[1])].reshape(-1, 3).astype(np.int32)
    # the orange links (MJCF rgba 0.85 0.55 0.15), shaded: red high, green mid, blue low
    link = int(np.sum((left[:, 0] > 150) & (left[:, 1] > 70) & (left[:, 1] < 170)
                      & (left[:, 2] < 80) & (left[:, 0] - left[:, 2] > 100)))
    return {"colours": colours, "std": float(flat.std()), "blue": near(SERIES_BLUE),
            "orange": near(SERIES_ORANGE), "link_pixels_3d": link}


def _rendered(s: dict, ref: dict) -> bool:
    return (s["colours"] >= max(2000, 5 * ref["colours"]) and s["std"] > 3 * max(ref["std"], 4.0)
            and s["blue"] >= 500 and s["orange"] >= 500 and s["link_pixels_3d"] >= 150)


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    from hydrocascade.recorders.rerun_log import RerunRecorder

    info = synth.make_info()
    path = tmp_path_factory.mktemp("web") / "run.rrd"
    rec = RerunRecorder(path)
    rec.open(info)
    for b in synth.make_blocks(info, duration=2.0):
        rec.write(b)
    rec.close("ok")
    return path


@pytest.fixture
def server(rrd):
    proc = None
    for _attempt in range(3):  # a random free port may be taken in between: retry
        port, web_port = _free_port(), _free_port()
        if port == web_port:
            continue
        try:
            proc, url = serve_web(rrd, port=port, web_port=web_port, wait_s=60)
            break
        except (RuntimeError, TimeoutError):
            proc = None
    assert proc is not None, "rerun --serve-web did not start"
    try:
        yield proc, url, port, web_port
    finally:
        _kill_group(proc)


def _listening_addresses(port: int) -> set[str]:
    addrs = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            local, state = parts[1], parts[3]
            ip_hex, port_hex = local.rsplit(":", 1)
            if state == "0A" and int(port_hex, 16) == port:  # LISTEN
                addrs.add(ip_hex)
    return addrs


def test_url_form():
    assert web_viewer_url(9877, 9091) == (
        "http://127.0.0.1:9091/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9877%2Fproxy&renderer=webgl")


def test_missing_recording_is_a_clear_error(tmp_path):
    missing = tmp_path / "nothere.rrd"
    with pytest.raises(FileNotFoundError, match="nothere.rrd"):
        serve_web(missing)
    with pytest.raises(FileNotFoundError, match="nothere.rrd"):
        replay(missing)
    with pytest.raises(FileNotFoundError, match="nothere.rrd"):
        replay(missing, web=True)


def test_native_replay_runs_the_rerun_executable_on_the_file(rrd, monkeypatch, tmp_path):
    log = tmp_path / "argv.txt"
    fake = tmp_path / "fake-rerun"
    fake.write_text(f"#!/bin/sh\necho \"$@\" > {log}\nexit 7\n")
    fake.chmod(0o755)
    monkeypatch.setenv("RERUN_CLI_PATH", str(fake))
    assert replay(rrd) == 7
    assert log.read_text().strip() == str(rrd)
    assert replay(rrd.parent) == 7  # a run directory: its run.rrd
    assert log.read_text().strip() == str(rrd)


def test_server_binds_loopback_only(server):
    _proc, _url, port, web_port = server
    for p in (port, web_port):
        addrs = _listening_addresses(p)
        if not addrs:
            pytest.skip("cannot read /proc/net/tcp")
        assert addrs <= {"0100007F", "0000000000000000FFFF00000100007F"}, (p, addrs)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (shutil.which('chromium')); "
                    "apt-get install -y chromium")
def test_web_viewer_renders_the_recording(server, tmp_path):
    import time

    _proc, url, _port, _web_port = server
    try:
        import websockets.sync.client  # noqa: F401
    except ImportError:
        websockets_missing = True
    else:
        websockets_missing = False
    blank = _stats(_read_png(_screenshot("about:blank", tmp_path / "blank.png", 2000, 60)))
    shot = tmp_path / "viewer.png"
    tried = []
    if websockets_missing:  # one-shot screenshots with growing virtual-time budgets
        # the viewer page before it has drawn anything (its loading screen)
        loading = _stats(_read_png(_screenshot(url, tmp_path / "loading.png", 5000, 120)))
        for budget in (120_000, 240_000, 480_000):
            stats = _stats(_read_png(_screenshot(url, shot, budget)))
            tried.append((budget, stats))
            if _rendered(stats, blank):
                break
    else:
        browser = _DevTools()
        try:
            browser.navigate(url)
            time.sleep(1)
            loading = _stats(_read_png(browser.screenshot(tmp_path / "loading.png")))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 150:  # bounded: rendering takes ~5-20 s here
                time.sleep(3)
                stats = _stats(_read_png(browser.screenshot(shot)))
                tried.append((round(time.monotonic() - t0, 1), stats))
                if _rendered(stats, blank):
                    time.sleep(3)  # let the plots finish, then the final picture
                    stats = _stats(_read_png(browser.screenshot(shot)))
                    tried.append((round(time.monotonic() - t0, 1), stats))
                    break
        finally:
            browser.close()
    keep = os.environ.get("HYDROCASCADE_SCREENSHOT_DIR")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        for name in ("blank.png", "loading.png", "viewer.png"):
            if (tmp_path / name).exists():
                shutil.copy(tmp_path / name, Path(keep) / name)
    final = tried[-1][1]
    # the criteria tell a blank page and the loading screen from a drawn recording
    assert not _rendered(blank, blank)
    assert _rendered(final, blank), f"viewer did not render: {tried}, blank {blank}"
    # far richer than the viewer's page before it drew (unless that was already drawn)
    if not _rendered(loading, blank):
        assert final["colours"] >= 5 * max(loading["colours"], 1), (final, loading)
    assert server[0].poll() is None, "the server died while serving"


def test_replay_web_prints_one_address_and_the_ssh_forward(rrd):
    """`hydrocascade replay RUN.rrd --web`: the address to open, the SSH port forward that
    reaches it from another machine, and none of rerun's own INFO lines."""
    import sys
    import time

    exe = str(Path(sys.executable).with_name("hydrocascade"))
    for _attempt in range(3):  # a random free port may be taken in between: retry
        port, web_port = _free_port(), _free_port()
        if port == web_port:
            continue
        env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
        proc = subprocess.Popen([exe, "replay", str(rrd), "--web", "--port", str(port),
                                 "--web-port", str(web_port)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True,
                                env=env)
        lines = []
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                if not line:
                    break
                lines.append(line.rstrip("\n"))
                if "Ctrl-C" in line:
                    break
            time.sleep(1.0)  # what the server would print once it serves goes to stderr
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
            try:
                rest, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                _kill_group(proc)
                rest, err = proc.communicate()
        if "did not start" in err:
            continue
        break
    out = "\n".join(lines) + rest
    urls = re.findall(r"https?://\S+", out)
    assert urls == [web_viewer_url(port, web_port)], out
    assert f"ssh -L {web_port}:127.0.0.1:{web_port} -L {port}:127.0.0.1:{port} " in out, out
    assert "INFO" not in err and "http" not in err, err
    assert proc.returncode == 0, err
