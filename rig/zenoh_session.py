"""How a Zenoh session of the rig is set up: the service's and every client's.

`ZenohConfig` (what every session has: rig id, endpoints, credentials, the CA it trusts,
the transmit queue's settings), `Access` (what only the serving session has: who may
connect and command, its listener's certificate), both typed and checked on
construction (a bad value names its field), `session_config` (the zenoh.Config they
make: multicast scouting off, the endpoints, user-password authentication and the
access control of `acl_config`, TLS), and what tests, benchmarks and clients need to
join one (`free_loopback_endpoint`, `wait_connected`, `query_source_info`). The
service itself (publishers, queryables, the command intake, its settings) is
`controller.zenoh_service`, whose docstring has the contract; operator clients
(`rig.cli.client`) import only this, so that their start-up pays for no controller
module (the trajectory's ruckig and numpy among them).
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from rig import telemetry
from rig.config import TLS_PROTOCOLS, RigConfig, endpoint_protocol, file_problem

ACL_WATCH_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
"""What anyone logged in may send the controller under rig/<id>/**: subscribe, and learn
of the liveliness token (a liveliness subscriber, a liveliness get)."""
ACL_CONTROLLER_MESSAGES = ("put", "liveliness_token", "declare_queryable", "reply")
"""What the controller's session sends under rig/<id>/**, and only it: no other
session's put, token, queryable or reply is let in, so none is passed on either."""


def _path_or_none(name: str, value: object) -> str | None:
    if value is None:
        return None
    if isinstance(value, str | os.PathLike) and str(value):
        return str(value)
    raise ValueError(f"{name} = {value!r}: expected a path (str) or None")


def _strings(name: str, value: object) -> tuple[str, ...]:
    if isinstance(value, str) or not all(isinstance(x, str) and x for x in value):  # type: ignore[union-attr]
        raise ValueError(f"{name} = {value!r}: expected a sequence of strings")
    return tuple(value)  # type: ignore[arg-type]


def _none_if_empty(value: str) -> str | None:
    """The file's "" (none) as the session's None."""
    return value or None


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How a session of the rig joins Zenoh, the service's and every client's alike.
    Endpoints are zenoh locators.

    rig_id: key chunk under rig/; listen / connect: endpoints (listen () for a client:
    nothing is opened); user / password: this session's credentials (sent when it
    connects; None: none); tls_root_ca: the PEM file of the CA a connecting session
    verifies a tls/ listener's certificate against (None: the system's web PKI roots,
    which do not know a private CA); the certificate must name the address connected
    to (subjectAltName 127.0.0.1, a host name). These carry values the config file
    sets, so they have no default here: the service takes them from its [zenoh]
    section (`from_rig`), a client from its command line, environment or --config.

    mode: "peer", "client" or "router". drop_wait_us: longest put() wait on a full
    transmit queue before the sample is dropped (us, >= 0; None keeps zenoh's 1000).
    tx_queue_batches: batches the transmit queue of the data priority holds (zenoh's
    default is 2; with express state samples a batch is one sample, so 2 drop everything
    beyond a 2 ms hiccup of zenoh's transmit thread; None keeps zenoh's).

    What only the serving session has (authentication of who connects, the access
    control, the listener's certificate) is `Access`; the service's own settings are
    `controller.zenoh_config.ServiceConfig`.
    """

    rig_id: str
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    user: str | None
    password: str | None
    tls_root_ca: str | None
    mode: str = "peer"
    drop_wait_us: int | None = 100
    tx_queue_batches: int | None = 16

    def __post_init__(self) -> None:
        telemetry.keys(self.rig_id)  # raises with the reason
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode {self.mode!r}: expected peer, client or router")
        for name in ("listen", "connect"):
            object.__setattr__(self, name, _strings(name, getattr(self, name)))
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password: give both or neither")
        if self.tx_queue_batches is not None and (
            type(self.tx_queue_batches) is not int or not 1 <= self.tx_queue_batches <= 64
        ):
            raise ValueError(
                f"tx_queue_batches = {self.tx_queue_batches!r}: expected an int in 1..64"
            )
        if self.drop_wait_us is not None and (
            type(self.drop_wait_us) is not int or self.drop_wait_us < 0
        ):
            raise ValueError(f"drop_wait_us = {self.drop_wait_us!r}: expected int >= 0 (us)")
        object.__setattr__(self, "tls_root_ca", _path_or_none("tls_root_ca", self.tls_root_ca))

    @classmethod
    def from_rig(cls, config: RigConfig, **overrides: Any) -> ZenohConfig:
        """The controller's session as the [zenoh] section of `config` has it ("" there is
        None here), then `overrides` (fields of this type)."""
        z = config.zenoh
        values: dict[str, Any] = {
            "rig_id": z.rig_id,
            "listen": z.listen,
            "connect": z.connect,
            "user": _none_if_empty(z.user),
            "password": _none_if_empty(z.password),
            "tls_root_ca": _none_if_empty(z.tls_root_ca_file),
        }
        return cls(**(values | overrides))


@dataclass(frozen=True, slots=True)
class Access:
    """What the serving session (the controller's) has beyond `ZenohConfig`: who may
    connect, who may command, the certificate its tls/ listeners present. Values of the
    config file's [zenoh] section ("" there is None here), hence no defaults.

    dictionary_file: accepted credentials, lines `user:password`, checked on every
    session that connects to this one (None: no authentication). operators /
    operator_interfaces: only sessions authenticated as one of these usernames (or
    arriving on one of these network interfaces) may query rig/<id>/cmd/** (neither
    given: anyone who may connect); the file has no operator_interfaces, hence its ().
    The serving session always has the access control of `acl_config`: no other
    session publishes, holds tokens, declares queryables or replies under rig/<id>/**.
    tls_certificate / tls_private_key: PEM files (paths) a `tls/` listener presents
    and proves its certificate with (both or neither).
    """

    dictionary_file: str | None
    operators: tuple[str, ...]
    tls_certificate: str | None
    tls_private_key: str | None
    operator_interfaces: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "dictionary_file", _path_or_none("dictionary_file", self.dictionary_file)
        )
        for name in ("operators", "operator_interfaces"):
            object.__setattr__(self, name, _strings(name, getattr(self, name)))
        for name in ("tls_certificate", "tls_private_key"):
            object.__setattr__(self, name, _path_or_none(name, getattr(self, name)))
        if (self.tls_certificate is None) != (self.tls_private_key is None):
            raise ValueError("tls_certificate and tls_private_key: give both or neither")

    @classmethod
    def from_rig(cls, config: RigConfig, **overrides: Any) -> Access:
        """The serving session's access as the [zenoh] section of `config` has it, then
        `overrides` (fields of this type)."""
        z = config.zenoh
        values: dict[str, Any] = {
            "dictionary_file": _none_if_empty(z.dictionary_file),
            "operators": z.operators,
            "tls_certificate": _none_if_empty(z.tls_certificate_file),
            "tls_private_key": _none_if_empty(z.tls_private_key_file),
        }
        return cls(**(values | overrides))


def check_tls_listeners(listen: tuple[str, ...], access: Access | None) -> None:
    """Raises ValueError naming the endpoint when a tls/ (or quic/) listener has no
    certificate to present (`access` None: a session that does not serve has none)."""
    if access is not None and access.tls_certificate is not None:
        return
    for endpoint in listen:
        if endpoint_protocol(endpoint) in TLS_PROTOCOLS:
            raise ValueError(
                f"listen = {endpoint!r}: a TLS listener needs tls_certificate and tls_private_key"
            )


def acl_config(rig_id: str, operators=(), operator_interfaces=()) -> dict[str, Any]:
    """zenoh 1.x `access_control` of the controller's session: who may do what.

    | role | may, under rig/<id>/ | as zenoh messages (flow seen from here) |
    | --- | --- | --- |
    | controller | publish state, status; hold `alive`; | put, liveliness_token, |
    | (this session) | declare queryables; reply | declare_queryable, reply (egress) |
    | anyone logged | subscribe to `**`; liveliness | declare_subscriber, liveliness_query, |
    | in (viewer) | subscriber, get on `**`; query | declare_liveliness_subscriber on `**`, |
    |  | `status` | query on `status` (ingress) |
    | operator | the viewer's, and query `cmd/**` | query on `cmd/**` (ingress) |

    With neither operators nor operator_interfaces, everyone who may connect is an
    operator (the loopback default: anyone on the host may command), and the rest
    holds: no other session speaks for the controller. Without it, a session in
    "client" mode on the same host is asked every operator's command too, and its
    reply may be the one the operator sees (zenoh keeps one reply per key; measured:
    1 of 3 e-stops), or keeps a liveliness token `rig/<id>/alive` up after the
    controller is gone.

    Default deny, both flows: no other session's put, delete, liveliness token,
    queryable or reply comes in (so none is passed on to the others: a viewer cannot
    fake the status or the token, nor answer an operator's command), and nothing goes
    out but the controller's own. The ACL filters what crosses this session's
    transports, never its own local traffic. zenoh matches a message when a rule's key
    *includes* its key: a subscriber on `rig/**` is refused, one on `rig/<id>/state`
    allowed. Allow rules of several policies add up: an operator matches both.
    """
    k = telemetry.keys(rig_id)
    subjects: list[dict[str, Any]] = [{"id": "anyone"}]
    command_subjects = [] if operators or operator_interfaces else ["anyone"]
    if operators:
        subjects.append({"id": "operator users", "usernames": list(operators)})
        command_subjects.append("operator users")
    if operator_interfaces:
        subjects.append({"id": "operator interfaces", "interfaces": list(operator_interfaces)})
        command_subjects.append("operator interfaces")
    rules: list[dict[str, Any]] = [
        {
            "id": "watch",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": list(ACL_WATCH_MESSAGES),
            "key_exprs": [f"{k.prefix}/**"],
        },
        {
            "id": "ask for the status",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": [k.status],
        },
        {
            "id": "controller speaks",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ACL_CONTROLLER_MESSAGES),
            "key_exprs": [f"{k.prefix}/**"],
        },
        {
            "id": "command",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": [f"{k.cmd_prefix}/**"],
        },
    ]
    policies: list[dict[str, Any]] = [
        {
            "id": "everyone",
            "rules": ["watch", "ask for the status", "controller speaks"],
            "subjects": ["anyone"],
        }
    ]
    policies.append({"id": "operators", "rules": ["command"], "subjects": command_subjects})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def session_config(cfg: ZenohConfig, access: Access | None = None) -> zenoh.Config:
    """The zenoh.Config for cfg: mode, endpoints, scouting OFF, auth, TLS, and for the
    controller's own session (`access` given: ZenohService) its authentication of who
    connects, its listener's certificate, the access control of `acl_config` and
    timestamps on what it publishes.

    A client's session has no `access`: the ACL would refuse it the replies to its
    queries.

    Endpoints are always set explicitly, listen too: a peer left to zenoh's default
    listens on tcp/[::]:0, every interface. Gossip scouting is off as well as
    multicast: every session connects where it is told and nowhere else (with gossip,
    the controller would tell each peer the others' locators and a client would open
    sessions, with its credentials, to whatever a viewer listens on). Raises
    ValueError naming the key when a TLS file cannot be read or a tls/ listener has no
    certificate.
    """
    check_tls_listeners(cfg.listen, access)
    conf = zenoh.Config()

    def put(key: str, value: Any) -> None:
        conf.insert_json5(key, json.dumps(value))

    put("mode", cfg.mode)
    put("listen/endpoints", list(cfg.listen))
    put("connect/endpoints", list(cfg.connect))
    put("scouting/multicast/enabled", False)
    put("scouting/gossip/enabled", False)
    if cfg.drop_wait_us is not None:
        put("transport/link/tx/queue/congestion_control/drop/wait_before_drop", cfg.drop_wait_us)
    if cfg.tx_queue_batches is not None:
        put("transport/link/tx/queue/size/data", cfg.tx_queue_batches)
    if cfg.user is not None:
        put("transport/auth/usrpwd/user", cfg.user)
        put("transport/auth/usrpwd/password", cfg.password)
    tls = {"root_ca_certificate": ("tls_root_ca", cfg.tls_root_ca)}
    if access is not None:
        if access.dictionary_file is not None:
            put("transport/auth/usrpwd/dictionary_file", access.dictionary_file)
        tls["listen_certificate"] = ("tls_certificate", access.tls_certificate)
        tls["listen_private_key"] = ("tls_private_key", access.tls_private_key)
    for zenoh_key, (name, path) in tls.items():
        if path is not None:
            # zenoh would say "No such file" deep in a link error, or only when a link opens
            problem = file_problem(path, None)
            if problem is not None:
                raise ValueError(f"{name} = {path!r}: expected {problem}")
            put(f"transport/link/tls/{zenoh_key}", path)
    if access is not None:
        acl = acl_config(cfg.rig_id, access.operators, access.operator_interfaces)
        put("access_control", acl)
        # every sample the controller publishes carries its clock's time at the put (a
        # Zenoh HLC timestamp, stamped by zenoh's Rust side: nothing in the cycle's
        # Python); a recorder makes it the message's publish time (rig.recording)
        put("timestamping/enabled", True)
    return conf


def free_loopback_endpoint(protocol: str = "tcp") -> str:
    """A zenoh endpoint (`tcp/` or `tls/`) on a loopback port that was free a moment ago
    (tests, benchmarks: each run its own port, never the shipped 7447)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{protocol}/127.0.0.1:{s.getsockname()[1]}"


def wait_connected(session: zenoh.Session, timeout_s: float, poll_s: float = 0.01) -> bool:
    """Whether `session` has a peer or router within timeout_s (s); polls, never raises
    beyond zenoh's own errors."""
    deadline = time.monotonic() + timeout_s
    info = session.info
    while True:
        if list(info.peers_zid()) or list(info.routers_zid()):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def query_source_info(session: zenoh.Session, sn: int = 0) -> zenoh.SourceInfo | None:
    """What a client puts in `session.get(..., source_info=...)`: its session's id, so
    the service's rate limit gives each session a bucket of its own. None where this
    zenoh lacks the (unstable) API: the query then counts as anonymous."""
    try:
        return zenoh.SourceInfo(session.id, sn)
    except Exception:
        return None


# --- the rate limit ---------------------------------------------------------------
