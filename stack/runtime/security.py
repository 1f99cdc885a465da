"""`--secure DIR`: mutual TLS on every Zenoh link, and an access-control list on every session.

Everything here is Zenoh's own configuration, built from the files `omnizen keys init` makes
(omnizen.stack.runtime.keys); no cryptography of ours:

- **Mutual TLS** (`transport/link/tls`, `enable_mtls`): every listener and every connection is
  `tls/…`, and each side shows a certificate signed by the keys folder's CA. A session without
  one, or with one from another CA, never completes a link: it sees nothing and sends nothing.
- **Access control** (`access_control`), on every session of the group (router and peers, since
  peers also link to each other directly). A session is named by its certificate's common name:
  - `omnizen-robot`, the group's own identity: everything;
  - `omnizen-operator`: reads everything under `{ns}/`, and may put only `OPERATOR_PUTS` (goals,
    twists, the initial pose): never `{ns}/cmd/wheels`, lockstep control or liveliness tokens;
  - anyone else with a certificate of the CA: nothing (`default_permission = deny`).

Zenoh's `**` does not match chunks that start with `@` (they are verbatim), so the key
expressions name the verbatim chunks the stack uses (`RESERVED_CHUNKS`) one by one; a test
checks that every key the runtime makes is covered.
"""

from __future__ import annotations

import ipaddress
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import zenoh

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import COMMON_NAMES, OPERATOR, ROBOT, KeyStore

SECURITY_ENV = "OMNIZEN_SECURITY"  # a keys folder: every session of this process runs secure
IDENTITY_ENV = "OMNIZEN_IDENTITY"  # which identity of that folder (robot, operator, ...)
INSECURE_ENV = "OMNIZEN_INSECURE"  # "1": listening beyond loopback without --secure is accepted

# Verbatim key chunks in use: omnizen's liveliness tokens and lockstep control, zenoh-ext's
# advanced publishers (latched topics), and rmw_zenoh's liveliness space (the ROS 2 bridge).
RESERVED_CHUNKS = ("@node", "@pub", "@sub", "@lockstep", "@adv")
ROS_LIVELINESS = "@ros2_lv"
# What an operator may put, relative to the namespace.
OPERATOR_PUTS = ("goal", "cmd/twist", "initialpose")

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
# What a reader asks for (its subscriptions, queries for latched values, liveliness questions).
READER_REQUESTS = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]


def key_space(prefix: str = "") -> list[str]:
    """Key expressions for everything under `prefix` ("" for all keys, else "ns/"), verbatim
    chunks included."""
    keys = [f"{prefix}**", *(f"{prefix}**/{chunk}/**" for chunk in RESERVED_CHUNKS)]
    return keys + ([f"{ROS_LIVELINESS}/**"] if not prefix else [])


def access_control(namespace: str) -> dict[str, Any]:
    """Zenoh's `access_control` section for a group in `namespace` (see the module docstring)."""
    ns = namespace.strip("/")
    group = key_space(f"{ns}/")
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "robot-all", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ALL_MESSAGES, "key_exprs": key_space()},
            {"id": "operator-read", "permission": "allow", "flows": ["egress"],
             "messages": ALL_MESSAGES, "key_exprs": group},
            {"id": "operator-ask", "permission": "allow", "flows": ["ingress"],
             "messages": READER_REQUESTS, "key_exprs": group},
            {"id": "operator-command", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": [f"{ns}/{topic}" for topic in OPERATOR_PUTS]},
        ],
        "subjects": [
            {"id": ROBOT, "cert_common_names": [COMMON_NAMES[ROBOT]]},
            {"id": OPERATOR, "cert_common_names": [COMMON_NAMES[OPERATOR]]},
        ],
        "policies": [
            {"id": "robot", "rules": ["robot-all"], "subjects": [ROBOT]},
            {"id": "operator", "rules": ["operator-read", "operator-ask", "operator-command"],
             "subjects": [OPERATOR]},
        ],
    }


@dataclass(frozen=True)
class Security:
    """One session's identity from a keys folder, and the namespace its access control guards."""

    folder: Path
    identity: str = ROBOT
    namespace: str = "sbu"

    @classmethod
    def load(cls, folder: str | Path, identity: str = ROBOT, namespace: str = "sbu") -> Security:
        """Check the folder holds the CA and the identity's certificate and key (ConfigError)."""
        KeyStore(Path(folder)).identity(identity)
        return cls(Path(folder), identity, namespace)

    def for_namespace(self, namespace: str) -> Security:
        return replace(self, namespace=namespace)

    def tls(self) -> dict[str, Any]:
        """Zenoh's `transport/link/tls` section: this identity on both sides of every link."""
        store = KeyStore(self.folder)
        ident = store.identity(self.identity)
        cert, key = str(ident.certificate), str(ident.private_key)
        return {"root_ca_certificate": str(store.ca_certificate), "enable_mtls": True,
                "listen_certificate": cert, "listen_private_key": key,
                "connect_certificate": cert, "connect_private_key": key,
                "verify_name_on_connect": True}

    def apply(self, cfg: zenoh.Config) -> None:
        """Write TLS and access control into a Zenoh config."""
        cfg.insert_json5("transport/link/tls", json.dumps(self.tls()))
        cfg.insert_json5("access_control", json.dumps(access_control(self.namespace)))


def secure_endpoint(endpoint: str) -> str:
    """`tcp/host:port` → `tls/host:port` (TLS runs over TCP); other endpoints unchanged."""
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def endpoint_host(endpoint: str) -> str:
    """The host of a `proto/host:port[#…]` endpoint ("" if it has none)."""
    _, _, address = endpoint.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, sep, _port = address.rpartition(":")
    return (host if sep else address).strip("[]")


def is_loopback(endpoint: str) -> bool:
    """True if an endpoint can only be reached from this machine."""
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name or an interface: assume reachable from outside


def check_exposure(listen: list[str], secure: bool, insecure: bool) -> None:
    """Refuse to listen beyond loopback without authentication (unless `insecure`)."""
    exposed = [e for e in listen if not is_loopback(e)]
    if exposed and not secure and not insecure:
        raise ConfigError(
            f"refusing to listen on {', '.join(exposed)} without --secure: anyone on that network could "
            "read every topic and drive the robot. Run with --secure DIR (see docs/security.md), or pass "
            f"--insecure ({INSECURE_ENV}=1) to accept that.")
