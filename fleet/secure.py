"""``fleet secure init``: per-role Zenoh configs with mutual TLS, user/password and access control.

One directory holds everything a secured fleet needs:

* ``ca.pem`` (and ``ca.key``, kept 0600 to sign more hosts later: keep it off the robots), a
  certificate authority made for this fleet alone;
* ``<role>.pem`` / ``<role>.key``: a certificate per role, common name = the role
  (``router``, ``world``, ``agent-r1``, ``bridge-r1``, ``recorder``, ``operator``, ``viewer``);
* ``passwords.txt``: the router's user/password dictionary (``user:password`` per line);
* ``<role>.json5``: the Zenoh config of each role. ``router.json5`` listens (TLS, mTLS, the
  dictionary, the access-control rules): it is for ``fleet router`` or a world that is itself the
  router (``fleet up --secure``); every other role connects with its own certificate and its own
  user and password.

The rules are enforced by the router (default deny) on what each authenticated peer sends it
(ingress): only the world (or r1's bridge) publishes r1's pose and sonar and the tick; only r1's
agent publishes r1's command and state; the operator publishes formation requests; the recorder
and viewers only subscribe. What the router forwards to its peers (egress) is not filtered: the
data is not secret, its origin is what matters. A subject is a user name AND a certificate
common name, so a stolen password without the matching key, or a key without the password, is
refused (the TLS handshake already refuses a certificate of another CA).
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from schemas import keys
from schemas.config import Scenario
from schemas.errors import FleetError

LEASE_MS = 10000
"""Zenoh link lease: a peer silent this long is declared gone (4 keep-alives per lease)."""
CONNECT_TIMEOUT_MS = 10000
CERT_DAYS = 825
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


@dataclass(frozen=True)
class Grant:
    """What one role may send the router: message kinds on key expressions (relative to the namespace)."""

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ("**",)
    query: tuple[str, ...] = ()
    queryable: tuple[str, ...] = ()
    token: tuple[str, ...] = ()


def grants(scn: Scenario) -> dict[str, Grant]:
    """Every role of ``scn``'s fleet and what it may publish, query, serve and declare."""
    robots = [r.id for r in scn.robots]
    squads = ("squads",) if scn.has_squads else ()  # every squad's formation, a world of squads only
    out = {
        "world": Grant(put=("world/tick", "world/map", "robot/*/pose", "robot/*/sonar", "robot/*/truth",
                            "robot/*/inputs", "formation", *squads, "event"),
                       queryable=("world/**",), token=("alive/world/world",)),
        "recorder": Grant(query=("world/run",), token=("alive/recorder/recorder",)),
        "operator": Grant(put=("formation/request",), subscribe=("event",)),
        "viewer": Grant(query=("world/run",)),
    }
    for rid in robots:
        out[f"agent-{rid}"] = Grant(put=(f"robot/{rid}/cmd", f"robot/{rid}/state", f"robot/{rid}/report"),
                                    query=(f"world/config/{rid}", "world/formation/*"), token=(f"alive/agent/{rid}",))
        # fleet bridge (world --backend bridges): publishes its robot's readings, drives it with its
        # agent's commands, anchors a restart on the world's held pose (fleet/bridge.py)
        out[f"bridge-{rid}"] = Grant(put=(f"robot/{rid}/pose", f"robot/{rid}/sonar"),
                                     subscribe=("world/tick", f"robot/{rid}/cmd", f"robot/{rid}/pose", "event",
                                                "alive/**"),
                                     token=(f"alive/bridge/{rid}",))
    return out


def _rules(role: str, g: Grant, ns: str) -> list[dict[str, object]]:
    def rule(kind: str, messages: list[str], exprs: tuple[str, ...]) -> dict[str, object]:
        return {"id": f"{role}-{kind}", "permission": "allow", "flows": ["ingress"], "messages": messages,
                "key_exprs": [f"{ns}/{e}" for e in exprs]}

    out = [rule("sub", ["declare_subscriber"], g.subscribe),
           # every role may see who is alive (agents watch the world, the world every process)
           rule("alive", ["declare_liveliness_subscriber", "liveliness_query"], ("alive/**",))]
    for kind, messages, exprs in (("put", ["put"], g.put), ("query", ["query"], g.query),
                                  ("serve", ["declare_queryable", "reply"], g.queryable),
                                  ("token", ["liveliness_token"], g.token)):
        if exprs:
            out.append(rule(kind, messages, exprs))
    return out


