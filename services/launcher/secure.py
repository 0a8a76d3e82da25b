"""An authenticated, access-controlled bus: certificates, Zenoh configs and access rules.

Every process gets its own X.509 certificate whose common name is its role (``controller``,
``gateway``, ...), signed by a certificate authority made for the deployment. The router
listens only on TLS with mutual authentication: a session without a certificate of that
authority cannot connect at all. Services connect as Zenoh *clients*, so every message passes
the router, where the access-control rules (``default_permission: deny``) let each role
publish only the keys it owns and subscribe only to the keys it reads:

=========== ========================================== =========================================
role        publishes                                  subscribes to
=========== ========================================== =========================================
sim         camera/frame, sim/ground_truth, sim/clock  -
camera      camera/frame (flight, when no sim runs)    -
detector    detector/observation                       camera/frame, tracker/state,
                                                       gateway/telemetry, sim/clock
tracker     tracker/state                              detector/observation, sim/clock
controller  controller/setpoint                        tracker/state, gateway/telemetry, sim/clock
gateway     gateway/telemetry, gateway/sent            controller/setpoint, tracker/state,
                                                       sim/clock
observer    -                                          everything (``padland up`` follows the run)
=========== ========================================== =========================================

and each its own ``<role>/status`` and liveliness token ``<role>/alive``. Pure apart from
writing files: :func:`write_deployment` makes a CA, one key and certificate per role and one
Zenoh JSON5 config per role in a directory (private keys mode 0600, never to be committed).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from schemas import keys

CERT_VALID_DAYS = 2  # [days] throw-away certificates for one run; `padland secure` takes --days
CONNECT_TIMEOUT_MS = 10_000  # [ms] a service that cannot reach the router gives up (exit 2)

# role -> (streams it publishes, streams it subscribes to)
ROLES: dict[str, tuple[tuple[tuple[str, str], ...], tuple[tuple[str, str], ...]]] = {
    "router": ((), ()),
    "sim": ((keys.FRAME, keys.GROUND_TRUTH, keys.SIM_CLOCK), ()),
    "camera": ((keys.FRAME,), ()),
    # The detector reads the track state for its region of interest; the gateway, for
    # LANDING_TARGET (landing_mode landing_target).
    "detector": ((keys.OBSERVATION,), (keys.FRAME, keys.TRACK_STATE, keys.TELEMETRY,
                                       keys.SIM_CLOCK)),
    "tracker": ((keys.TRACK_STATE,), (keys.OBSERVATION, keys.SIM_CLOCK)),
    "controller": ((keys.SETPOINT,), (keys.TRACK_STATE, keys.TELEMETRY, keys.SIM_CLOCK)),
    "gateway": ((keys.TELEMETRY, keys.SETPOINT_SENT),
                (keys.SETPOINT, keys.TRACK_STATE, keys.SIM_CLOCK)),
    "observer": ((), ()),  # reads every key of the vehicle; see access_control()
}
OBSERVER = "observer"
FLIGHT_ROLES = ("camera", "detector", "tracker", "controller", "gateway")  # a real drone
EXAMPLE_DIR = Path("/etc/padland/secure")  # where the shipped example configs expect keys
EXAMPLE_ENDPOINT = "tls/192.168.1.10:7447"  # the drone's address in the shipped examples


@dataclass(frozen=True)
class Deployment:
    """Where one deployment's files are: ``config(role)`` is the Zenoh config of that role."""

    directory: Path
    endpoint: str

    def config(self, role: str) -> Path:
        """The Zenoh JSON5 config file of ``role``."""
        return self.directory / f"zenoh-{role}.json5"

    def key(self, role: str) -> Path:
        """The private key of ``role`` (PEM, mode 0600)."""
        return self.directory / f"{role}.key"

    def certificate(self, role: str) -> Path:
        """The certificate of ``role`` (PEM), its common name the role."""
        return self.directory / f"{role}.pem"

    @property
    def ca(self) -> Path:
        """The certificate authority every party trusts."""
        return self.directory / "ca.pem"


def frame_publisher(roles: Iterable[str]) -> str:
    """Who owns ``camera/frame``: the sim when it runs, else the camera (one publisher)."""
    return "sim" if "sim" in set(roles) else "camera"


