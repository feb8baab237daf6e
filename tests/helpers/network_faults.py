"""Network faults on demand: a TCP proxy that can freeze its links, a listener that never answers.

:class:`FreezableProxy` forwards connections to a real server; :meth:`~FreezableProxy.freeze` stops
passing bytes either way while keeping every socket open — to the client the server has gone silent,
exactly like a frozen link or a stopped server (nothing is refused or reset, so only timeouts help).
:meth:`~FreezableProxy.thaw` resumes forwarding, held bytes included.
"""

from __future__ import annotations

import socket
import threading
from types import TracebackType
from typing import Self


class FreezableProxy:
    """Forward ``127.0.0.1:<port>`` to ``target``; freeze and thaw every link at will."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self._running = threading.Event()
        self._running.set()
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        self._lock = threading.Lock()
        self._server = socket.socket()
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(64)
        self.port: int = self._server.getsockname()[1]
        threading.Thread(target=self._accept, name="proxy-accept", daemon=True).start()

    def freeze(self) -> None:
        """Stop forwarding (both directions, every link, new ones too); sockets stay open."""
        self._running.clear()

    def thaw(self) -> None:
        self._running.set()

    def close(self) -> None:
        self._closed.set()
        self._running.set()
        self._server.close()
        with self._lock:
            for sock in self._sockets:
                try:
                    sock.close()
                except OSError:
                    pass

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target, timeout=5)
                upstream.settimeout(None)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._sockets += [client, upstream]
            for source, sink in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(source, sink), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        try:
            while True:
                self._running.wait()  # frozen: read nothing, so nothing is acknowledged upstream either
                data = source.recv(65536)
                if not data:
                    break
                self._running.wait()
                if self._closed.is_set():
                    break
                sink.sendall(data)
        except OSError:
            pass
        finally:
            try:
                sink.shutdown(socket.SHUT_WR)
            except OSError:
                pass


class SilentListener:
    """A port that accepts TCP connections (the kernel completes the handshake) and never says a word."""

    def __init__(self) -> None:
        self._server = socket.socket()
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(64)
        self.port: int = self._server.getsockname()[1]

    def close(self) -> None:
        self._server.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
