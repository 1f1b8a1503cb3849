"""Screenshot the rerun web viewer showing a recording, with no display and no GPU.

Serves the web viewer with ``rerun --serve-web`` and the file over HTTP, opens the viewer in headless
Chromium (WebGL through SwiftShader, a CPU renderer), waits for it to load and
saves a PNG through the Chrome DevTools protocol. Needs ``chromium`` (Debian:
``apt-get install chromium``) and the ``websockets`` package. Used to make
``docs/img/recording/viewer.png``:

    python docs/scripts/screenshot_viewer.py FILE.rrd OUT.png [--wait 30] [--size 1600x1000]

resilbench's default layout opens the viewer paused near the first step; neither
a ``#when=step@N`` URL fragment nor arrow keys sent through DevTools moved the
time cursor reliably here (rerun 0.41), so the step shown is not chosen.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

WEB_PORT, GRPC_PORT, DEBUG_PORT, FILE_PORT = 9090, 9877, 9222, 9091

# A static file server that lets the viewer's page (another origin) fetch the recording.
CORS_SERVER = """
import functools, http.server, sys
class Handler(http.server.SimpleHTTPRequestHandler):
    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()
http.server.ThreadingHTTPServer(("127.0.0.1", int(sys.argv[1])), functools.partial(Handler, directory=sys.argv[2])).serve_forever()
"""


def devtools_page(port: int, timeout: float = 30.0) -> str:
    """The websocket address of the browser's first page, once DevTools answers."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json") as response:
                pages = [p for p in json.load(response) if p.get("type") == "page"]
            if pages:
                return pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("Chromium's DevTools endpoint did not come up")
        time.sleep(0.5)


def main() -> None:
    from websockets.sync.client import connect

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording")
    parser.add_argument("out")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to let the viewer load and render")
    parser.add_argument("--size", default="1600x1000")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if chromium is None:
        sys.exit("needs chromium (apt-get install chromium)")
    rerun = str(Path(sys.executable).parent / "rerun")

    # The viewer alone (`--serve-web` with a URL to view), and the file over plain HTTP: loaded from a
    # file URL the recording is "imported", not a live stream whose newest data the viewer follows.
    files = subprocess.Popen(
        [sys.executable, "-c", CORS_SERVER, str(FILE_PORT), str(Path(args.recording).resolve().parent)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    source = f"http://127.0.0.1:{FILE_PORT}/{Path(args.recording).name}"
    server = subprocess.Popen(
        [rerun, "--serve-web", "--web-viewer-port", str(WEB_PORT), "--port", str(GRPC_PORT), source],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    profile = tempfile.mkdtemp(prefix="chromium-")
    browser = subprocess.Popen(
        [chromium, "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", f"--window-size={width},{height}", f"--remote-debugging-port={DEBUG_PORT}",
         f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        time.sleep(2.0)
        url = f"http://127.0.0.1:{WEB_PORT}/?url={urllib.parse.quote(source, safe='')}&renderer=webgl"
        with connect(devtools_page(DEBUG_PORT), max_size=64 * 2**20) as ws:
            ids = iter(range(1, 1_000_000))

            def call(method: str, **params: object) -> dict:
                request_id = next(ids)
                ws.send(json.dumps({"id": request_id, "method": method, "params": params}))
                while True:
                    message = json.loads(ws.recv())
                    if message.get("id") == request_id:
                        return message.get("result", {})

            call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            time.sleep(args.wait)
            shot = call("Page.captureScreenshot", format="png")
        Path(args.out).write_bytes(base64.b64decode(shot["data"]))
        print(f"wrote {args.out}")
    finally:
        # Each was started in its own session: stop the whole group (the `rerun` script runs a child binary).
        for process in (browser, server, files):
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=30)
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
