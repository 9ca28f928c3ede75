"""Screenshot a Rerun recording in the real Rerun web viewer, rendered by headless Chromium.

Route (rerun 0.41, Debian's ``chromium``, no GPU, no X server):

1. The ``rerun`` binary shipped in the rerun-sdk wheel serves the web viewer over HTTP and the
   ``.rrd`` over gRPC, both on 127.0.0.1 and free ports::

       rerun --serve-web FILE.rrd --bind 127.0.0.1 --port GRPC --web-viewer-port WEB

2. Headless Chromium (WebGL2 on the CPU through ANGLE + SwiftShader) opens::

       http://127.0.0.1:WEB/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3AGRPC%2Fproxy&renderer=webgl

   and is driven over the Chrome DevTools protocol on a pipe (``--remote-debugging-pipe``:
   Chromium reads fd 3 and writes fd 4, NUL-terminated JSON), so no extra port, no websocket
   library, stdlib only.
3. ``Page.captureScreenshot`` is repeated until the picture passes :func:`image_is_not_blank`
   and has stopped changing, so the loading screen ("Loading Application Bundle…") or a
   half-drawn frame is never returned.

Every process started here is ended by its pid in ``finally``. Chromium runs in a session of
its own so that its helpers (zygote, GPU, renderer) are found in /proc and ended by pid too.
The browser reaches 127.0.0.1 only: no host name resolves and any other address goes to a
closed local proxy port (the web viewer would otherwise try a version check and analytics).
The rerun binary is started with ``CI=1``, which turns its analytics off.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import io
import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = "install Debian's chromium: `apt-get install -y chromium` or `.ci/install-browser`"

# Thresholds of image_is_not_blank(), see its docstring for the measurements behind them.
MIN_COLOURS = 1000
MIN_LUMA_STD = 10.0
MAX_DOMINANT = 0.99
MIN_CHROMATIC = 0.001


class ViewerScreenshotError(RuntimeError):
    """The viewer could not be served or driven, or it did not render in time."""


# --------------------------------------------------------------------------------------------
# Finding the programs


def browser_available() -> str | None:
    """Path of a Chromium (or Chrome) executable, or None. ``$CHROMIUM`` overrides the search."""
    override = os.environ.get("CHROMIUM")
    if override:
        return shutil.which(override)
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def rerun_binary() -> str:
    """The real ``rerun`` executable inside the rerun-sdk wheel (``$RERUN_CLI_PATH`` overrides).

    ``.venv/bin/rerun`` is a Python wrapper that runs this binary as a *child*: ending the
    wrapper by its pid would leave the server running, so the binary is started directly.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    import rerun_cli

    exe = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if not exe.is_file():
        raise ViewerScreenshotError(f"rerun binary not found at {exe}")
    return str(exe)


# --------------------------------------------------------------------------------------------
# Image checks


def _rgb(png: Path | bytes) -> np.ndarray:
    from PIL import Image

    source: Any = io.BytesIO(png) if isinstance(png, bytes | bytearray) else png
    with Image.open(source) as im:
        return np.asarray(im.convert("RGB"), dtype=np.int32)


def image_stats(png: Path | bytes) -> dict[str, float]:
    """Numbers that tell a drawn viewer from a blank page or the loading screen.

    - ``colours``: number of distinct RGB colours;
    - ``std``: standard deviation of the luminance (0..255);
    - ``dominant``: share of pixels within ±6 per channel of the most common colour;
    - ``chromatic``: share of coloured pixels, max(R,G,B) - min(R,G,B) >= 60 (the viewer's
      own panels and the loading screen are grey; the data drawn in the views is coloured).
    """
    rgb = _rgb(png)
    flat = rgb.reshape(-1, 3)
    packed = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    values, counts = np.unique(packed, return_counts=True)
    top = int(values[np.argmax(counts)])
    top_rgb = np.array([(top >> 16) & 255, (top >> 8) & 255, top & 255])
    near_top = np.all(np.abs(flat - top_rgb) <= 6, axis=1)
    luma = 0.299 * flat[:, 0] + 0.587 * flat[:, 1] + 0.114 * flat[:, 2]
    spread = flat.max(axis=1) - flat.min(axis=1)
    return {
        "width": float(rgb.shape[1]),
        "height": float(rgb.shape[0]),
        "colours": float(len(values)),
        "std": float(luma.std()),
        "dominant": float(near_top.mean()),
        "chromatic": float((spread >= 60).mean()),
    }


def _passes(stats: dict[str, float]) -> bool:
    return (
        stats["colours"] >= MIN_COLOURS
        and stats["std"] >= MIN_LUMA_STD
        and stats["dominant"] <= MAX_DOMINANT
        and stats["chromatic"] >= MIN_CHROMATIC
    )


