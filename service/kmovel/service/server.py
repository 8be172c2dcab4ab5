"""The KCA/1 TCP listener: one thread per controller connection, one reply per request.

A connection is closed after any ERROR reply (malformed, truncated, oversized or
wrong-version input, or a request the runtime refuses), after BYE, on EOF, and when a
request does not complete within ``read_timeout``. Other connections are unaffected: the
only shared state is the runtime, whose worker computes the connections' cycles one at a
time in arrival order.

Every JOINTS is answered within ``cycle_timeout`` of its first byte reaching the socket
(``Runtime.cycle_within``). A reply decided in time is sent by the runtime's worker
thread itself (a non-blocking send; what a full socket buffer cannot take is sent by the
connection's thread); HOLD 8 on the deadline is sent by the connection's thread. Never
both: the job is claimed once (``cycle_job``). Each connection has a request quota
(``max_request_rate``); requests above it are answered HOLD 8 without touching the
pipeline. When every slot is taken, a new connection evicts an over-quota connection, else
the longest idle one (idle at least ``evict_idle_after``): forgotten sockets cannot lock
the controller out.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time

from kmovel.errors import ProtocolError
from kmovel.protocol import codec
from kmovel.protocol.messages import Bye, Joints, Offset, Reason, Status
from kmovel.service.fairness import RequestQuota

log = logging.getLogger(__name__)

_DRAIN_S = 0.05  # after an ERROR reply: time given to the peer to read it before close


class _Closed(Exception):
    """The peer closed (or reset) the connection."""


class _Conn:
    """One controller connection's bookkeeping (for quota and eviction)."""

    def __init__(self, sock: socket.socket, quota: RequestQuota):
        self.sock = sock
        self.quota = quota
        self.busy = False  # inside a request (reading, computing or replying)
        self.last_active = time.monotonic()
        self.evicted = False


class _Delivery:
    """Sends one reply from the runtime's worker thread without ever blocking it.

    The reply goes out with one non-blocking send; what the socket buffer cannot take
    (a peer that stopped reading) is left in ``rest`` for the connection's own thread,
    which blocks on it alone.
    """

    __slots__ = ("sock", "called", "rest", "failed")

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.called = False
        self.rest = b""
        self.failed = False

    def __call__(self, reply) -> None:
        data = codec.encode(reply)
        self.called = True
        try:
            n = self.sock.send(data, socket.MSG_DONTWAIT)
        except BlockingIOError:
            n = 0
        except OSError:
            self.failed = True
            return
        self.rest = data[n:]


