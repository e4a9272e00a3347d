"""The [zenoh] and [commands] sections: endpoints, authentication, TLS, the command
intake's limits, and what a zenoh endpoint is (its protocol, whether it is loopback)."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from typing import Any

from rig.config.fields import ConfigIssue, _count_at_least, _count_within, _positive, _spec

_RIG_ID_CHARS = "/*$?# "

_ENDPOINT_PROTOCOLS = ("tcp", "udp", "quic", "tls", "unixsock-stream")
# zenoh's quic link takes its certificate and key from the same transport/link/tls keys
_TLS_PROTOCOLS = frozenset({"tls", "quic"})
TLS_PROTOCOLS = _TLS_PROTOCOLS
"""The `endpoint_protocol`s whose listeners need a certificate and a key."""


def endpoint_protocol(endpoint: str) -> str:
    """The protocol of a zenoh endpoint: 'tcp' of 'tcp/127.0.0.1:7447' ('' if none)."""
    protocol, slash, _ = endpoint.partition("/")
    return protocol if slash else ""


def endpoint_is_loopback(endpoint: str) -> bool:
    """True when a zenoh endpoint cannot be reached from another machine.

    Loopback means an address in 127.0.0.0/8 or ::1 (also as ::ffff:127.x.y.z), the
    name `localhost`, or a unix socket (a file of this machine). Anything else is
    taken as reachable: the wildcards 0.0.0.0 and :: (every interface), any other
    address, any other host name (it may resolve to anything), and whatever cannot be
    parsed. Zenoh's `?metadata` and `#config` suffixes are ignored. Never raises.
    """
    protocol = endpoint_protocol(endpoint)
    if not protocol:
        return False
    address = re.split(r"[?#]", endpoint[len(protocol) + 1 :], maxsplit=1)[0]
    if protocol.startswith("unixsock"):
        return True
    if address.startswith("["):
        host, bracket, _ = address[1:].partition("]")
        if not bracket:
            return False
    elif address.count(":") == 1:
        host = address.partition(":")[0]
    else:
        host = address  # no port, or a bare IPv6 address
    if host.lower().rstrip(".") == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False  # a host name, or nonsense
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped.is_loopback
    return ip.is_loopback


def _endpoints() -> Any:
    return field(
        metadata=_spec(
            "zenoh endpoints",
            lambda v: all(endpoint_protocol(e) in _ENDPOINT_PROTOCOLS for e in v),
            "a list of zenoh endpoints like 'tcp/127.0.0.1:7447'",
        )
    )


_NEEDS_AUTHENTICATION = (
    "a loopback endpoint (127.0.0.1, [::1], localhost) or a dictionary_file: a listener"
    " beyond loopback needs authentication: set dictionary_file and operators"
)


@dataclass(frozen=True, slots=True)
class ZenohSectionConfig:
    """How the controller joins Zenoh (controller.zenoh_service; docs/design.md contract)."""

    rig_id: str = field(
        metadata=_spec(
            "", lambda v: bool(v) and not set(v) & set(_RIG_ID_CHARS),
            "a non-empty key chunk without '/', '*', '$', '?', '#' or spaces",
        )
    )  # fmt: skip
    listen: tuple[str, ...] = _endpoints()
    connect: tuple[str, ...] = _endpoints()
    state_decimation: int = _count_at_least(1)
    status_period_s: float = _positive("s")
    dictionary_file: str = field(metadata=_spec("path, '' = no authentication"))
    user: str = field(metadata=_spec("'' = none"))
    password: str = field(metadata=_spec("'' = none"))
    operators: tuple[str, ...] = field(metadata=_spec("user names"))
    tls_certificate_file: str = field(metadata=_spec("path to a PEM file, '' = none"))
    tls_private_key_file: str = field(metadata=_spec("path to a PEM file, '' = none"))
    tls_root_ca_file: str = field(metadata=_spec("path to a PEM file, '' = none"))

    def cross_check(self, prefix: str) -> list[ConfigIssue]:
        issues = []
        if bool(self.user) != bool(self.password):
            issues.append(
                ConfigIssue(
                    f"{prefix}password", "(hidden)", "user and password both set or both ''"
                )
            )
        if self.operators and not self.dictionary_file:
            issues.append(
                ConfigIssue(
                    f"{prefix}operators",
                    list(self.operators),
                    "a dictionary_file too: operators are authenticated users",
                )
            )
        if not self.dictionary_file:
            issues.extend(
                ConfigIssue(f"{prefix}listen", e, _NEEDS_AUTHENTICATION)
                for e in self.listen
                if not endpoint_is_loopback(e)
            )
        certificate, key = self.tls_certificate_file, self.tls_private_key_file
        if bool(certificate) != bool(key):
            missing, other = (
                ("tls_private_key_file", "tls_certificate_file")
                if certificate
                else ("tls_certificate_file", "tls_private_key_file")
            )
            issues.append(
                ConfigIssue(
                    f"{prefix}{missing}",
                    "",
                    f"a PEM file, since {other} is set: tls_certificate_file and"
                    " tls_private_key_file are both set or both ''",
                )
            )
        elif not certificate:
            issues.extend(
                ConfigIssue(
                    f"{prefix}listen",
                    e,
                    "tls_certificate_file and tls_private_key_file set too: a TLS listener"
                    " presents the controller's certificate and proves it with the key",
                )
                for e in self.listen
                if endpoint_protocol(e) in _TLS_PROTOCOLS
            )
        return issues

    def notes(self, prefix: str) -> list[str]:
        """Legal but exposed: what crosses a network in clear text, who may command."""
        found = []
        beyond = [e for e in self.listen if not endpoint_is_loopback(e)]
        for e in beyond:
            if endpoint_protocol(e) not in _TLS_PROTOCOLS:
                found.append(
                    f"{prefix}listen = {e!r} is reachable beyond loopback without TLS:"
                    " passwords and commands cross the network in clear text (a tls/"
                    " endpoint with tls_certificate_file and tls_private_key_file encrypts"
                    " them)"
                )
        if beyond and self.dictionary_file and not self.operators:
            found.append(
                f"{prefix}operators = []: every user in dictionary_file may command the rig"
                " from beyond loopback (list the operators to let the others only watch)"
            )
        for e in self.connect:
            if not endpoint_is_loopback(e) and endpoint_protocol(e) not in _TLS_PROTOCOLS:
                found.append(
                    f"{prefix}connect = {e!r} leaves this machine without TLS: telemetry,"
                    " commands and any credentials cross the network in clear text"
                )
        if self.tls_certificate_file and not any(
            endpoint_protocol(e) in _TLS_PROTOCOLS for e in self.listen
        ):
            found.append(
                f"{prefix}tls_certificate_file is set but no listen endpoint is tls/ or"
                " quic/: nothing is encrypted"
            )
        return found


MAX_PROGRAM_ITEMS = 1_000_000
"""The largest [commands] max_program_items: beyond, one program command could hold the
controller for long (kept in memory whole, checked item by item before it is taken)."""
MAX_PAYLOAD_BYTES = 64 << 20
"""The largest [commands] max_payload_bytes."""


@dataclass(frozen=True, slots=True)
class CommandsConfig:
    """Operator commands over Zenoh: how big, how many, how often (controller.service)."""

    max_program_items: int = _count_within(
        1, MAX_PROGRAM_ITEMS, "items",
        "a program is held in memory whole and checked item by item before it is accepted,"
        " so this bounds the memory and the time one command may take",
    )  # fmt: skip
    max_payload_bytes: int = _count_within(
        64, MAX_PAYLOAD_BYTES, "bytes",
        "every payload up to this size is read and decoded before it is judged",
    )  # fmt: skip
    max_per_cycle: int = _count_at_least(1, "commands")
    rate_per_session_hz: float = _positive("Hz")
    burst_per_session: int = _count_at_least(1, "commands")
