"""The simulated endoscope as a stream: MJPEG over HTTP on the loopback address only.

`lapdrake sim-driver` renders the endoscope inside the simulated rig; the hardware diagram's capture
(lapdrake.hardware.capture, `cv2.VideoCapture` on a stream URL) opens it as it would a capture card's
network stream. `MjpegServer()` binds 127.0.0.1 (never another address) on a free port; `url` is what
the hardware scenario's `capture_device` names. `offer(index, rgb)` JPEG-encodes a new frame (a frame
index already offered is ignored) and wakes every client; each client's thread writes
`multipart/x-mixed-replace` parts, the newest frame each time (a slow client skips frames, as a capture
card drops them), so a client never makes the simulator wait.
"""

from __future__ import annotations

import http.server
import socketserver
import threading

LOOPBACK = "127.0.0.1"
BOUNDARY = b"lapdrakeframe"


def loopback_port(url: str) -> int | None:
    """The port of a loopback MJPEG URL such as `MjpegServer.url` (http://127.0.0.1:PORT/...), else None:
    how a hardware scenario's `capture_device` tells the sim-driver where to serve its stream."""
    from urllib.parse import urlsplit
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        return None
    return port if parts.scheme == "http" and parts.hostname in (LOOPBACK, "localhost") and port else None


class _Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
    daemon_threads = True
    allow_reuse_address = True


class MjpegServer:
    def __init__(self, port: int = 0, quality: int = 90):
        import cv2
        self._cv2, self._quality = cv2, int(quality)
        self._cond = threading.Condition()
        self._jpeg, self._index, self._closed = None, -1, False
        self.frames = 0
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY.decode()}")
                self.send_header("Cache-Control", "no-cache")
                self.end_headers()
                last = -1
                try:
                    while True:
                        with server._cond:
                            server._cond.wait_for(lambda: server._index != last or server._closed, timeout=1.0)
                            if server._closed:
                                return
                            if server._index == last:
                                continue
                            jpeg, last = server._jpeg, server._index
                        self.wfile.write(b"--" + BOUNDARY + b"\r\nContent-Type: image/jpeg\r\nContent-Length: "
                                         + str(len(jpeg)).encode() + b"\r\n\r\n" + jpeg + b"\r\n")
                        self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError, OSError):
                    return

            def log_message(self, *args):
                pass

        self._server = _Server((LOOPBACK, int(port)), Handler)
        self._thread = threading.Thread(target=self._server.serve_forever, name="lapdrake-mjpeg", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/endoscope.mjpg"

    def offer(self, index: int, rgb) -> bool:
        """A new frame (RGB uint8), unless `index` was the last one offered."""
        if index == self._index or rgb is None:
            return False
        ok, jpeg = self._cv2.imencode(".jpg", rgb[:, :, ::-1], [self._cv2.IMWRITE_JPEG_QUALITY, self._quality])
        if not ok:
            return False
        with self._cond:
            self._jpeg, self._index = jpeg.tobytes(), int(index)
            self.frames += 1
            self._cond.notify_all()
        return True

    def close(self):
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._server.shutdown()
        self._server.server_close()