class ControllerServer:
    """Serve KCA/1 for ``runtime`` on ``host:port`` (port 0 picks a free one: see ``port``).

    Parameters
    ----------
    runtime : kmovel.service.runtime.Runtime
    host, port : bind address
    allow : addresses or networks ("10.0.0.0/8") admitted; "*" admits everyone
    read_timeout : s a started request may take to arrive completely
    idle_timeout : s a connection may sit between requests (0: forever)
    max_clients : connections served at once; beyond that a new one evicts an idle or
        over-quota connection, else it is closed at accept
    evict_idle_after : s idle before a connection may be evicted for a new one
    max_request_rate : requests per second per connection (0: unlimited)
    """

    def __init__(
        self,
        runtime,
        host: str = "127.0.0.1",
        port: int = 6520,
        allow=("127.0.0.1", "::1"),
        read_timeout: float = 2.0,
        idle_timeout: float = 0.0,
        max_clients: int = 16,
        evict_idle_after: float = 1.0,
        max_request_rate: float = 0.0,
    ):
        self.runtime = runtime
        self.host = host
        self._port = port
        self._allow_any = "*" in allow
        self._allow = [ipaddress.ip_network(a, strict=False) for a in allow if a != "*"]
        self.read_timeout = read_timeout
        self.idle_timeout = idle_timeout
        self.max_clients = max_clients
        self.evict_idle_after = evict_idle_after
        self.max_request_rate = max_request_rate
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._conns: dict[socket.socket, _Conn] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()

    @classmethod
    def from_settings(cls, runtime, settings) -> ControllerServer:
        c = settings.controller
        return cls(
            runtime,
            c.host,
            c.port,
            c.allow,
            c.read_timeout,
            c.idle_timeout,
            c.max_clients,
            c.evict_idle_after,
            c.max_request_rate,
        )

    @property
    def port(self) -> int:
        """The bound port (valid after ``start``)."""
        if self._sock is None:
            return self._port
        return self._sock.getsockname()[1]

    def start(self) -> ControllerServer:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.host, self._port))
        sock.listen(64)
        sock.settimeout(0.2)  # lets the accept loop notice stop()
        self._sock = sock
        self._thread = threading.Thread(target=self._accept_loop, name="kca-accept", daemon=True)
        self._thread.start()
        self.runtime.controller_listening = True
        log.info("KCA/1 listening on %s:%d", self.host, self.port)
        return self

    def stop(self) -> None:
        self._stopping.set()
        self.runtime.controller_listening = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------------------ accept
    def _allowed(self, addr: str) -> bool:
        if self._allow_any:
            return True
        try:
            ip = ipaddress.ip_address(addr.split("%", 1)[0])
        except ValueError:
            return False
        if ip.version == 6 and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return any(ip in net for net in self._allow)

    def _accept_loop(self) -> None:
        while not self._stopping.is_set():
            try:
                conn, peer = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stopping.is_set():
                    return
                log.exception("accept failed")
                time.sleep(0.05)
                continue
            if not self._allowed(peer[0]):
                self.runtime.reject("controller", "not_allowed")
                log.warning("refused controller connection from %s", peer[0])
                conn.close()
                continue
            state = _Conn(conn, RequestQuota(self.max_request_rate, self.runtime.clock))
            with self._lock:
                victim = self._victim() if len(self._conns) >= self.max_clients else None
                full = len(self._conns) >= self.max_clients and victim is None
                if victim is not None:
                    victim.evicted = True
                    del self._conns[victim.sock]
                if not full:
                    self._conns[conn] = state
            if victim is not None:
                self.runtime.reject("controller", "evicted")
                log.info("evicted an idle or over-quota controller connection")
                try:
                    victim.sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            if full:
                self.runtime.reject("controller", "too_many_clients")
                conn.close()
                continue
            self.runtime.metrics.connections.inc()
            threading.Thread(
                target=self._serve,
                args=(state, peer),
                name=f"kca-{peer[0]}:{peer[1]}",
                daemon=True,
            ).start()

    def _victim(self) -> _Conn | None:
        """The connection a new one may replace: over quota first, then the longest idle."""
        now = time.monotonic()
        idle = [c for c in self._conns.values() if not c.busy]
        over = [c for c in idle if c.quota.over]
        if over:
            return over[0]
        idle = [c for c in idle if now - c.last_active >= self.evict_idle_after]
        return min(idle, key=lambda c: c.last_active) if idle else None

    # ------------------------------------------------------------------------------- serve
    def _serve(self, state: _Conn, peer) -> None:
        conn = state.sock
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            while not self._stopping.is_set() and not state.evicted:
                if not self._one_request(state):
                    break
        except _Closed:
            pass
        except Exception:  # a bug must not take the listener down
            log.exception("controller connection %s failed", peer)
        finally:
            with self._lock:
                if self._conns.get(conn) is state:
                    del self._conns[conn]
            self.runtime.metrics.connections.dec()
            conn.close()

    def _one_request(self, state: _Conn) -> bool:
        """Read, answer one request. False: close the connection."""
        conn = state.sock
        state.busy = False
        state.last_active = time.monotonic()
        conn.settimeout(self.idle_timeout or None)
        try:
            first = conn.recv(codec.HEADER_BYTES)
        except TimeoutError:
            return False
        except OSError:
            raise _Closed from None
        if not first:
            return False  # clean EOF between requests
        t_recv = self.runtime.clock()
        state.busy = True
        deadline = time.monotonic() + self.read_timeout
        buf = bytearray(first)
        try:
            self._fill(conn, buf, codec.LENGTH.size, deadline)
            (length,) = codec.LENGTH.unpack_from(buf)
            if length >= codec.MIN_LENGTH:
                self._fill(conn, buf, codec.HEADER_BYTES, deadline)
            codec.check_length(length)
            self._fill(conn, buf, codec.LENGTH.size + length, deadline)
            msg = codec.decode(bytes(buf))
        except TimeoutError:
            self._refuse(conn, codec.peek_header(buf), Reason.MALFORMED_REQUEST, "timeout")
            return False
        except ProtocolError as e:
            self._refuse(conn, codec.peek_header(buf), e.reason, str(e))
            return False
        if isinstance(msg, Joints):
            out = _Delivery(conn)
            reply = self._answer_joints(state, msg, t_recv, out)
            if out.failed:
                raise _Closed
            if out.rest or not out.called:  # the rest of it, or HOLD 8 sent here
                conn.settimeout(self.read_timeout)
                self._send(conn, out.rest if out.called else codec.encode(reply))
        else:
            reply = self.runtime.handle(msg, t_recv)
            if reply is not None:
                self._send(conn, codec.encode(reply))
        if isinstance(msg, Bye):
            return False
        if reply is not None and getattr(reply, "status", Status.OK) == Status.ERROR:
            self._linger(conn)
            return False
        return True

    def _answer_joints(self, state: _Conn, msg: Joints, t_recv: float, out) -> Offset:
        if not state.quota.take():
            self.runtime.reject("controller", "over_quota")
            self.runtime.metrics.count_reply(Status.HOLD, Reason.OVERLOADED)
            return Offset(
                msg.seq,
                Status.HOLD,
                Reason.OVERLOADED,
                0.0,
                0.0,
                0.0,
                codec.MIN_DISTANCE_NOT_COMPUTED_MM,
                0.0,
                codec.FRAME_AGE_NONE_MS,
            )
        # blocking mode while the worker may send: its MSG_DONTWAIT send then never waits
        state.sock.settimeout(None)
        return self.runtime.cycle_within(msg, t_recv, out)

    def _fill(self, conn: socket.socket, buf: bytearray, n: int, deadline: float) -> None:
        while len(buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            conn.settimeout(left)
            try:
                chunk = conn.recv(n - len(buf))
            except TimeoutError:
                raise
            except OSError:
                raise _Closed from None
            if not chunk:
                self.runtime.reject("controller", "truncated")
                raise _Closed  # EOF mid-request: nobody is left to read a reply
            buf += chunk

    def _refuse(self, conn, header, reason: int, why: str) -> None:
        msg_type, seq = (header[0], header[2]) if header is not None else (None, 0)
        label = "unsupported_version" if reason == Reason.UNSUPPORTED_VERSION else "malformed"
        self.runtime.reject("controller", "timeout" if why == "timeout" else label)
        self.runtime.metrics.count_reply(Status.ERROR, reason)
        log.debug("refusing request: %s", why)
        self._send(conn, codec.error_reply(msg_type, seq, reason))
        self._linger(conn)

    @staticmethod
    def _send(conn, data: bytes) -> None:
        try:
            conn.sendall(data)
        except OSError:
            raise _Closed from None

    @staticmethod
    def _linger(conn) -> None:
        # Half-close and drain briefly, so that closing with unread input does not turn
        # into a TCP reset that destroys the ERROR reply before the peer reads it.
        try:
            conn.shutdown(socket.SHUT_WR)
            conn.settimeout(_DRAIN_S)
            while conn.recv(4096):
                pass
        except OSError:
            pass