def access_control(scn: Scenario, ns: str) -> dict[str, object]:
    """The router's ``access_control`` section: default deny, one subject per role."""
    rules: list[dict[str, object]] = [{"id": "egress", "permission": "allow", "flows": ["egress"],
                                       "messages": list(ALL_MESSAGES), "key_exprs": [f"{ns}/**"]}]
    subjects, policies = [], []
    for role, g in grants(scn).items():
        mine = _rules(role, g, ns)
        rules += mine
        subjects.append({"id": role, "usernames": [role], "cert_common_names": [role]})
        policies.append({"id": role, "subjects": [role], "rules": ["egress", *(r["id"] for r in mine)]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def transport_common() -> dict[str, object]:
    """Lease and keep-alive shared by every role (see docs/HARDWARE.md, "Deploying on real robots")."""
    return {"link": {"tx": {"lease": LEASE_MS, "keep_alive": 4}}}


def _tls(d: Path, role: str, listen: bool) -> dict[str, object]:
    tls: dict[str, object] = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
                              "connect_certificate": str(d / f"{role}.pem"),
                              "connect_private_key": str(d / f"{role}.key"), "verify_name_on_connect": True}
    if listen:
        tls.update(listen_certificate=str(d / f"{role}.pem"), listen_private_key=str(d / f"{role}.key"))
    return tls


def role_config(d: Path, role: str, password: str | None) -> dict[str, object]:
    """The Zenoh config of ``role``: the router's (password None) checks, the others authenticate."""
    transport = transport_common()
    transport["link"]["tls"] = _tls(d, role, listen=password is None)  # type: ignore[index]
    transport["link"]["protocols"] = ["tls"]  # type: ignore[index]
    if password is None:
        transport["auth"] = {"usrpwd": {"dictionary_file": str(d / "passwords.txt")}}
    else:
        transport["auth"] = {"usrpwd": {"user": role, "password": password}}
    conf: dict[str, object] = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                               "transport": transport}
    if password is not None:  # a radio link can lose the first handshake: keep trying 10 s, not 2 s
        conf["connect"] = {"timeout_ms": CONNECT_TIMEOUT_MS}
    return conf


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "pioneer-fleet"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(path: Path, key: object) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(_pem_key(key))


def _san(hosts: tuple[str, ...]):
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _pem_key(key: object) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,  # type: ignore[attr-defined]
                             serialization.NoEncryption())


def _pem_cert(cert: object) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)  # type: ignore[attr-defined]


def new_ca(cn: str = "pioneer-fleet CA") -> tuple[object, object]:
    """A new CA key and self-signed certificate, in memory."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn)).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(hours=1))
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    return key, cert


def new_cert(role: str, ca: tuple[object, object], hosts: tuple[str, ...]) -> tuple[object, object]:
    """A key and certificate for ``role`` (common name), signed by ``ca``, for servers and clients, in memory.

    ``hosts`` (names or IP addresses) go into the subject alternative names, so a client that
    connects to one of them can check it reached the real router.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca_key, ca_cert = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca_cert.subject)  # type: ignore[attr-defined]
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(hours=1))
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(_san((role, *hosts)), critical=False)
            .sign(ca_key, hashes.SHA256()))  # type: ignore[arg-type]
    return key, cert


def _material(scn: Scenario, ns: str, d: Path, router_hosts: tuple[str, ...]
              ) -> tuple[tuple[object, object], list[tuple[str, object, object, dict[str, object]]]]:
    """A fleet's CA (its certificate written to ``d/ca.pem``), the router's password dictionary (written,
    0600) and, for the router and every role of ``scn``, its key, certificate and zenoh config (the router's
    with the access control), in memory: what ``init`` writes out and ``issue`` hands over."""
    ca = new_ca()
    (d / "ca.pem").write_bytes(_pem_cert(ca[1]))
    roles = list(grants(scn))
    passwords = {role: secrets.token_urlsafe(24) for role in roles}
    fd = os.open(d / "passwords.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("".join(f"{role}:{pw}\n" for role, pw in passwords.items()))
    out = []
    for role in ["router", *roles]:
        key, cert = new_cert(role, ca, router_hosts if role in ("router", "world") else ())
        conf = role_config(d, role, passwords.get(role))
        if role == "router":
            conf["access_control"] = access_control(scn, ns)
        out.append((role, key, cert, conf))
    return ca, out


def init(scn: Scenario, out: Path, ns: str = keys.DEFAULT_NS, hosts: tuple[str, ...] = (),
         force: bool = False) -> dict[str, object]:
    """Write a secured fleet's CA, certificates, passwords and per-role configs into ``out``.

    ``hosts``: the names or addresses the router is reached at (127.0.0.1 and localhost always).

    Raises:
        FleetError: ``out`` already holds a CA and ``force`` is off, or it cannot be written.
    """
    keys.check_ns(ns)
    d = out.resolve()
    if (d / "ca.pem").exists() and not force:
        raise FleetError(f"{out} already holds a fleet CA: choose another -o, or --force to replace it")
    router_hosts = ("127.0.0.1", "localhost", *hosts)
    try:
        d.mkdir(parents=True, exist_ok=True)
        ca, material = _material(scn, ns, d, router_hosts)
        _write_key(d / "ca.key", ca[0])  # kept, 0600, to sign more hosts later
        for role, key, cert, conf in material:
            _write_key(d / f"{role}.key", key)
            (d / f"{role}.pem").write_bytes(_pem_cert(cert))
            _write_json(d / f"{role}.json5", conf, private=role != "router")
    except OSError as exc:
        raise FleetError(f"cannot write {out}: {exc.strerror or exc}") from None
    roles = [role for role, *_ in material[1:]]
    info = {"dir": str(d), "ns": ns, "scenario": scn.name, "roles": roles, "router_hosts": list(router_hosts)}
    _write_json(d / "secure.json", info)
    return info


def _write_json(path: Path, obj: object, private: bool = False) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(obj, indent=2) + "\n")


