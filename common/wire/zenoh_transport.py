"""Zenoh binding of :class:`atm4d.common.wire.transport.Transport`, and the one place for connection flags.

Every session this project opens goes through :func:`make_config`, which turns multicast and
gossip scouting off and always sets explicit listen endpoints (Zenoh's default listen endpoint
is all-interface). The defaults are loopback only: the NM is a router listening on
``tcp/127.0.0.1:7447``, agents are clients connecting to it. Wildcard addresses
(``0.0.0.0``, ``[::]``) are refused; multi-host use names a concrete interface address, e.g.
``--listen tcp/192.0.2.10:7447`` on the NM and ``--connect tcp/192.0.2.10:7447`` on the agents.

``zenoh`` is imported lazily, so argument parsing never loads it.

Pitfalls handled here: a process with callback
subscribers hangs at exit unless its session is closed, so :class:`ZenohTransport` is a context
manager and :meth:`ZenohTransport.close` is idempotent; values given to ``insert_json5`` are
JSON5 text.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import socket
import threading
import time
from typing import Any, Iterable, Sequence

from atm4d.common.errors import ConfigError
from atm4d.common.wire.transport import DataCallback, Handle, LivelinessCallback, Transport, check_key

log = logging.getLogger(__name__)

ZENOH_MODES = ("router", "peer", "client")
#: the longest transport lease a session may ask for (an hour; Zenoh's default is 10 s)
MAX_LEASE_MS = 3_600_000
DEFAULT_PORT = 7447
LOOPBACK = "127.0.0.1"
_ENDPOINT = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")
_WILDCARDS = {"0.0.0.0", "[::]", "[0:0:0:0:0:0:0:0]", "*", ""}


def loopback_endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK}:{int(port)}"


def free_port() -> int:
    """A currently free TCP port on 127.0.0.1 (bind to port 0, read it back, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _is_loopback(host: str) -> bool:
    return host in ("localhost", "[::1]") or host.startswith("127.")


def check_endpoint(ep: str, what: str = "endpoint", *, allow_remote: bool = False) -> str:
    """``tcp/HOST:PORT`` with a concrete host (never a wildcard address) and port 1..65535.

    Non-loopback hosts need ``allow_remote=True`` (the ``--allow-remote`` flag).
    """
    if not isinstance(ep, str):
        raise ConfigError(f"{what} must be a string like tcp/127.0.0.1:7447, got {ep!r}")
    m = _ENDPOINT.match(ep.strip())
    if not m:
        raise ConfigError(f"{what} {ep!r} must look like tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447)")
    host, port = m.group(2), int(m.group(3))
    if host in _WILDCARDS:
        raise ConfigError(f"{what} {ep!r}: wildcard addresses are not allowed; name the interface address")
    if not 1 <= port <= 65535:
        raise ConfigError(f"{what} {ep!r}: port must be in 1..65535")
    if not allow_remote and not _is_loopback(host):
        raise ConfigError(f"{what} {ep!r} is not a loopback address; pass --allow-remote for multi-host use")
    return ep.strip()


def make_config(
    mode: str = "client",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    *,
    lease_ms: int | None = None,
    allow_remote: bool = False,
    extra: dict[str, Any] | None = None,
) -> Any:
    """A ``zenoh.Config``: scouting off, explicit listen/connect endpoints, optional lease.

    ``listen=()`` means *no* listening socket (never Zenoh's all-interface default).
    """
    import zenoh

    if mode not in ZENOH_MODES:
        raise ConfigError(f"zenoh mode must be one of {ZENOH_MODES}, got {mode!r}")
    if lease_ms is not None and not (isinstance(lease_ms, int) and 1 <= lease_ms <= MAX_LEASE_MS):
        raise ConfigError(f"--lease-ms must be an int in [1, {MAX_LEASE_MS}], got {lease_ms!r}")
    listen = [check_endpoint(e, "listen endpoint", allow_remote=allow_remote) for e in listen]
    connect = [check_endpoint(e, "connect endpoint", allow_remote=allow_remote) for e in connect]
    if mode == "client" and not connect:
        raise ConfigError("a client needs at least one --connect endpoint")
    if mode == "client" and listen:
        raise ConfigError("a client does not listen; drop --listen or use --zenoh-mode peer/router")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    if lease_ms is not None:
        c.insert_json5("transport/link/tx/lease", json.dumps(int(lease_ms)))
    for k, v in (extra or {}).items():
        c.insert_json5(k, json.dumps(v))
    return c


# --------------------------------------------------------------------------- CLI flags


def add_connection_args(parser: argparse.ArgumentParser, *, role: str) -> None:
    """``--zenoh-mode``, ``--listen``, ``--connect``, ``--lease-ms``, ``--allow-remote``.

    ``role``:

    * ``"nm"``: a router listening on ``tcp/127.0.0.1:7447`` unless ``--listen`` is given;
    * ``"agent"``: a client connecting to ``tcp/127.0.0.1:7447`` unless ``--connect`` is given;
    * ``"swarm"`` (no ``--zenoh-mode``): the launcher's NM is a router listening on a free
      loopback port, or on ``--listen``; with ``--connect EP`` an external router at EP is used
      instead (the NM and the agents are its clients).
    """
    if role not in ("nm", "agent", "swarm"):
        raise ValueError(role)
    g = parser.add_argument_group("zenoh connection (loopback by default)")
    if role != "swarm":
        default_mode = "client" if role == "agent" else "router"
        g.add_argument("--zenoh-mode", choices=ZENOH_MODES, default=default_mode,
                       help=f"Zenoh session mode (default {default_mode})")
    listen_help = {"nm": f"; default tcp/127.0.0.1:{DEFAULT_PORT}", "agent": "",
                   "swarm": "; the NM's endpoint (default: a free port on 127.0.0.1)"}[role]
    connect_help = {"nm": "", "agent": f"; default tcp/127.0.0.1:{DEFAULT_PORT}",
                    "swarm": "; an external router to use instead of the NM's own"}[role]
    g.add_argument("--listen", action="append", default=[], metavar="tcp/HOST:PORT",
                   help="listen endpoint (repeatable); concrete addresses only" + listen_help)
    g.add_argument("--connect", action="append", default=[], metavar="tcp/HOST:PORT",
                   help="endpoint to connect to (repeatable)" + connect_help)
    g.add_argument("--lease-ms", type=int, default=None, metavar="MS",
                   help="the session's transport lease (how fast a frozen process is detected)")
    g.add_argument("--allow-remote", action="store_true",
                   help="allow non-loopback endpoints (multi-host use); wildcard addresses stay refused")
    if role != "swarm":
        g.add_argument("--auth-file", default=None, metavar="FILE.json",
                       help="Zenoh user/password authentication: a JSON file {user, password} (a router adds "
                            "dictionary_file and access_control); see atm4d.common.wire.security")
    else:
        secure = g.add_mutually_exclusive_group()
        secure.add_argument("--insecure", action="store_true",
                            help="debugging switch: no credentials, no access control, no TLS (anyone on the "
                                 "machine may then connect and publish under any UAV's id; NM messages stay "
                                 "signed). By default the swarm makes per-run credentials, a Zenoh access-control "
                                 "config (each agent may publish only under its own id, only the NM grants and "
                                 "commits) and TLS certificates, and the NM's router listens on TLS only")
        secure.add_argument("--secure", action="store_true",
                            help="secure mode, the default: accepted so that a command line may say so")


def config_from_args(args: argparse.Namespace, *, role: str) -> Any:
    """The ``zenoh.Config`` for parsed :func:`add_connection_args` flags."""
    listen, connect = list(args.listen), list(args.connect)
    if role == "nm" and not listen and args.zenoh_mode != "client":
        listen = [loopback_endpoint(DEFAULT_PORT)]
    if role == "agent" and not connect:
        connect = [loopback_endpoint(DEFAULT_PORT)]
    extra = None
    if getattr(args, "auth_file", None):
        from atm4d.common.wire.security import read_auth_file

        extra = read_auth_file(args.auth_file)
    return make_config(args.zenoh_mode, listen, connect, lease_ms=args.lease_ms,
                       allow_remote=bool(getattr(args, "allow_remote", False)), extra=extra)


def connection_argv(mode: str, listen: Iterable[str] = (), connect: Iterable[str] = (),
                    lease_ms: int | None = None, allow_remote: bool = False,
                    auth_file: str | None = None) -> list[str]:
    """The command-line flags that reproduce a connection (used by the swarm launcher)."""
    out = ["--zenoh-mode", mode]
    if auth_file is not None:
        out += ["--auth-file", str(auth_file)]
    for e in listen:
        out += ["--listen", check_endpoint(e, allow_remote=allow_remote)]
    for e in connect:
        out += ["--connect", check_endpoint(e, allow_remote=allow_remote)]
    if lease_ms is not None:
        out += ["--lease-ms", str(int(lease_ms))]
    if allow_remote:
        out.append("--allow-remote")
    return out


# --------------------------------------------------------------------------- the transport


def open_session(config: Any, *, retry_s: float = 0.0) -> Any:
    """``zenoh.open`` with retries for ``retry_s`` seconds (a client whose router is not up yet)."""
    import zenoh

    deadline = time.monotonic() + retry_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise ConnectionError(f"cannot open a Zenoh session: {exc}") from None
            time.sleep(0.2)


class _ZHandle(Handle):
    def __init__(self, obj: Any) -> None:
        self._obj = obj
        self._lock = threading.Lock()

    def undeclare(self) -> None:
        with self._lock:
            obj, self._obj = self._obj, None
        if obj is not None:
            try:
                obj.undeclare()
            except Exception as exc:  # session already closed: a no-op
                log.debug("undeclare: %s", exc)


class ZenohTransport(Transport):
    """A :class:`Transport` over one Zenoh session (opened here or given).

    ``declared_publishers=False`` publishes with ``session.put`` instead of one declared
    publisher per key: with access control on the router (secure mode), the router does not
    deliver a client's puts through a declared publisher, while it delivers ``session.put`` on
    the same key.
    """

    def __init__(self, session: Any, *, declared_publishers: bool = True) -> None:
        import zenoh

        self._z = zenoh
        self.session = session
        self.declared_publishers = bool(declared_publishers)
        self._pubs: dict[str, Any] = {}
        self._handles: list[_ZHandle] = []
        self._lock = threading.Lock()
        self._closed = False

    @classmethod
    def open(cls, config: Any, *, retry_s: float = 0.0, declared_publishers: bool = True) -> "ZenohTransport":
        return cls(open_session(config, retry_s=retry_s), declared_publishers=declared_publishers)

    def _publisher(self, key: str) -> Any:
        with self._lock:
            if self._closed:
                raise ConnectionError("transport closed")
            pub = self._pubs.get(key)
            if pub is None:
                z = self._z
                pub = self.session.declare_publisher(
                    key, encoding=z.Encoding("application/msgpack"), congestion_control=z.CongestionControl.BLOCK,
                    reliability=z.Reliability.RELIABLE)
                self._pubs[key] = pub
            return pub

    def publish(self, key: str, payload: bytes) -> None:
        check_key(key)
        if self.declared_publishers:
            self._publisher(key).put(bytes(payload))
            return
        if self._closed:
            raise ConnectionError("transport closed")
        z = self._z
        self.session.put(key, bytes(payload), encoding=z.Encoding("application/msgpack"),
                         congestion_control=z.CongestionControl.BLOCK)

    def _register(self, obj: Any) -> Handle:
        h = _ZHandle(obj)
        with self._lock:
            if self._closed:
                h.undeclare()
                raise ConnectionError("transport closed")
            self._handles.append(h)
        return h

    def subscribe(self, keyexpr: str, callback: DataCallback) -> Handle:
        def on_sample(sample: Any) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                log.exception("subscriber callback on %s failed", keyexpr)

        return self._register(self.session.declare_subscriber(keyexpr, on_sample))

    def declare_token(self, key: str) -> Handle:
        check_key(key)
        return self._register(self.session.liveliness().declare_token(key))

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        put = self._z.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == put)
            except Exception:
                log.exception("liveliness callback on %s failed", keyexpr)

        return self._register(self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=history))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
            pubs, self._pubs = list(self._pubs.values()), {}
        for h in reversed(handles):
            h.undeclare()
        for p in pubs:
            try:
                p.undeclare()
            except Exception as exc:
                log.debug("publisher undeclare: %s", exc)
        try:
            self.session.close()
        except Exception as exc:
            log.debug("session close: %s", exc)
