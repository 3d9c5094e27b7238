"""The web client's transport: which addresses it may reach, and one deadline per fetch.

:class:`GuardedAdapter` is the requests adapter
:class:`~humanoid_pose.images.sources.http.HttpClient` mounts. Its connections obey a
:class:`Guard`:

* no connection to a non-public address: when a connection is made, the host's
  addresses are checked (loopback, private, link-local, shared, reserved and
  multicast addresses are refused unless listed in ``allowed_networks``, IPv4
  addresses embedded in IPv6 ones included), and the connection goes to the
  address checked, not to a second lookup of the name;
* one deadline over everything a fetch does on the network: every socket is
  registered with the guard's :class:`Watch`, which shuts them down when the
  deadline passes, ending any blocking read (a server dripping headers, or bytes
  inside one large chunk, cannot stall a fetch).

:func:`iter_body` reads a body as it arrives, so the size cap and the deadline are
checked between pieces. By hand: requests and urllib3 offer neither a check of the
address actually connected to (a name that resolves to 127.0.0.1 on the second
lookup) nor a deadline over a whole fetch (their timeouts are per socket operation).
Just over 300 lines: the guard and the deadline share the connections they watch.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from collections.abc import Iterable, Iterator

import requests
import requests.adapters
import urllib3
import urllib3.connection
import urllib3.connectionpool

from humanoid_pose.errors import NetworkError

__all__ = ["AddressRefused", "Budget", "Guard", "GuardedAdapter", "Watch", "iter_body", "resolve"]

_CHUNK_BYTES = 64 * 1024  # Largest piece read at once.
_SMALL_CHUNK_BYTES = 8 * 1024  # Piece size for chunked transfers (see iter_body).
_NAT64 = ipaddress.ip_network("64:ff9b::/96")  # IPv4 addresses embedded in IPv6.


def _embedded_ipv4(ip: ipaddress.IPv4Address | ipaddress.IPv6Address):
    """The IPv4 address an IPv6 one carries (mapped, 6to4, Teredo, NAT64), else itself."""
    if isinstance(ip, ipaddress.IPv6Address):
        if ip.ipv4_mapped is not None:
            return ip.ipv4_mapped
        if ip.sixtofour is not None:
            return ip.sixtofour
        if ip.teredo is not None:
            return ip.teredo[1]
        if ip in _NAT64:
            return ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF)
    return ip


class AddressRefused(Exception):  # noqa: N818 (internal signal)
    """Raised inside urllib3 when a host resolves to a refused address.

    Not an OSError nor a urllib3/requests exception, so neither wraps it nor
    retries it: it comes out of ``Session.get`` as it is.
    """


def resolve(host: str, port: int) -> list[str]:
    """The addresses of a host (a literal address is its own), in resolver order."""
    infos = socket.getaddrinfo(host.strip("[]"), port, 0, socket.SOCK_STREAM)
    return list(dict.fromkeys(str(info[4][0]) for info in infos))


class Budget:
    """Network time left to one fetch, over its hops and retries [s]."""

    def __init__(self, seconds: float) -> None:
        self.total = seconds
        self.spent = 0.0

    def left(self) -> float:
        """Seconds still to spend [s] (negative once overspent)."""
        return self.total - self.spent

    def spend(self, seconds: float) -> None:
        """Count ``seconds`` [s] spent on the network."""
        self.spent += seconds

    def exceeded(self, url: str, hop: int) -> NetworkError:
        """The error of a fetch that ran out of time at redirect hop ``hop``."""
        hops = f", {hop} redirect hop(s) before this one" if hop else ""
        return NetworkError(
            url,
            f"no complete answer within max_time={self.total} s (connecting, headers and "
            f"body{hops})",
        )


class Watch:
    """The deadline of the attempt under way, enforced from a timer thread.

    Every socket the attempt uses is registered (as a duplicate descriptor, so a
    later TLS wrap does not hide it); when the deadline passes they are shut down,
    which makes any read blocked on them return, whatever it was waiting for (a
    connection, a header line, the rest of a chunk).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._timer: threading.Timer | None = None
        self.expired = False
        self.deadline: float | None = None

    def start(self, seconds: float) -> None:
        """Begin an attempt whose sockets are shut down after ``seconds`` [s]."""
        with self._lock:
            self.expired = False
            self.deadline = time.monotonic() + seconds
            self._timer = threading.Timer(max(seconds, 0.0), self._expire)
            self._timer.daemon = True
            self._timer.start()

    def remaining(self) -> float | None:
        """Seconds left to the attempt under way [s], or None when none is."""
        return None if self.deadline is None else self.deadline - time.monotonic()

    def add(self, sock: socket.socket | None) -> None:
        """Register a socket of the attempt under way (shut at once if it has expired)."""
        if sock is None or self.deadline is None:
            return
        try:
            dup = sock.dup()
        except OSError:
            return
        with self._lock:
            self._socks.append(dup)
            if self.expired:
                _shut(dup)

    def stop(self) -> bool:
        """End the attempt; returns whether its deadline had passed."""
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = None
            self.deadline = None
            for sock in self._socks:
                sock.close()
            self._socks.clear()
            return self.expired

    def _expire(self) -> None:
        with self._lock:
            if self.deadline is None:
                return
            self.expired = True
            for sock in self._socks:
                _shut(sock)


