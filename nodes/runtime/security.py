"""Who may join the stack's Zenoh network and what each identity may write.

Authentication is Zenoh's user/password scheme: the router admits only the users of the
stack's users file (``user:password`` lines, Zenoh's usrpwd dictionary), and node ``N``
joins as user ``N``. With TLS endpoints the sessions also check the router's certificate
against the stack's CA, so the traffic and the handshake are encrypted.

Access control is Zenoh's ACL on the router, generated here from the key registry and
:data:`WRITERS`: by default everything is denied; every identity in the users file may
subscribe, query and receive under ``{ns}/**`` (reading is not what makes a robot
unsafe), and may write (put, declare a queryable, reply) only the keys it owns. So only
the planner drives the base (``{ns}/cmd_vel``), only the mapper sends maps to the grid
(``{ns}/map/integrate`` and ``{ns}/patrol_map``), and only the map server answers for
the map. A user in the file with no role here can authenticate and do nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nodes.runtime import keys
from nodes.runtime.config import ConfigError, SecurityConfig

#: Every topic and who may publish it. Outside identities: ``operator`` (a person's
#: tools: an initial pose, a goal), ``observer`` (read-only: dashboards, the tests'
#: probes), ``replay`` (publishes recorded sensor data, never commands).
WRITERS: dict[keys.Topic, tuple[str, ...]] = {
    keys.SCAN: ("driver", "replay"),
    keys.ODOM: ("driver", "replay"),
    keys.CMD_VEL: ("planner",),
    keys.BATTERY: ("driver", "replay"),
    keys.BASE_STATE: ("driver", "replay"),
    keys.POSE: ("localiser",),
    keys.PARTICLES: ("localiser",),
    keys.INITIAL_POSE: ("operator",),
    keys.MAP: ("map_server",),
    keys.PATROL_MAP: ("mapper",),
    keys.GOAL: ("patrol", "operator"),
    keys.PLAN: ("planner",),
    keys.NAV_STATUS: ("planner",),
    keys.PATROL_STATE: ("patrol",),
    keys.PATROL_REPORT: ("patrol",),
    keys.MAP_EVENTS: ("map_server",),
    keys.ROSOUT: ("*",),
    keys.CLOCK: ("sim", "replay"),
    keys.GROUND_TRUTH: ("sim", "replay"),
}
#: Every service: who serves it, and who may query it ("*": every identity).
SERVERS: dict[keys.Service, tuple[tuple[str, ...], tuple[str, ...]]] = {
    keys.MAP_PREDICT: (("map_server",), ("*",)),
    keys.MAP_INTEGRATE: (("map_server",), ("mapper",)),
}

_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_WRITE = ["put", "delete", "declare_queryable", "reply"]
_ALL = _READ + _WRITE + ["liveliness_token"]


def read_users(path: str | Path) -> dict[str, str]:
    """The ``user:password`` lines of a users file (blank lines and ``#`` comments
    skipped); :class:`ConfigError` naming the file and line on anything else."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the users file ({exc})") from exc
    users: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ConfigError(f"{path}:{n}: expected user:password")
        if user in users:
            raise ConfigError(f"{path}:{n}: user {user!r} appears twice")
        users[user] = password
    if not users:
        raise ConfigError(f"{path}: no users")
    return users


def _may(role: str, user: str) -> bool:
    return role == "*" or role == user