def access_control(vehicle: str, roles: Iterable[str]) -> dict[str, object]:
    """The router's ``access_control`` section for these roles (deny unless allowed)."""
    roles = list(dict.fromkeys([*roles, OBSERVER]))
    frames = frame_publisher(roles)
    v = vehicle
    everything = f"{keys.ROOT}/{v}/**"
    rules: list[dict[str, object]] = [
        # Declarations and tokens flow to everyone (metadata: who listens, who is alive).
        {"id": "to-all-declarations", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber", "liveliness_token", "reply"],
         "key_exprs": [everything]},
    ]
    policies: list[dict[str, object]] = []
    subjects = [{"id": role, "cert_common_names": [role]} for role in roles]
    for role in roles:
        if role == OBSERVER:
            publishes: list[str] = []
            reads = [everything]
        else:
            writes, subs = ROLES[role]
            writes = tuple(s for s in writes if s != keys.FRAME or role == frames)
            publishes = [keys.stream_key(v, s) for s in writes]
            reads = [keys.stream_key(v, s) for s in subs]
        own = [keys.status_key(v, role)]
        mine = [f"{role}-publish", f"{role}-alive", "to-all-declarations"]
        rules += [
            {"id": f"{role}-publish", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": publishes + own},
            {"id": f"{role}-alive", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": [keys.alive_key(v, role)]},
        ]
        if reads:
            rules += [
                {"id": f"{role}-subscribe", "permission": "allow", "flows": ["ingress"],
                 "messages": ["declare_subscriber"], "key_exprs": reads},
                {"id": f"{role}-receive", "permission": "allow", "flows": ["egress"],
                 "messages": ["put"], "key_exprs": reads},
            ]
            mine += [f"{role}-subscribe", f"{role}-receive"]
        if role == OBSERVER:
            rules.append({"id": "observer-liveliness", "permission": "allow",
                          "flows": ["ingress"],
                          "messages": ["declare_liveliness_subscriber", "liveliness_query"],
                          "key_exprs": [keys.all_alive(v)]})
            mine.append("observer-liveliness")
        policies.append({"id": f"{role}-policy", "rules": mine, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _issue(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, role: str,
           hosts: Iterable[str], days: float, out: Deployment) -> None:
    now = datetime.datetime.now(datetime.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256()))
    _write_private(out.key(role), key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    out.certificate(role).write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _ca(days: float, out: Deployment) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    now = datetime.datetime.now(datetime.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name("padland-ca"))
            .issuer_name(_name("padland-ca")).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    out.ca.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return key, cert


def router_config(out: Deployment, vehicle: str, roles: Iterable[str]) -> dict[str, object]:
    """The router's Zenoh config: listen on TLS only, mutual authentication, access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": [out.endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(out.ca), "enable_mtls": True,
            "listen_private_key": str(out.key("router")),
            "listen_certificate": str(out.certificate("router"))}}},
        "access_control": access_control(vehicle, roles),
    }


def client_config(out: Deployment, role: str) -> dict[str, object]:
    """A service's Zenoh config: a client of the router over TLS with its own certificate.

    The observer (``padland up``, opened before its router) is a peer that keeps retrying;
    services are clients that give up after CONNECT_TIMEOUT_MS.
    """
    mode = "peer" if role == OBSERVER else "client"
    connect: dict[str, object] = {"endpoints": [out.endpoint]}
    if mode == "client":
        connect.update(timeout_ms={"client": CONNECT_TIMEOUT_MS},
                       exit_on_failure={"client": True})
    return {
        "mode": mode,
        "connect": connect,
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(out.ca), "enable_mtls": True,
            "connect_private_key": str(out.key(role)),
            "connect_certificate": str(out.certificate(role))}}},
    }


def write_deployment(directory: Path, endpoint: str, vehicle: str, roles: Iterable[str],
                     hosts: Iterable[str] = ("localhost", "127.0.0.1"),
                     days: float = CERT_VALID_DAYS) -> Deployment:
    """Write a CA, a key and certificate per role (and the router) and each role's config.

    Args:
        directory: created if needed (mode 0700); holds private keys: keep it out of git.
        endpoint: the router's ``tls/<host>:<port>``; its host must be in ``hosts``.
        vehicle: the vehicle id the access rules are for.
        roles: the services that will run (the router and the observer are added).
        hosts: names and addresses the router's certificate is valid for.
        days: validity of every certificate.
    """
    directory.mkdir(parents=True, exist_ok=True)
    directory.chmod(0o700)
    out = Deployment(directory, endpoint)
    roles = list(dict.fromkeys(["router", *roles, OBSERVER]))
    ca_key, ca_cert = _ca(days, out)
    for role in roles:
        _issue(ca_key, ca_cert, role, hosts, days, out)
    out.config("router").write_text(json.dumps(router_config(out, vehicle, roles), indent=2))
    for role in roles:
        if role != "router":
            out.config(role).write_text(json.dumps(client_config(out, role), indent=2))
    return out


def example_configs(vehicle: str = "uav1") -> dict[str, str]:
    """The shipped ``deploy/zenoh/*.json5`` examples: a flight deployment in EXAMPLE_DIR."""
    out = Deployment(EXAMPLE_DIR, EXAMPLE_ENDPOINT)
    roles = ["router", *FLIGHT_ROLES, OBSERVER]
    files = {"router.json5": router_config(out, vehicle, roles)}
    files.update({f"{role}.json5": client_config(out, role) for role in roles[1:]})
    return {name: json.dumps(conf, indent=2) + "\n" for name, conf in files.items()}
