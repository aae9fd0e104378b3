"""A socketcand server (the ASCII protocol python-can's ``socketcand`` interface speaks),
with one in-process bus: every frame a client sends reaches the bus's node (the twin DAQ)
and the other clients; every frame the node sends reaches all clients.

Facts of python-can 4.6's client this server respects: ``< hi >`` and each ``< ok >`` are
read with one ``recv`` and compared exactly, so frames are not streamed to a client until
it has sent its first frame (or 50 ms after ``< rawmode >``); data go out as hex without
spaces and standard ids as exactly 3 hex digits; TCP_NODELAY on every connection.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections.abc import Callable

import can

from core.net import is_loopback

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536
STREAM_AFTER_S = 0.05
#: the bus this server serves (``< open can0 >``); another name is answered ``< error >``
CHANNEL = "can0"
#: a command longer than this without its closing ``>`` ends the connection: the
#: longest valid command (``< send 12345678 8 ... >``) is about 40 characters
MAX_LINE = 4096
#: Linux's TCP_QUICKACK (None elsewhere): set after every read, so that the server never
#: delays its acknowledgement (40 ms) — a client with Nagle's algorithm on holds its
#: next frame until then (python-can's socketcand bus without ``tcp_tune``)
QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)
#: clients served at once; one more is told ``< error >`` and disconnected
MAX_CLIENTS = 8


def frame_text(msg: can.Message) -> str:
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {msg.timestamp or time.time():.6f} {bytes(msg.data).hex().upper()} >"


def parse_send(text: str) -> can.Message | None:
    """``< send ID LEN B0 B1 … >`` (bytes hex, one or two digits) → Message; None if bad."""
    parts = text.strip("<> \n").split()
    if len(parts) < 3 or parts[0] != "send":
        return None
    try:
        can_id = int(parts[1], 16)
        length = int(parts[2], 16)
        data = bytes(int(b, 16) for b in parts[3 : 3 + length])
    except ValueError:
        return None
    if len(data) != length or length > 8:
        return None
    return can.Message(
        arbitration_id=can_id, data=data, is_extended_id=len(parts[1]) > 3, timestamp=time.time()
    )


class _Client:
    def __init__(
        self, server: SocketcandServer, conn: socket.socket, addr: tuple[str, int]
    ) -> None:
        self.server, self.conn, self.addr = server, conn, addr
        self.out: queue.Queue[str | None] = queue.Queue(maxsize=100_000)
        self.streaming = threading.Event()
        self.sent = 0
        self.dropped = 0

    def push(self, text: str) -> None:
        if not self.streaming.is_set():
            return
        try:
            self.out.put_nowait(text)
        except queue.Full:
            self.dropped += 1

    def writer(self) -> None:
        while True:
            item = self.out.get()
            if item is None:
                return
            batch = [item]
            while len(batch) < 512:
                try:
                    nxt = self.out.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self.out.put(None)
                    break
                batch.append(nxt)
            try:
                self.conn.sendall("".join(batch).encode("ascii"))
                self.sent += len(batch)
            except OSError:
                return

    def _commands(self, buf: str) -> tuple[list[str], str]:
        """Complete ``< … >`` commands in ``buf`` and what remains; ValueError when the
        remainder grows past MAX_LINE without a ``>`` (a client flooding the server)."""
        cmds = []
        while True:
            a, b = buf.find("<"), buf.find(">")
            if a < 0 or b < 0:
                break
            if b < a:  # a stray '>' before the next command
                buf = buf[a:]
                continue
            cmds.append(buf[a : b + 1])
            buf = buf[b + 1 :]
        if len(buf) > MAX_LINE:
            raise ValueError(f"a command of more than {MAX_LINE} characters")
        return cmds, buf

    def _recv(self) -> str:
        data = self.conn.recv(4096)
        if not data:
            raise ConnectionError("closed by the client")
        if QUICKACK is not None:  # ack at once: a client that does not disable Nagle
            self.conn.setsockopt(socket.IPPROTO_TCP, QUICKACK, 1)  # waits for this ack
        return data.decode("ascii", "replace")

    def serve(self) -> None:
        c = self.conn
        try:
            c.sendall(b"< hi >")
            buf, raw = "", False
            while not raw:
                cmds, buf = self._commands(buf + self._recv())
                for i, cmd in enumerate(cmds):
                    words = cmd.strip("<> ").split()
                    if words[:1] == ["open"]:
                        if words[1:] == [self.server.channel]:
                            c.sendall(b"< ok >")
                        else:
                            c.sendall(b"< error >")
                            log.info("client %s asked for bus %s", self.addr, " ".join(words[1:]))
                    elif words == ["rawmode"]:
                        c.sendall(b"< ok >")
                        buf = "".join(cmds[i + 1 :]) + buf
                        raw = True
                        break
            threading.Timer(STREAM_AFTER_S, self.streaming.set).start()
            threading.Thread(target=self.writer, daemon=True).start()
            while True:
                cmds, buf = self._commands(buf)
                for cmd in cmds:
                    msg = parse_send(cmd)
                    if msg is not None:
                        self.streaming.set()
                        self.server.from_client(self, msg)
                    else:
                        self.server.counters["bad_commands"] += 1
                buf += self._recv()
        except ValueError as e:
            self.server.counters["dropped_clients"] += 1
            log.warning("client %s disconnected: %s", self.addr, e)
        except (OSError, ConnectionError) as e:
            log.debug("client %s: %s", self.addr, e)
        finally:
            self.out.put(None)
            self.server.detach(self)
            try:
                c.close()
            except OSError:
                pass


class SocketcandServer:
    """TCP server on ``host:port`` (loopback unless ``allow_remote``) for one bus whose
    node is ``node`` (called with every frame a client sends)."""

    def __init__(
        self,
        node: Callable[[can.Message], None],
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        allow_remote: bool = False,
        channel: str = CHANNEL,
    ) -> None:
        if not allow_remote and not is_loopback(host):
            raise ValueError(
                f"{host} is not a loopback address: binding it exposes the "
                "rig's bus; pass --allow-remote to do so on purpose"
            )
        self.node = node
        self.channel = channel
        self.host, self.port = host, port
        self.clients: list[_Client] = []
        self.lock = threading.Lock()
        self.counters: dict[str, int] = {
            "bad_commands": 0,
            "clients_accepted": 0,
            "frames_in": 0,
            "frames_out": 0,
            "refused_clients": 0,
            "dropped_clients": 0,
        }
        self.sock: socket.socket | None = None

    def start(self) -> int:
        """Bind and listen (IPv4 or IPv6, as ``host`` resolves); returns the port.
        OSError names the address when it cannot be bound (in use, not local)."""
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM)
        except socket.gaierror as e:
            raise OSError(f"cannot resolve {self.host!r}: {e.strerror}") from None
        family, _, _, _, address = infos[0]
        s = socket.socket(family, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(address)
            s.listen(MAX_CLIENTS)
        except OSError as e:
            s.close()
            raise OSError(
                f"cannot listen on {self.host} port {self.port}: {e.strerror or e}"
            ) from None
        self.sock = s
        self.port = int(s.getsockname()[1])
        threading.Thread(target=self._accept, daemon=True, name="socketcand-accept").start()
        log.info("socketcand server on %s:%d", self.host, self.port)
        return self.port

    def _accept(self) -> None:
        while self.sock is not None:
            try:
                conn, addr = self.sock.accept()
            except OSError:
                return
            with self.lock:
                full = len(self.clients) >= MAX_CLIENTS
            if full:
                self.counters["refused_clients"] += 1
                log.warning("refusing client %s: %d clients already", addr, MAX_CLIENTS)
                try:
                    conn.sendall(b"< error >")
                    conn.close()
                except OSError:
                    pass
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            cl = _Client(self, conn, addr)
            with self.lock:
                self.clients.append(cl)
                self.counters["clients_accepted"] += 1
            log.info("client %s connected (%d on the bus)", addr, len(self.clients))
            threading.Thread(target=cl.serve, daemon=True).start()

    def detach(self, cl: _Client) -> None:
        with self.lock:
            if cl in self.clients:
                self.clients.remove(cl)
        log.info("client %s left", cl.addr)

    def from_client(self, origin: _Client, msg: can.Message) -> None:
        self.counters["frames_in"] += 1
        self.node(msg)
        text = frame_text(msg)
        with self.lock:
            others = [c for c in self.clients if c is not origin]
        for c in others:
            c.push(text)

    def send(self, msg: can.Message) -> None:
        """A frame from the node to every client."""
        text = frame_text(msg)
        self.counters["frames_out"] += 1
        with self.lock:
            clients = list(self.clients)
        for c in clients:
            c.push(text)

    def close(self) -> None:
        s, self.sock = self.sock, None
        if s:
            s.close()
        with self.lock:
            for c in self.clients:
                c.out.put(None)
                try:
                    c.conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