def access_control(ns: str, users: list[str]) -> dict[str, Any]:
    """The router's ACL (Zenoh ``access_control``) for namespace ``ns`` and ``users``."""
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": _READ, "key_exprs": [f"{ns}/**", f"{ns}/@node/**"]},
        # What the router forwards to a session: it is the ingress side that decides
        # who wrote it.
        {"id": "receive", "permission": "allow", "flows": ["egress"], "messages": _ALL,
         "key_exprs": [f"{ns}/**", f"{ns}/@node/**"]},
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for user in users:
        owned = [t.key(ns) for t, who in WRITERS.items() if any(_may(w, user) for w in who)]
        served = [s.key(ns) for s, (by, _) in SERVERS.items() if any(_may(w, user) for w in by)]
        asks = [s.key(ns) for s, (_, q) in SERVERS.items() if any(_may(w, user) for w in q)]
        mine = [f"rules-{user}-"]
        own_rules = []
        if owned or served:
            # A latched topic answers late joiners from a queryable on its own key.
            own_rules.append({"messages": _WRITE, "key_exprs": owned + served})
        own_rules.append({"messages": ["liveliness_token"],
                          "key_exprs": [keys.liveliness_key(ns, user)]})
        # Each session answers its own counters (Node.stats).
        own_rules.append({"messages": ["declare_queryable", "reply"],
                          "key_exprs": [keys.stats_key(ns, user)]})
        if asks:
            own_rules.append({"messages": ["query"], "key_exprs": asks})
        ids = []
        for i, r in enumerate(own_rules):
            rid = f"{mine[0]}{i}"
            rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], **r})
            ids.append(rid)
        subjects.append({"id": f"user-{user}", "usernames": [user]})
        policies.append({"id": f"policy-{user}", "rules": ["read", "receive", *ids],
                         "subjects": [f"user-{user}"]})
        # Querying a service one may not use is denied outright, so that a wildcard
        # read rule can never let it through.
        denied = [s.key(ns) for s, (_, q) in SERVERS.items()
                  if not any(_may(w, user) for w in q)]
        if denied:
            rid = f"deny-query-{user}"
            rules.append({"id": rid, "permission": "deny", "flows": ["ingress"],
                          "messages": ["query"], "key_exprs": denied})
            policies[-1]["rules"].append(rid)
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def router_settings(sec: SecurityConfig, ns: str) -> list[tuple[str, Any]]:
    """(config path, value) pairs for the router: the users, TLS, the ACL."""
    users = read_users(sec.users_file)
    out: list[tuple[str, Any]] = [
        ("transport/auth/usrpwd/dictionary_file", str(Path(sec.users_file).resolve())),
    ]
    if sec.tls_router_certificate is not None and sec.tls_router_private_key is not None:
        out.append(("transport/link/tls/listen_certificate",
                    str(Path(sec.tls_router_certificate).resolve())))
        out.append(("transport/link/tls/listen_private_key",
                    str(Path(sec.tls_router_private_key).resolve())))
    if sec.access_control:
        out.append(("access_control", access_control(ns, sorted(users))))
    return out


def client_settings(sec: SecurityConfig, identity: str | None) -> list[tuple[str, Any]]:
    """(config path, value) pairs for a session joining as ``identity`` (None: no
    credentials, which a secure router refuses)."""
    out: list[tuple[str, Any]] = []
    if identity is not None:
        users = read_users(sec.users_file)
        if identity not in users:
            raise ConfigError(f"{sec.users_file}: no user {identity!r} (the node's name)")
        out += [("transport/auth/usrpwd/user", identity),
                ("transport/auth/usrpwd/password", users[identity])]
    if sec.tls_ca_certificate is not None:
        out.append(("transport/link/tls/root_ca_certificate",
                    str(Path(sec.tls_ca_certificate).resolve())))
    return out


#: Users ``fremen-nav secure init`` writes besides the nodes: see :data:`WRITERS`.
OUTSIDE_USERS = ("observer", "operator", "replay")


def write_users(path: str | Path, users: list[str]) -> dict[str, str]:
    """A users file with a fresh random password per user, readable by its owner only."""
    import secrets

    from fremen.storage import atomic_write_bytes

    table = {u: secrets.token_urlsafe(18) for u in users}
    atomic_write_bytes(path, "".join(f"{u}:{p}\n" for u, p in table.items()).encode())
    Path(path).chmod(0o600)
    return table


def make_certificates(folder: str | Path, hosts: tuple[str, ...] = ("localhost", "127.0.0.1"),
                      days: int = 365) -> dict[str, Path]:
    """A self-signed CA and a router certificate for ``hosts`` (EC P-256), made with the
    ``openssl`` command; returns the paths of ``ca``, ``router_certificate`` and
    ``router_private_key``. Raises RuntimeError when openssl fails or is missing."""
    import ipaddress
    import shutil
    import subprocess

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    exe = shutil.which("openssl")
    if exe is None:
        raise RuntimeError("openssl is not installed: cannot make the TLS certificates")
    names = []
    for h in hosts:
        try:
            ipaddress.ip_address(h)
            names.append(f"IP:{h}")
        except ValueError:
            names.append(f"DNS:{h}")
    (out / "router.ext").write_text(f"subjectAltName={','.join(names)}\n")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    steps = [
        [exe, "req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days),
         "-subj", "/CN=fremen-nav stack CA"],
        [exe, "req", *ec, "-keyout", "router.key", "-out", "router.csr",
         "-subj", f"/CN={hosts[0]}"],
        [exe, "x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
         "-CAcreateserial", "-out", "router.pem", "-days", str(days), "-extfile", "router.ext"],
    ]
    for argv in steps:
        proc = subprocess.run(argv, cwd=out, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"openssl failed: {proc.stderr.strip()[-500:]}")
    for key in ("ca.key", "router.key"):
        (out / key).chmod(0o600)
    return {"ca": out / "ca.pem", "router_certificate": out / "router.pem",
            "router_private_key": out / "router.key"}