def image_is_not_blank(png: Path) -> bool:
    """True when the PNG shows more than a blank page or the viewer's loading screen.

    Measured on 1600x1000 captures (rerun 0.41 web viewer, Chromium 156, SwiftShader):

    ============================ ======== ===== ======== =========
    picture                      colours  std   dominant chromatic
    ============================ ======== ===== ======== =========
    blank page before the viewer 2        1.0   0.96     0
    "Loading Application Bundle" 322      4.7   0.96     0
    viewer with points/lines/plot 2218    21.4  0.95     0.0077
    ============================ ======== ===== ======== =========

    Passes with >= 1000 colours, luminance std >= 10, the most common colour covering at most
    99 % of the picture, and >= 0.1 % coloured pixels (drawn data; the UI itself is grey).
    """
    return _passes(image_stats(png))


def colour_share(png: Path | bytes, rgb: tuple[int, int, int], tolerance: int = 40) -> float:
    """Share of the pixels within ``tolerance`` (per channel) of the colour ``rgb``.

    Lets a test check that something it logged in a known colour was actually drawn (the
    viewer shades points, so their edges are darker: allow some tolerance).
    """
    pixels = _rgb(png)
    near = np.all(np.abs(pixels - np.array(rgb)) <= tolerance, axis=2)
    return float(near.mean())


def _same_picture(a: bytes, b: bytes) -> bool:
    xa, xb = _rgb(a), _rgb(b)
    return xa.shape == xb.shape and float(np.mean(np.any(xa != xb, axis=2))) < 0.001


