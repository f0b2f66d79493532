"""Watch a run live in a browser: Rerun's web viewer, on loopback only.

The Rerun SDK's own servers (``rr.serve_grpc``, ``rr.serve_web_viewer``, ``rr.server.Server``)
listen on every interface (0.0.0.0) and take no address, so the bundled ``rerun`` binary is
started as a child instead, with ``--serve-web --bind 127.0.0.1``: a gRPC server that buffers
the recording for late viewers, and the web viewer's page, both on 127.0.0.1. This process
logs into it over gRPC as the run goes (:meth:`WebViewer.log`); a browser opening
:attr:`WebViewer.url` sees the recording as it is made. The child lives in its own process
group and is stopped by :meth:`WebViewer.close` (also on Ctrl-C).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Iterable
from urllib.parse import quote

from atm4d.common.errors import ConfigError

HOST = "127.0.0.1"


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=0.2):
            return True
    except OSError:
        return False


class WebViewer:
    """The ``rerun --serve-web`` child and the recording stream logging into it."""

    def __init__(self, web_port: int = 0, *, start_timeout_s: float = 30.0) -> None:
        if web_port:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                try:
                    s.bind((HOST, int(web_port)))
                except OSError as exc:  # else the page of whatever listens there would be shown
                    raise RuntimeError(f"port {web_port} on {HOST} is not free: {exc.strerror}") from None
        self.web_port = int(web_port) or free_port()
        self.grpc_port = free_port()
        while self.grpc_port == self.web_port:
            self.grpc_port = free_port()
        from atm4d.common.outputs.rerun_render import rerun_cli_command

        cmd = [*rerun_cli_command(), "--serve-web", "--bind", HOST, "--port", str(self.grpc_port),
               "--web-viewer-port", str(self.web_port)]
        self._err = tempfile.TemporaryFile()  # not a pipe: a chatty child must never block on it
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=self._err, start_new_session=True)
        self.rec = None
        self._colors: dict[str, int] = {}
        self._scene = True
        end = time.monotonic() + start_timeout_s
        while not (_listening(self.grpc_port) and _listening(self.web_port)):
            if self.proc.poll() is not None:
                self._err.seek(0)
                err = self._err.read().decode(errors="replace").strip()
                raise RuntimeError(f"the Rerun web viewer exited with {self.proc.returncode}: {err[-300:]}")
            if time.monotonic() > end:
                self.close()
                raise RuntimeError(f"the Rerun web viewer did not listen within {start_timeout_s:g} s")
            time.sleep(0.1)
        import rerun as rr

        from atm4d.common.outputs.rerun_render import default_blueprint

        self.rec = rr.RecordingStream("atm4d")
        self.rec.connect_grpc(self.grpc_url, default_blueprint=default_blueprint())

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{HOST}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The page to open: the web viewer, connected to this run's stream."""
        return f"http://{HOST}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def log(self, records: Iterable) -> None:
        """Log more records into the live recording (a UAV keeps its colour across calls)."""
        if self.rec is None:
            return
        records = list(records)
        for r in records:
            uav = getattr(r, "uav_id", None)
            if uav is not None and uav not in self._colors:
                self._colors[uav] = len(self._colors)
        from atm4d.common.outputs.rerun_render import log_records

        log_records(self.rec, records, scene=self._scene, color_index=self._colors)
        self._scene = False
        self.rec.flush()

    def close(self) -> None:
        """Disconnect and stop the child (SIGTERM to its group, then SIGKILL)."""
        if self.rec is not None:
            try:
                self.rec.disconnect()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
            self.rec = None
        if self.proc.poll() is None:
            for sig, wait_s in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        self._err.close()

    def __enter__(self) -> "WebViewer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_viewer(port: int | None) -> WebViewer | None:
    """The viewer of ``--serve-web [PORT]`` (None: not asked), its address printed on stderr;
    ConfigError (exit 2, before any work) if it cannot start."""
    if port is None:
        return None
    if not 0 <= int(port) <= 65535:
        raise ConfigError(f"--serve-web: not a port: {port}")
    try:
        viewer = WebViewer(int(port))
    except (RuntimeError, OSError, FileNotFoundError) as exc:
        raise ConfigError(f"--serve-web: cannot start Rerun's web viewer: {exc}") from None
    print(f"watch it live: {viewer.url}", file=sys.stderr, flush=True)
    return viewer


def serve_until_interrupted(viewer: WebViewer) -> None:
    """Keep serving the finished recording until Ctrl-C (the run is complete: that is no error)."""
    try:  # entered before the line is printed: a Ctrl-C right after it is caught too
        print(f"serving the recording at {viewer.url}; Ctrl-C to stop", file=sys.stderr, flush=True)
        while viewer.proc.poll() is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    # the run is complete and the user asked to stop: a second delivery of that Ctrl-C (the Rerun
    # SDK's own handler may pass it on late) must not turn the finished run into an error
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    viewer.close()


class RecordsTail:
    """Follow the JSON-lines record files of a folder (a swarm's processes write them as they
    go) and log every new complete record into ``viewer``, every ``every_s``, until closed."""

    def __init__(self, folder: Path, viewer: WebViewer, every_s: float = 0.5,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.folder, self.viewer, self.every_s = Path(folder), viewer, every_s
        self.on_error = on_error
        self._done: dict[Path, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="atm4d-records-tail", daemon=True)
        self._thread.start()

    def poll(self) -> int:
        """Log what is new; returns how many records were logged."""
        from atm4d.common.outputs.records import read_records

        new = []
        for path in sorted(self.folder.glob("*.jsonl")):
            try:
                recs = read_records(path, strict=False)  # a half-written last line is left for later
            except OSError:
                continue
            start = self._done.get(path, 0)
            new.extend(recs[start:])
            self._done[path] = len(recs)
        if new:
            self.viewer.log(new)
        return len(new)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.poll()
            except Exception as exc:  # noqa: BLE001 - the live view must not break the run
                if self.on_error is not None:
                    self.on_error(f"live view: {type(exc).__name__}: {exc}")
                return

    def close(self) -> None:
        """Stop following, after logging what is left."""
        self._stop.set()
        self._thread.join(5.0)
        self.poll()
