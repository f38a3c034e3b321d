"""The live viewer: a MeshCat server bound to 127.0.0.1, in a background thread.

:class:`Server` starts MeshCat's web and ZeroMQ server in this process, listening on the
loopback address only. :func:`run_viewer` serves a scene until Ctrl-C (``wholearm replay``).
"""

from __future__ import annotations

import contextlib
import io
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

from ..exceptions import ParameterError, WholearmError
from ._common import require_meshcat


def _bridge_class() -> type:
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        """MeshCat's server with its web server bound to 127.0.0.1 only.

        MeshCat 0.3.2 listens on every address; here ``listen`` gets the loopback address.
        """

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.http_servers: list = []
            super().__init__(*args, **kwargs)

        def make_app(self) -> Any:
            app = super().make_app()
            listen = app.listen

            def listen_loopback(port: int, **kw: Any) -> Any:
                server = listen(port, address="127.0.0.1", **kw)
                self.http_servers.append(server)
                return server

            app.listen = listen_loopback
            return app

    return LoopbackBridge


class Server:
    """A MeshCat server on 127.0.0.1, run in a background thread of this process.

    Args:
        port: the web port (default: the first free one from 7000 on).

    Use it as a context manager, or call :meth:`close`. ``url`` is the viewer's address.

    Raises:
        ParameterError: a port outside 1 .. 65535.
        WholearmError: MeshCat missing, or the server cannot start (port in use).

    """

    def __init__(self, port: int | None = None):
        require_meshcat()
        if port is not None and not (0 < int(port) < 65536):
            raise ParameterError(f"port must be in 1 .. 65535, got {port}")
        self._bridge: Any = None
        self._client: Any = None
        ready: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(port, ready),
                                        name="wholearm-meshcat", daemon=True)
        self._thread.start()
        item = ready.get(timeout=60)
        if isinstance(item, BaseException):
            self._thread.join(timeout=5)
            where = f"port {port}" if port is not None else "a port"
            raise WholearmError(f"cannot start the MeshCat server on 127.0.0.1, {where}: "
                                f"{item}") from None
        self.url: str = item[0]
        self.zmq_url: str = item[1]

    def _run(self, port: int | None, ready: queue.Queue) -> None:
        import asyncio

        import zmq

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                bridge = _bridge_class()(zmq_url="tcp://127.0.0.1:*", host="127.0.0.1",
                                         port=port)
            endpoint = bridge.zmq_socket.getsockopt_string(zmq.LAST_ENDPOINT)
        except Exception as exc:  # port in use, no permission, ...
            ready.put(exc)
            loop.close()
            return
        self._bridge = bridge
        ready.put((bridge.web_url, endpoint))
        bridge.ioloop.start()
        bridge.ioloop.close(all_fds=True)

    def visualizer(self) -> Any:
        """A ``meshcat.Visualizer`` connected to this server (one per server)."""
        import meshcat

        if self._client is None:
            with contextlib.redirect_stdout(io.StringIO()):
                self._client = meshcat.Visualizer(zmq_url=self.zmq_url)
        return self._client

    def close(self) -> None:
        """Stop the server: close its sockets and end its thread."""
        bridge, self._bridge = self._bridge, None
        if self._client is not None:
            self._client.window.zmq_socket.close(linger=0)
            self._client = None
        if bridge is None:
            return

        def shutdown() -> None:
            for s in bridge.http_servers:
                s.stop()
            for ws in list(bridge.websocket_pool):
                ws.close()
            bridge.zmq_stream.close(linger=0)
            bridge.ioloop.stop()

        bridge.ioloop.add_callback(shutdown)
        self._thread.join(timeout=10)

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(port: int | None = None) -> Server:
    """Start a MeshCat server bound to 127.0.0.1 (see :class:`Server`)."""
    return Server(port)


def run_viewer(show: Callable[[Any], object], port: int | None = None,
               wait: bool = True) -> None:
    """Serve a scene on 127.0.0.1 until Ctrl-C or SIGTERM.

    Prints the viewer's address on stdout, then calls ``show(visualizer)`` to send the scene
    (for example :meth:`wholearm.viz.Replay.show`). With ``wait`` false it returns once the
    scene is sent.
    """

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    old = {}
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops the viewer even when started with SIGINT ignored (a background job);
        # SIGTERM stops it the same clean way.
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        with serve(port) as server:
            print(server.url, flush=True)
            show(server.visualizer())
            if not wait:
                return
            print("wholearm: MeshCat viewer running; press Ctrl-C to stop", file=sys.stderr,
                  flush=True)
            try:
                while True:
                    time.sleep(0.2)
            except KeyboardInterrupt:
                print("wholearm: viewer stopped", file=sys.stderr, flush=True)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