def role_file(secure_dir: Path, role: str) -> str:
    """The config file of ``role`` in a ``fleet secure init`` directory.

    Raises:
        FleetError: the directory has no config for that role (another scenario's directory?).
    """
    path = secure_dir.resolve() / f"{role}.json5"
    if not path.exists():
        raise FleetError(f"{secure_dir} has no {path.name}: make it with fleet secure init SCENARIO -o {secure_dir}")
    return str(path)


def check_dir(secure_dir: Path, scn: Scenario, ns: str) -> None:
    """Refuse a secure directory made for another namespace or lacking a robot of ``scn``.

    Raises:
        FleetError: what does not match.
    """
    try:
        info = json.loads((secure_dir / "secure.json").read_text())
    except (OSError, ValueError):
        raise FleetError(f"{secure_dir} is not a fleet secure init directory (no secure.json)") from None
    if info.get("ns") != ns:
        raise FleetError(f"{secure_dir} was made for namespace {info.get('ns')}, not {ns}: "
                         f"fleet secure init SCENARIO -o DIR --ns {ns}")
    missing = [r.id for r in scn.robots if f"agent-{r.id}" not in info.get("roles", [])]
    if missing:
        raise FleetError(f"{secure_dir} has no credentials for robot {', '.join(missing)}: "
                         "fleet secure init this scenario")


_TLS_FILES = {"root_ca_certificate": "ca", "connect_certificate": "cert", "listen_certificate": "cert",
              "connect_private_key": "key", "listen_private_key": "key"}


def _inline(conf: dict[str, object], material: dict[str, bytes]) -> dict[str, object]:
    """``conf`` with every TLS file path replaced by the file's content (zenoh's ``*_base64`` keys)."""
    tls = conf["transport"]["link"]["tls"]  # type: ignore[index]
    for name, which in _TLS_FILES.items():
        if name in tls:
            del tls[name]
            tls[f"{name}_base64"] = base64.b64encode(material[which]).decode()
    return conf


@dataclass(frozen=True)
class RunCredentials:
    """The credentials ``fleet up`` makes for one run, held in its memory (:func:`issue`).

    ``configs``: each role's zenoh config, its certificate and key inline, handed to that role's process
    alone (``transport.handover``), never written. On disk, in ``dir``: the CA's certificate, the
    operator's files (``fleet formation set --out RUN`` steers the run as its operator), and the router's
    password dictionary, which zenoh reads from a file only: :meth:`forget_dictionary` once the world listens.
    """

    dir: Path
    configs: dict[str, str]

    def config(self, role: str) -> str:
        return self.configs[role]

    def forget_dictionary(self) -> None:
        """Remove the router's password dictionary (read by the world when its session opened)."""
        (self.dir / "passwords.txt").unlink(missing_ok=True)


def issue(scn: Scenario, ns: str, d: Path) -> RunCredentials:
    """One run's CA, certificates, passwords and configs, made in memory (``ca.key`` is never written).

    Raises:
        FleetError: ``d`` cannot be made.
    """
    keys.check_ns(ns)
    try:
        d.mkdir(mode=0o700, parents=True)
        ca, material = _material(scn, ns, d, ("127.0.0.1", "localhost"))
        ca_pem = _pem_cert(ca[1])
        configs: dict[str, str] = {}
        for role, key, cert, conf in material:
            if role == "operator":  # the person's: on disk, 0600, for fleet formation set --out RUN
                _write_key(d / "operator.key", key)
                (d / "operator.pem").write_bytes(_pem_cert(cert))
                _write_json(d / "operator.json5", conf, private=True)
            configs[role] = json.dumps(_inline(conf, {"ca": ca_pem, "cert": _pem_cert(cert), "key": _pem_key(key)}))
    except OSError as exc:
        raise FleetError(f"cannot write {d}: {exc.strerror or exc}") from None
    return RunCredentials(d, configs)
