"""A hub for LCM's ``tcpq://`` transport: LCM between processes without a multicast group.

LCM's ``tcpq`` provider (in the C library Drake bundles) connects each process to one TCP
server, which relays every published message to the clients subscribed to its channel.
LCM ships that server only in Java (``lcm.lcm.TCPService``); :class:`LcmHub` is the same
relay in Python, on a loopback address by default. Its protocol, all integers big-endian
uint32: the client sends ``0x287617fb`` and the version ``0x0100``, the hub answers
``0x287617fa`` and the version; then frames ``[type, channel length, channel]``, with
``[data length, data]`` after them for a publish (type 1), none for subscribe (2) and
unsubscribe (3). A subscription's channel is a regular expression matched against the
whole channel name, as LCM's own subscriptions are.

The hub runs on one thread with ``selectors``; it turns Nagle's algorithm off and
acknowledges at once on its sockets, so a message crosses it in tens of microseconds. It
never waits for a client: what a client does not read yet is queued for it, up to
``max_queued`` bytes, and messages beyond that are dropped for that client (counted in
``dropped``), as LCM's UDP transport drops what a slow reader misses. A client process
aborts when its hub goes away (LCM's tcpq provider does), so the hub must outlive the
processes it serves. ``drake-lmpc lcm-hub`` runs one.
"""

from __future__ import annotations

import re
import selectors
import socket
import struct
import time

__all__ = ["LcmHub", "MAGIC_CLIENT", "MAGIC_SERVER"]

MAGIC_SERVER, MAGIC_CLIENT, VERSION = 0x287617FA, 0x287617FB, 0x0100
_PUBLISH, _SUBSCRIBE, _UNSUBSCRIBE = 1, 2, 3
_HEADER = struct.Struct(">II")
_LENGTH = struct.Struct(">I")


class _Client:
    __slots__ = ("sock", "buf", "greeted", "subs", "out")

    def __init__(self, sock):
        self.sock, self.buf, self.greeted, self.subs = sock, bytearray(), False, []
        self.out = bytearray()  # frames not yet taken by the client


class LcmHub:
    """The relay of the module doc, listening on ``host:port`` (port 0: any free one;
    :attr:`url` is the ``tcpq://`` URL that reaches it)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 7700, max_queued: int = 1 << 20):
        self._server = socket.create_server((host, port), reuse_port=False)
        self._server.setblocking(False)
        self.host, self.port = self._server.getsockname()[:2]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._server, selectors.EVENT_READ, None)
        self._clients: list[_Client] = []
        self.relayed = 0  # messages delivered (or queued) to a subscriber
        self.dropped = 0  # messages dropped for a client that did not read them
        self.max_queued = int(max_queued)
        self._closed = False

    @property
    def url(self) -> str:
        return f"tcpq://{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        return len(self._clients)

    def serve(self, duration: float | None = None, timeout: float = 0.1) -> None:
        """Relay until :meth:`close` (from a signal handler or another thread) or for
        ``duration`` seconds."""
        end = None if duration is None else time.monotonic() + duration
        while not self._closed and (end is None or time.monotonic() < end):
            for key, events in self._selector.select(timeout):
                if key.data is None:
                    self._accept()
                    continue
                if events & selectors.EVENT_WRITE:
                    self._flush(key.data)
                if events & selectors.EVENT_READ and key.data in self._clients:
                    self._read(key.data)

    def close(self) -> None:
        self._closed = True
        for c in list(self._clients):
            self._drop(c)
        self._selector.close()
        self._server.close()

    # ------------------------------------------------------------------ clients
    def _accept(self) -> None:
        sock, _ = self._server.accept()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        client = _Client(sock)
        self._clients.append(client)
        self._selector.register(sock, selectors.EVENT_READ, client)
        self._send(client, _HEADER.pack(MAGIC_SERVER, VERSION))

    def _drop(self, client: _Client) -> None:
        if client in self._clients:
            self._clients.remove(client)
            self._selector.unregister(client.sock)
            client.sock.close()

    def _send(self, client: _Client, frame: bytes) -> bool:
        """``frame`` to ``client`` now if its socket takes it, else queued; False if it
        was dropped (the client's queue is full, or the client is gone)."""
        if client.out:
            if len(client.out) + len(frame) > self.max_queued:
                self.dropped += 1
                return False
            client.out += frame
            return True
        try:
            sent = client.sock.send(frame)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._drop(client)
            return False
        if sent < len(frame):
            client.out += frame[sent:]
            self._selector.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE,
                                  client)  # fmt: skip
        return True

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.out)
        except BlockingIOError:
            return
        except OSError:
            self._drop(client)
            return
        del client.out[:sent]
        if not client.out:
            self._selector.modify(client.sock, selectors.EVENT_READ, client)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(1 << 16)
            # acknowledge now: the client's many small writes wait on it (Nagle)
            client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        client.buf += data
        try:
            self._frames(client)
        except ValueError:
            self._drop(client)

    def _frames(self, client: _Client) -> None:
        b = client.buf
        while True:
            if not client.greeted:
                if len(b) < 8:
                    return
                magic, _version = _HEADER.unpack_from(b)
                if magic != MAGIC_CLIENT:
                    raise ValueError("not an LCM tcpq client")
                del b[:8]
                client.greeted = True
            if len(b) < 8:
                return
            kind, n = _HEADER.unpack_from(b)
            if kind == _PUBLISH:
                if len(b) < 12 + n:
                    return
                (m,) = _LENGTH.unpack_from(b, 8 + n)
                if len(b) < 12 + n + m:
                    return
                channel = bytes(b[8 : 8 + n]).decode()
                frame = bytes(b[: 12 + n + m])
                del b[: 12 + n + m]
                self._relay(channel, frame)
            elif kind in (_SUBSCRIBE, _UNSUBSCRIBE):
                if len(b) < 8 + n:
                    return
                pattern = bytes(b[8 : 8 + n]).decode()
                del b[: 8 + n]
                if kind == _SUBSCRIBE:
                    client.subs.append(re.compile(pattern))
                else:
                    for i, p in enumerate(client.subs):
                        if p.pattern == pattern:
                            del client.subs[i]
                            break
            else:
                raise ValueError(f"unknown LCM tcpq frame type {kind}")

    def _relay(self, channel: str, frame: bytes) -> None:
        for c in list(self._clients):
            if any(p.fullmatch(channel) for p in c.subs) and self._send(c, frame):
                self.relayed += 1