def _shut(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


class Guard:
    """Which addresses one client may connect to, and its deadline watch."""

    def __init__(self, allowed_networks: Iterable[str]) -> None:
        self.allowed = tuple(ipaddress.ip_network(n) for n in allowed_networks)
        self.watch = Watch()

    def allows(self, address: str) -> bool:
        """Whether an address may be reached: public, or in an allowed network."""
        ip = ipaddress.ip_address(address.split("%", 1)[0])
        inner = _embedded_ipv4(ip)
        if any(a in net for a in (ip, inner) for net in self.allowed):
            return True
        return all(a.is_global and not a.is_multicast for a in (ip, inner))

    def check(self, host: str, addresses: list[str]) -> None:
        """Refuse a host when any of its addresses is refused (raises AddressRefused)."""
        for address in addresses:
            if self.allows(address):
                continue
            where = (
                f"{address} is"
                if host.strip("[]") == address
                else f"{host} resolves to {address}, which is"
            )
            allowed = ", ".join(str(n) for n in self.allowed) or "none"
            raise AddressRefused(
                f"{where} not a public address (loopback, private, link-local or reserved); "
                f"non-public networks allowed: {allowed}"
            )


def _connection_classes(guard: Guard, check_address: bool) -> dict[str, type]:
    """urllib3 pool classes whose connections obey ``guard``.

    With ``check_address`` (direct connections) each new connection resolves its
    host, refuses it when any address is refused, and connects to the address it
    checked (no second lookup, which a rebinding DNS server could answer
    otherwise). Every connection registers its socket with the deadline watch.
    """

    class _Connection:
        def _new_conn(self):
            if not check_address:
                sock = super()._new_conn()
                guard.watch.add(sock)
                return sock
            host = getattr(self, "_dns_host", self.host)
            try:
                addresses = resolve(host, self.port)
            except OSError:
                return super()._new_conn()  # urllib3 reports the lookup failure.
            guard.check(host, addresses)
            original_host, original_timeout = host, self.timeout
            failure: Exception | None = None
            try:
                for address in addresses:
                    self._dns_host = address
                    left = guard.watch.remaining()
                    if left is not None and isinstance(original_timeout, int | float):
                        self.timeout = max(min(original_timeout, left), 0.001)
                    try:
                        sock = super()._new_conn()
                    except (
                        urllib3.exceptions.NewConnectionError,
                        urllib3.exceptions.ConnectTimeoutError,
                    ) as exc:
                        failure = exc
                        continue
                    guard.watch.add(sock)
                    return sock
            finally:
                self._dns_host, self.timeout = original_host, original_timeout
            raise failure

        def request(self, *args, **kwargs):
            guard.watch.add(self.sock)  # A kept-alive connection: its socket is the old one.
            return super().request(*args, **kwargs)

    class _Http(_Connection, urllib3.connection.HTTPConnection):
        pass

    class _Https(_Connection, urllib3.connection.HTTPSConnection):
        pass

    class _HttpPool(urllib3.connectionpool.HTTPConnectionPool):
        ConnectionCls = _Http

    class _HttpsPool(urllib3.connectionpool.HTTPSConnectionPool):
        ConnectionCls = _Https

    return {"http": _HttpPool, "https": _HttpsPool}


class GuardedAdapter(requests.adapters.HTTPAdapter):
    """A requests adapter whose connections obey a :class:`Guard`."""

    def __init__(self, guard: Guard) -> None:
        self._guard = guard
        super().__init__()

    def init_poolmanager(self, *args, **kwargs) -> None:
        super().init_poolmanager(*args, **kwargs)
        self.poolmanager.pool_classes_by_scheme = _connection_classes(self._guard, True)

    def proxy_manager_for(self, proxy, **kwargs):
        manager = super().proxy_manager_for(proxy, **kwargs)
        if not proxy.lower().startswith("socks"):
            # The proxy is the user's own setting: its address is not checked (the
            # target's name is, in HttpClient._check_proxied_host); the deadline is.
            manager.pool_classes_by_scheme = _connection_classes(self._guard, False)
        return manager


# -------------------------------------------------------------------------- client


def iter_body(resp: requests.Response) -> Iterator[bytes]:
    """Decoded body pieces as they arrive (not waiting for a full chunk).

    ``iter_content`` blocks until a whole chunk has arrived; ``read1`` returns
    what the socket has. Chunked transfers go through ``iter_content`` with small
    chunks (a chunk that never completes is ended by the deadline watch, which
    shuts the socket down).
    """
    raw = resp.raw
    if getattr(raw, "chunked", False) or not hasattr(raw, "read1"):
        yield from resp.iter_content(_SMALL_CHUNK_BYTES)
        return
    while True:
        try:
            chunk = raw.read1(_CHUNK_BYTES, decode_content=True)
        except (urllib3.exceptions.HTTPError, OSError) as exc:
            # Same meaning as in iter_content: the body could not be read in full.
            raise requests.exceptions.ConnectionError(exc) from exc
        if not chunk:
            return
        yield chunk