# --------------------------------------------------------------------------------------------
# Processes and ports


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_port(port: int, proc: subprocess.Popen[bytes], deadline: float, log: Path) -> None:
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace")[-2000:]
            raise ViewerScreenshotError(f"rerun exited with {proc.returncode}:\n{tail}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise ViewerScreenshotError(f"rerun did not listen on 127.0.0.1:{port} in time")


def _session_members(sid: int) -> list[int]:
    """Pids of the live (non-zombie) processes in session ``sid``, read from /proc."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid pgrp session ..."; comm may hold spaces and parentheses.
        fields = stat[stat.rfind(")") + 2 :].split()
        if len(fields) > 3 and fields[0] != "Z" and int(fields[3]) == sid:
            pids.append(int(entry))
    return pids


def _stop(proc: subprocess.Popen[bytes] | None, grace: float = 5.0) -> None:
    """End ``proc`` (started with start_new_session=True) and whatever is left of its session.

    Everything is ended by pid: SIGTERM to the leader, SIGKILL after ``grace`` seconds, then
    SIGKILL to each remaining member of its session (Chromium's helpers normally exit by
    themselves as soon as the browser process is gone).
    """
    if proc is None:
        return
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            proc.wait(timeout=grace)
    deadline = time.monotonic() + grace
    leftovers = _session_members(proc.pid)
    while leftovers and time.monotonic() < deadline:
        time.sleep(0.1)
        leftovers = _session_members(proc.pid)
    for pid in leftovers:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


# --------------------------------------------------------------------------------------------
# Chrome DevTools protocol over a pipe


class _Cdp:
    """Minimal CDP client for ``--remote-debugging-pipe`` (NUL-separated JSON messages)."""

    def __init__(self, to_browser: int, from_browser: int) -> None:
        self._out = to_browser
        self._in = from_browser
        self._buf = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []

    def close(self) -> None:
        for fd in (self._out, self._in):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _read_message(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ViewerScreenshotError("timed out waiting for Chromium's DevTools reply")
            ready, _, _ = select.select([self._in], [], [], left)
            if ready:
                chunk = os.read(self._in, 1 << 20)
                if not chunk:
                    raise ViewerScreenshotError("Chromium closed its DevTools pipe (crashed?)")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        message: dict[str, Any] = json.loads(raw)
        return message

    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        session: str | None = None,
        timeout: float = 30.0,
    ) -> dict[str, Any]:
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._out, data) :]
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read_message(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise ViewerScreenshotError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            if "method" in reply:
                self.events.append(reply)
                del self.events[:-2000]

    def console_lines(self, limit: int = 40) -> list[str]:
        """Warnings, errors and exceptions the page logged (debug/info are left out)."""
        lines = []
        for ev in self.events:
            params = ev.get("params", {})
            if ev.get("method") == "Runtime.consoleAPICalled":
                if params.get("type") not in ("warning", "error", "assert"):
                    continue
                args = params.get("args", [])
                text = " ".join(str(a.get("value", a.get("description", ""))) for a in args)
                lines.append(f"console.{params.get('type')}: {text[:300]}")
            elif ev.get("method") == "Runtime.exceptionThrown":
                details = params.get("exceptionDetails", {})
                exc = details.get("exception", {}).get("description", "")
                lines.append(f"exception: {details.get('text')} {exc[:300]}")
        return lines[-limit:]


def chromium_args(user_data_dir: Path, width: int, height: int) -> list[str]:
    """Flags for a headless, software-rendered, offline, throw-away Chromium."""
    return [
        "--headless=new",
        "--remote-debugging-pipe",
        "--no-sandbox",  # root in a container: Chromium's sandbox cannot start
        "--disable-gpu-sandbox",
        "--use-angle=swiftshader",  # WebGL2 on the CPU
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-default-apps",
        "--disable-extensions",
        "--disable-quic",
        "--disable-features=MediaRouter,OptimizationHints,Translate,DialMediaRouteProvider",
        "--password-store=basic",
        "--use-mock-keychain",
        "--mute-audio",
        "--disable-crash-reporter",
        # Stay on 127.0.0.1: no name resolves, any other address goes to a closed local port.
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        "--proxy-server=http://127.0.0.1:9",
        "--proxy-bypass-list=127.0.0.1",
        f"--user-data-dir={user_data_dir}",
        f"--window-size={width},{height}",
        "--force-device-scale-factor=1",
        "--hide-scrollbars",
        "about:blank",
    ]


def _start_chromium(
    chromium: str, args: list[str], log: Path
) -> tuple[subprocess.Popen[bytes], _Cdp]:
    """Start Chromium with its DevTools pipe on fds 3 (commands in) and 4 (replies out)."""
    to_r, to_w = os.pipe()  # we write to_w, Chromium reads fd 3
    from_r, from_w = os.pipe()  # Chromium writes fd 4, we read from_r
    # The child's ends go to fds >= 10 first, so that moving them to 3 and 4 cannot clash.
    child_in = fcntl.fcntl(to_r, fcntl.F_DUPFD_CLOEXEC, 10)
    child_out = fcntl.fcntl(from_w, fcntl.F_DUPFD_CLOEXEC, 10)
    os.close(to_r)
    os.close(from_w)
    script = f'exec 3<&{child_in} 4>&{child_out} {child_in}<&- {child_out}>&-; exec "$0" "$@"'
    try:
        with log.open("wb") as out:
            proc = subprocess.Popen(
                ["/bin/bash", "-c", script, chromium, *args],  # bash execs Chromium: same pid
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                pass_fds=(child_in, child_out),
                start_new_session=True,
            )
    except BaseException:
        os.close(to_w)
        os.close(from_r)
        raise
    finally:
        os.close(child_in)
        os.close(child_out)
    return proc, _Cdp(to_w, from_r)


def _attach_page(cdp: _Cdp, deadline: float) -> str:
    while True:
        targets = cdp.call("Target.getTargets")["targetInfos"]
        pages = [t for t in targets if t.get("type") == "page"]
        if pages:
            break
        if time.monotonic() > deadline:
            raise ViewerScreenshotError("Chromium opened no page")
        time.sleep(0.1)
    reply = cdp.call("Target.attachToTarget", {"targetId": pages[0]["targetId"], "flatten": True})
    session: str = reply["sessionId"]
    return session


# --------------------------------------------------------------------------------------------
# The screenshot


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's address, told to stream from the gRPC proxy and to use WebGL."""
    source = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    query = urllib.parse.urlencode({"url": source, "renderer": "webgl"})
    return f"http://127.0.0.1:{web_port}/?{query}"


def _wait_for_render(
    cdp: _Cdp,
    session: str,
    deadline: float,
    failed_png: Path,
    shows: Callable[[bytes], bool],
    settled: bool = True,
) -> bytes:
    """Capture until a picture passes the blank check and ``shows``, and the next one is the same.

    If the view keeps changing (e.g. a timeline playing) a picture is still accepted once four
    captures in a row have passed the checks. With ``settled`` false the first picture that
    passes them is taken.
    """
    previous: bytes | None = None
    last: bytes | None = None
    passing = 0
    while time.monotonic() + 0.75 < deadline:
        time.sleep(0.75)
        # A capture waits for the next frame, which can take 10+ s while the viewer starts.
        left = deadline - time.monotonic()
        try:
            shot = cdp.call(
                "Page.captureScreenshot", {"format": "png"}, session=session, timeout=left
            )
        except ViewerScreenshotError as err:
            if "timed out" not in str(err):
                raise
            break
        last = base64.b64decode(shot["data"])
        if _passes(image_stats(last)) and shows(last):
            if not settled:
                return last
            passing += 1
            if (previous is not None and _same_picture(previous, last)) or passing >= 4:
                return last
        else:
            passing = 0
        previous = last
    if last is None:
        raise ViewerScreenshotError("the viewer did not render in time: no capture was taken")
    failed_png.write_bytes(last)
    raise ViewerScreenshotError(
        f"the viewer did not render the recording in time; the last capture "
        f"{image_stats(last)} is in {failed_png}"
    )


def screenshot_recording(
    rrd: Path,
    png: Path,
    width: int = 1600,
    height: int = 1000,
    timeout: float = 90.0,
    shows: Callable[[bytes], bool] = lambda _: True,
    settled: bool = True,
) -> Path:
    """Render ``rrd`` in the Rerun web viewer and write a ``width`` x ``height`` PNG to ``png``.

    Returns ``png``. Waits until a capture passes :func:`image_is_not_blank` and ``shows`` (what
    the caller needs to see: a viewer still loading or playing a recording draws only part of it)
    and the next one (0.75 s later) is identical, i.e. the viewer has drawn the data and settled.
    Raises :class:`ViewerScreenshotError` (with the page's console errors and both programs' logs)
    if Chromium is missing or nothing is drawn within ``timeout`` seconds; the last capture is
    then kept next to ``png`` as ``<name>.failed.png``. With ``settled`` false the first capture
    that passes both checks is taken, without waiting for the next (a caller whose ``shows`` is
    everything it checks: each capture at 1000 x 625 is some 5 s of a loaded core).
    """
    rrd = Path(rrd).resolve()
    png = Path(png)
    if not rrd.is_file():
        raise FileNotFoundError(rrd)
    chromium = browser_available()
    if chromium is None:
        raise ViewerScreenshotError(f"no Chromium found; {INSTALL_HINT}")
    deadline = time.monotonic() + timeout
    png.parent.mkdir(parents=True, exist_ok=True)

    server: subprocess.Popen[bytes] | None = None
    browser: subprocess.Popen[bytes] | None = None
    cdp: _Cdp | None = None
    session: str | None = None
    with tempfile.TemporaryDirectory(prefix="rerun-shot-") as tmp_name:
        tmp = Path(tmp_name)
        server_log = tmp / "rerun.log"
        browser_log = tmp / "chromium.log"
        try:
            web_port = _free_port()
            grpc_port = _free_port()
            while grpc_port == web_port:
                grpc_port = _free_port()
            env = dict(os.environ)
            env["CI"] = env.get("CI") or "1"  # the rerun binary sends no analytics on CI
            env["XDG_CONFIG_HOME"] = str(tmp / "xdg-config")  # and leaves ~/.config alone
            env["XDG_DATA_HOME"] = str(tmp / "xdg-data")
            with server_log.open("wb") as out:
                server = subprocess.Popen(
                    [
                        rerun_binary(),
                        "--serve-web",
                        str(rrd),
                        "--bind",
                        "127.0.0.1",
                        "--port",
                        str(grpc_port),
                        "--web-viewer-port",
                        str(web_port),
                    ],
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    env=env,
                    start_new_session=True,
                )
            _wait_for_port(web_port, server, deadline, server_log)
            _wait_for_port(grpc_port, server, deadline, server_log)

            profile = tmp / "profile"
            profile.mkdir()
            browser, cdp = _start_chromium(
                chromium, chromium_args(profile, width, height), browser_log
            )
            session = _attach_page(cdp, deadline)
            # Runtime stays disabled while loading: the viewer logs ~10k debug lines to the
            # console, and relaying them over CDP slows the load down by about half.
            cdp.call("Page.enable", session=session)
            cdp.call(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
                session=session,
            )
            cdp.call("Page.navigate", {"url": viewer_url(web_port, grpc_port)}, session=session)
            failed_png = png.with_name(png.stem + ".failed.png")
            png.write_bytes(
                _wait_for_render(cdp, session, deadline, failed_png, shows, settled)
            )
            return png
        except ViewerScreenshotError as err:
            details = [str(err)]
            if cdp is not None and session is not None:
                with contextlib.suppress(Exception):  # replays the console messages kept so far
                    cdp.call("Runtime.enable", session=session, timeout=10.0)
                details += cdp.console_lines()
            for log in (server_log, browser_log):
                if log.exists():
                    text = re.sub(r"\x1b\[[0-9;]*m", "", log.read_text(errors="replace"))
                    lines = text.splitlines()
                    lines = [line for line in lines if "dbus" not in line]  # no bus: harmless
                    details.append(f"--- {log.name} (tail) ---")
                    details += lines[-25:]
            raise ViewerScreenshotError("\n".join(details)) from None
        finally:
            if cdp is not None and browser is not None and browser.poll() is None:
                with contextlib.suppress(Exception):
                    cdp.call("Browser.close", timeout=5.0)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    browser.wait(timeout=5.0)
            if cdp is not None:
                cdp.close()
            _stop(browser)
            _stop(server)
