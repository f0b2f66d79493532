"""Credentials and the Zenoh access-control configuration of a secure swarm (the default of ``atm4d swarm``).

The NM's Zenoh session is the router; it authenticates every client by user name and password
(``transport/auth/usrpwd`` with a dictionary file of ``user:password`` lines) and applies an
access-control list with ``default_permission: "deny"``:

* UAV ``<id>`` (user ``<id>``) may publish (``put``) only its own ``atm4d/req/<id>``,
  ``atm4d/plan/<id>``, ``atm4d/telemetry/<id>`` and ``atm4d/sync/<id>``, declare only its own
  liveliness token ``atm4d/alive/<id>``, subscribe to its own ``grant``/``ack``/``reject``/``conformance`` keys,
  ``atm4d/commit`` and ``atm4d/nm/status``, and watch the NM's token ``atm4d/nm/alive``;
* only the NM (user ``nm``) may publish grants, acks, rejects, commits and the status; an
  external-router set-up (the NM as a client) gets every permission on ``atm4d/**``;
* an optional read-only ``observer`` (tests, the fault benchmark) may subscribe to everything
  under ``atm4d/**`` and publish nothing;
* the optional ``launcher`` (``atm4d swarm``, which fires its chaos on the NM's statuses) may
  subscribe to (and receive) ``atm4d/nm/status`` only, and publish nothing.

Flows are from the router's side: a client's ``declare_subscriber`` is *ingress*, the delivery
of a sample to it is *egress* ``put``.

Everything is written into a directory with mode 0700, files 0600; passwords never appear on a
command line (the processes read them from ``--auth-file``).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from atm4d.common.errors import ConfigError
from atm4d.common.types import check_uav_id

NM_USER = "nm"
OBSERVER_USER = "observer"
LAUNCHER_USER = "launcher"
RESERVED_USERS = (NM_USER, OBSERVER_USER, LAUNCHER_USER)
ROUTER_USER = "router"  # the router's own identity towards peers it connects to (unused on loopback)


def agent_rules(uav_id: str) -> list[dict[str, Any]]:
    """ACL rules of one UAV (rule ids carry the UAV id)."""
    u = check_uav_id(uav_id)
    inbox = [f"atm4d/grant/{u}", f"atm4d/ack/{u}", f"atm4d/reject/{u}", f"atm4d/conformance/{u}", "atm4d/commit",
             "atm4d/nm/status"]
    return [
        {"id": f"{u}_out", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"atm4d/req/{u}", f"atm4d/plan/{u}", f"atm4d/telemetry/{u}", f"atm4d/sync/{u}"]},
        {"id": f"{u}_token", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": [f"atm4d/alive/{u}"]},
        {"id": f"{u}_sub", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
         "key_exprs": inbox},
        {"id": f"{u}_recv", "permission": "allow", "flows": ["egress"], "messages": ["put"], "key_exprs": inbox},
        {"id": f"{u}_nm_alive", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_liveliness_subscriber", "liveliness_token", "liveliness_query", "reply"],
         "key_exprs": ["atm4d/nm/alive"]},
    ]


NM_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
               "liveliness_query", "declare_liveliness_subscriber"]


def launcher_rules() -> list[dict[str, Any]]:
    """ACL rules of the launcher: receive the NM's status, nothing else."""
    status = ["atm4d/nm/status"]
    return [
        {"id": "launcher_sub", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
         "key_exprs": status},
        {"id": "launcher_recv", "permission": "allow", "flows": ["egress"], "messages": ["put"], "key_exprs": status},
    ]


