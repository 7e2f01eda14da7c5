"""Certificates for remote operation: a CA of the lab's own, the robot's certificate,
and one client certificate per person or tablet, with the role it was issued for.

    exoctl certs init DIR [--robot NAME] [--host HOST ...]
    exoctl certs issue DIR NAME --role viewer|operator [--days N]
    exoctl certs revoke DIR NAME
    exoctl certs list DIR

DIR holds ca.pem / ca.key (keep the key off the robot once the clients are issued),
robot.pem / robot.key (SAN localhost, 127.0.0.1 and each --host), NAME.pem / NAME.key
per client, and roles.toml: who may do what. Keys are written 0600. The certificate's
common name is the identity the daemon's ACL and audit trail use.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from exoctl.core.errors import UsageError

ROLES = ("viewer", "operator")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")  # also a Zenoh key chunk: no '/', '*', '$', '#', '?'


class CertError(UsageError):
    """A certificate operation that cannot be done (one line)."""


@dataclass(frozen=True)
class Client:
    name: str
    role: str
    serial: str
    not_after: str


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _load(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise CertError(
            f"{folder}: no CA here ({Path(exc.filename).name} missing): run exoctl certs init {folder}"
        ) from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{folder}/ca.key: not an EC key")
    return ca, key


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [x509.NameAttribute(NameOID.ORGANIZATION_NAME, "exoctl"), x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    )


def _check_name(name: str, what: str) -> None:
    if not NAME_RE.match(name):
        raise CertError(f"{what} {name!r}: letters, digits, '_', '.', '-' only (1-63 characters)")


def init(folder: Path, robot: str = "leg1", hosts: tuple[str, ...] = (), days: int = 3650) -> list[Path]:
    """A new CA and the robot's certificate in folder (refuses to overwrite a CA)."""
    _check_name(robot, "robot name")
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / "ca.key").exists():
        raise CertError(f"{folder}: a CA is already there (ca.key): refusing to replace it")
    now = dt.datetime.now(dt.UTC)
    ca_key = _key()
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name(f"exoctl CA ({robot})"))
        .issuer_name(_name(f"exoctl CA ({robot})"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_key(folder / "ca.key", ca_key)
    _write_cert(folder / "ca.pem", ca)
    names: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    _issue(folder, ca, ca_key, "robot", robot, names, server=True, days=days)
    (folder / "roles.toml").write_text(
        f"# exoctl remote operation: who may do what on {robot}. Written by `exoctl certs`;\n"
        "# a client whose entry is gone is refused everything at the daemon's next start.\n"
    )
    return [folder / "ca.pem", folder / "ca.key", folder / "robot.pem", folder / "robot.key", folder / "roles.toml"]


def _issue(
    folder: Path,
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    stem: str,
    cn: str,
    names: list[x509.GeneralName],
    server: bool,
    days: int,
    not_before: dt.datetime | None = None,
) -> x509.Certificate:
    key = _key()
    start = not_before or dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    usage = (
        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
        if server
        else [ExtendedKeyUsageOID.CLIENT_AUTH]
    )
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
    )
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    _write_key(folder / f"{stem}.key", key)
    _write_cert(folder / f"{stem}.pem", cert)
    return cert


def issue(folder: Path, name: str, role: str, days: int = 365, not_before: dt.datetime | None = None) -> list[Path]:
    """A client certificate and key for name, with its role recorded in roles.toml."""
    _check_name(name, "client name")
    if role not in ROLES:
        raise CertError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    if name in ("robot", "ca"):
        raise CertError(f"client name {name!r} is taken by the robot's own files")
    ca, ca_key = _load(folder)
    cert = _issue(folder, ca, ca_key, name, name, [x509.DNSName(name)], server=False, days=days, not_before=not_before)
    clients = {c.name: c for c in read_roles(folder)}
    clients[name] = Client(name, role, format(cert.serial_number, "x"), cert.not_valid_after_utc.isoformat())
    _write_roles(folder, clients.values())
    return [folder / f"{name}.pem", folder / f"{name}.key"]


def revoke(folder: Path, name: str) -> None:
    """Take name out of roles.toml (and its files out of folder): refused everything at the next start."""
    clients = {c.name: c for c in read_roles(folder)}
    if name not in clients:
        raise CertError(f"{folder}/roles.toml: no client {name!r}")
    del clients[name]
    _write_roles(folder, clients.values())
    for suffix in (".pem", ".key"):
        (folder / f"{name}{suffix}").unlink(missing_ok=True)


def read_roles(folder: Path) -> list[Client]:
    path = folder / "roles.toml"
    try:
        table = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CertError(f"{path}: missing (run exoctl certs init {folder})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CertError(f"{path}: not valid TOML: {exc}") from None
    out = []
    for name, entry in table.get("clients", {}).items():
        if not NAME_RE.match(name) or not isinstance(entry, dict) or entry.get("role") not in ROLES:
            raise CertError(f"{path}: clients.{name}: needs role = viewer | operator")
        out.append(Client(name, entry["role"], str(entry.get("serial", "")), str(entry.get("not_after", ""))))
    return out


def _write_roles(folder: Path, clients) -> None:
    lines = [
        "# exoctl remote operation: who may do what. Written by `exoctl certs`; a client whose entry",
        "# is gone is refused everything at the daemon's next start.",
        "",
    ]
    for c in sorted(clients, key=lambda c: c.name):
        lines += [
            f"[clients.{c.name}]",
            f'role = "{c.role}"',
            f'serial = "{c.serial}"',
            f'not_after = "{c.not_after}"',
            "",
        ]
    (folder / "roles.toml").write_text("\n".join(lines))


def common_name(cert_pem: Path) -> str:
    """The CN of a certificate file (a client's identity)."""
    try:
        cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    except FileNotFoundError:
        raise CertError(f"{cert_pem}: no such certificate") from None
    except ValueError as exc:
        raise CertError(f"{cert_pem}: not a PEM certificate: {exc}") from None
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not attrs:
        raise CertError(f"{cert_pem}: the certificate has no common name")
    return str(attrs[0].value)