def access_control(uav_ids: Iterable[str], *, observer: bool = True, launcher: bool = True) -> dict[str, Any]:
    """The ``access_control`` section for these UAVs (see the module docstring)."""
    ids = [check_uav_id(u) for u in uav_ids]
    if len(set(ids)) != len(ids):
        raise ConfigError("duplicate uav ids")
    reserved = sorted(set(ids) & set(RESERVED_USERS))
    if reserved:
        raise ConfigError(f"uav ids {', '.join(map(repr, RESERVED_USERS))} are reserved in secure mode; "
                          f"got {', '.join(map(repr, reserved))}")
    rules: list[dict[str, Any]] = [
        {"id": "nm_all", "permission": "allow", "flows": ["ingress", "egress"], "messages": NM_MESSAGES,
         "key_exprs": ["atm4d/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "nm", "usernames": [NM_USER]}]
    policies: list[dict[str, Any]] = [{"rules": ["nm_all"], "subjects": ["nm"]}]
    if observer:
        rules += [
            {"id": "observer_sub", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": ["atm4d/**"]},
            {"id": "observer_recv", "permission": "allow", "flows": ["egress"],
             "messages": ["put", "liveliness_token", "reply"], "key_exprs": ["atm4d/**"]},
        ]
        subjects.append({"id": "observer", "usernames": [OBSERVER_USER]})
        policies.append({"rules": ["observer_sub", "observer_recv"], "subjects": ["observer"]})
    if launcher:
        rs = launcher_rules()
        rules += rs
        subjects.append({"id": "launcher", "usernames": [LAUNCHER_USER]})
        policies.append({"rules": [r["id"] for r in rs], "subjects": ["launcher"]})
    for u in ids:
        rs = agent_rules(u)
        rules += rs
        subjects.append({"id": f"uav_{u}", "usernames": [u]})
        policies.append({"rules": [r["id"] for r in rs], "subjects": [f"uav_{u}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class Credentials:
    """Files of a secure run: the router's auth file (with the dictionary and the ACL) and one
    client auth file per user."""

    directory: Path
    router_auth: Path  # {"user", "password", "dictionary_file", "access_control", "tls"?}
    client_auth: dict[str, Path]  # user -> {"user", "password", "tls"?}
    tls: bool = False  # the router listens on TLS only (tls/127.0.0.1:PORT; clients: tls/localhost:PORT)

    def for_user(self, user: str) -> Path:
        try:
            return self.client_auth[user]
        except KeyError:
            raise ConfigError(f"no credentials for user {user!r}") from None


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def generate_credentials(directory: str | os.PathLike, uav_ids: Iterable[str], *, observer: bool = True,
                         launcher: bool = True, tls: bool = False) -> Credentials:
    """Random passwords for the NM, every UAV (the observer, the launcher), the dictionary file, the
    ACL; with ``tls`` also a throwaway CA and server certificate (:mod:`atm4d.common.wire.tls`): the
    router's auth file names its key and certificate, every client's the CA, so nothing (passwords
    included) travels in clear."""
    ids = [check_uav_id(u) for u in uav_ids]
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    users = [NM_USER] + ([OBSERVER_USER] if observer else []) + ([LAUNCHER_USER] if launcher else []) + ids
    passwords = {u: secrets.token_urlsafe(18) for u in users}
    router_password = secrets.token_urlsafe(18)
    dictionary = d / "credentials.txt"
    _write_private(dictionary, "".join(f"{u}:{passwords[u]}\n" for u in users))
    acl = access_control(ids, observer=observer, launcher=launcher)
    router_tls: dict[str, str] = {}
    client_tls: dict[str, str] = {}
    if tls:
        from atm4d.common.wire.tls import generate_tls

        files = generate_tls(d)
        router_tls = {"listen_private_key": str(files.server_key.resolve()),
                      "listen_certificate": str(files.server_certificate.resolve())}
        client_tls = {"root_ca_certificate": str(files.ca_certificate.resolve())}
    router_auth = d / "nm_router_auth.json"
    _write_private(router_auth, json.dumps({"user": ROUTER_USER, "password": router_password,
                                            "dictionary_file": str(dictionary.resolve()),
                                            "access_control": acl, **({"tls": router_tls} if tls else {})},
                                           indent=1))
    clients = {}
    for u in users:
        p = d / f"auth_{u}.json"
        _write_private(p, json.dumps({"user": u, "password": passwords[u], **({"tls": client_tls} if tls else {})}))
        clients[u] = p
    return Credentials(d, router_auth, clients, tls=tls)


#: the TLS settings an auth file may carry (Zenoh's ``transport/link/tls/<name>``: PEM file paths)
TLS_KEYS = ("listen_private_key", "listen_certificate", "root_ca_certificate")


def read_auth_file(path: str | os.PathLike) -> dict[str, Any]:
    """An ``--auth-file``: ``{"user", "password"}`` (client), plus ``dictionary_file`` and optionally
    ``access_control`` for the router. Returns the ``extra`` settings for
    :func:`atm4d.common.wire.zenoh_transport.make_config`."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read --auth-file {str(path)!r}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError("--auth-file must hold a JSON object")
    allowed = {"user", "password", "dictionary_file", "access_control", "tls"}
    unknown = set(data) - allowed
    if unknown or not isinstance(data.get("user"), str) or not isinstance(data.get("password"), str):
        raise ConfigError(f"--auth-file needs string user and password (optional dictionary_file, "
                          f"access_control); unknown keys: {sorted(unknown)}")
    usrpwd: dict[str, Any] = {"user": data["user"], "password": data["password"]}
    if data.get("dictionary_file") is not None:
        usrpwd["dictionary_file"] = str(data["dictionary_file"])
    extra: dict[str, Any] = {"transport/auth/usrpwd": usrpwd}
    if data.get("access_control") is not None:
        if not isinstance(data["access_control"], dict):
            raise ConfigError("--auth-file access_control must be an object")
        extra["access_control"] = data["access_control"]
    tls = data.get("tls")
    if tls is not None:
        if not isinstance(tls, dict) or set(tls) - set(TLS_KEYS) or not all(isinstance(v, str) for v in tls.values()):
            raise ConfigError(f"--auth-file tls must map some of {list(TLS_KEYS)} to PEM file paths")
        for k, v in tls.items():
            extra[f"transport/link/tls/{k}"] = v
    return extra
