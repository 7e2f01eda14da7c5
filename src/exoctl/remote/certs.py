"""Certificates for remote operation: a CA of the lab's own, the robot's certificate,
and one client certificate per person or tablet, with the role it was issued for.

    exoctl certs init DIR [--robot NAME] [--host HOST ...]      # alone: a clinic's CA
    exoctl certs issue DIR NAME --role viewer|operator [--robots A,B [--elsewhere viewer]] [--days N]
    exoctl certs issue DIR NAME --role robot                  # a robot joining the clinic's router
    exoctl certs issue DIR router --role router [--host HOST ...]
    exoctl certs revoke DIR NAME
    exoctl certs list DIR

DIR holds ca.pem / ca.key (keep the key off the robot once the clients are issued),
robot.pem / robot.key (SAN localhost, 127.0.0.1 and each --host), NAME.pem / NAME.key
per client, roles.toml (who may do what) and revoked.toml (every certificate ever
revoked, by serial). Keys are written 0600, never through a link, never over a file.

Each certificate has an identity of its own: its common name is NAME.SERIAL (the first
12 hex digits of its serial), which the daemon's ACL and audit trail use. A revoked
certificate's identity is never valid again, even when its NAME is issued anew.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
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

ROLES = ("viewer", "operator")  # what a person's certificate may do on a robot (access.py)
FLEET_ROLES = ("robot", "router")  # a clinic's machines: a robot joining the router, the router itself
ISSUABLE = ROLES + FLEET_ROLES
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,40}$")  # also a Zenoh key chunk: no '/', '*', '$', '#', '?'
RESERVED = ("robot", "ca", "roles", "revoked", "router")  # the folder's own files
SERIAL_DIGITS = 12  # of the serial, in the common name


class CertError(UsageError):
    """A certificate operation that cannot be done (one line)."""


@dataclass(frozen=True)
class Client:
    """One client certificate as roles.toml records it."""

    name: str
    role: str
    serial: str
    not_after: str
    cn: str = ""  # the identity; entries written before per-certificate identities have the name
    robots: tuple[str, ...] = ()  # the role holds on these robots only (none given: on every one)
    elsewhere: str = ""  # on the others: "viewer", or "" (nothing)

    @property
    def identity(self) -> str:
        return self.cn or self.name

    def role_on(self, robot: str) -> str | None:
        """This certificate's role on `robot` (None: nothing there; robots and routers command none)."""
        if self.role not in ROLES:
            return None
        if not self.robots or robot in self.robots:
            return self.role
        return self.elsewhere or None


@dataclass(frozen=True)
class Revoked:
    """A certificate that is never valid again (revoked.toml)."""

    name: str
    serial: str
    cn: str
    revoked_at: str


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_new(path: Path, data: bytes, mode: int) -> None:
    """A new file, never over an existing one nor through a link (a planted symlink fails)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    except FileExistsError:
        raise CertError(f"{path}: already there: refusing to replace it") from None
    except OSError as exc:
        raise CertError(f"{path}: cannot write: {exc.strerror or exc}") from None
    with os.fdopen(fd, "wb") as f:
        os.fchmod(f.fileno(), mode)
        f.write(data)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    _write_new(path, data, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    _write_new(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _replace_text(path: Path, text: str) -> None:
    """Rewrite a table atomically (a link at path is replaced, never followed)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.unlink(missing_ok=True)
    _write_new(tmp, text.encode(), 0o644)
    os.replace(tmp, path)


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
    if not NAME_RE.fullmatch(name):
        raise CertError(f"{what} {name!r}: letters, digits, '_', '.', '-' only (1-41 characters)")


def _host_names(hosts: tuple[str, ...]) -> list[x509.GeneralName]:
    """localhost, 127.0.0.1 and the hosts given: the names a server's certificate answers to."""
    names: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return names


def init(folder: Path, robot: str | None = None, hosts: tuple[str, ...] = (), days: int = 3650) -> list[Path]:
    """A new CA in folder (refuses to overwrite a CA), and with `robot` that robot's server
    certificate (robot.pem: remote operation straight to it). Alone: a clinic's CA."""
    if robot is not None:
        _check_name(robot, "robot name")
    folder.mkdir(parents=True, exist_ok=True)
    if (folder / "ca.key").exists():
        raise CertError(f"{folder}: a CA is already there (ca.key): refusing to replace it")
    now = dt.datetime.now(dt.UTC)
    ca_key = _key()
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name(f"exoctl CA ({robot or 'clinic'})"))
        .issuer_name(_name(f"exoctl CA ({robot or 'clinic'})"))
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
    if robot is not None:
        _issue(folder, ca, ca_key, "robot", robot, _host_names(hosts), server=True, days=days)
    _write_roles(folder, [])
    _write_revoked(folder, [])
    own = [folder / "robot.pem", folder / "robot.key"] if robot is not None else []
    return [folder / "ca.pem", folder / "ca.key", *own, folder / "roles.toml", folder / "revoked.toml"]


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
    serial: int | None = None,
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
        .serial_number(serial or x509.random_serial_number())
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


def issue(
    folder: Path,
    name: str,
    role: str,
    days: int = 365,
    not_before: dt.datetime | None = None,
    robots: tuple[str, ...] = (),
    elsewhere: str = "",
    hosts: tuple[str, ...] = (),
) -> list[Path]:
    """A certificate and key for name, its own identity NAME.SERIAL and its role in
    roles.toml. A name that holds a certificate is refused (revoke it first); a revoked
    name gets a new identity, and the revoked one stays revoked.

    robots: a person's role holds on these robots only, `elsewhere` ("viewer" or nothing) on
    the others. Role "robot": the robot NAME's certificate for joining a clinic's router;
    "router": the router's own (a server's, answering to localhost, 127.0.0.1 and `hosts`)."""
    _check_name(name, "client name")
    if role not in ISSUABLE:
        raise CertError(f"role must be one of {', '.join(ISSUABLE)}, got {role!r}")
    for r in robots:
        _check_name(r, "robot name")
    if robots and role not in ROLES:
        raise CertError(f"--robots: a {role} certificate is no person's; it takes no robots")
    if elsewhere not in ("", "viewer"):
        raise CertError(f"--elsewhere must be viewer or nothing, got {elsewhere!r}")
    if elsewhere and not robots:
        raise CertError("--elsewhere goes with --robots (the robots the role holds on)")
    if hosts and role != "router":
        raise CertError("--host names the router's addresses: only a router certificate takes it")
    if name.lower() in RESERVED and not (role == "router" and name == "router"):
        raise CertError(f"client name {name!r} is taken by the folder's own files")
    ca, ca_key = _load(folder)
    robot_cn = common_name(folder / "robot.pem") if (folder / "robot.pem").exists() else ""
    if name.casefold() == robot_cn.casefold():
        raise CertError(f"client name {name!r} is the robot's own name: no client may take it")
    clients = {c.name: c for c in read_roles(folder)}
    # names are people: anna and ANNA are one (and one file on a case-blind disk)
    held = next((c for c in clients.values() if c.name.casefold() == name.casefold()), None)
    if held is not None:
        raise CertError(
            f"{name!r} already has a certificate as {held.name!r} (serial {held.serial}): "
            f"exoctl certs revoke {folder} {held.name} first, or choose another name"
        )
    revoked = read_revoked(folder)
    serial = x509.random_serial_number()
    cn = f"{name}.{format(serial, 'x')[:SERIAL_DIGITS]}"
    if cn in {r.cn for r in revoked} or any(p.exists() for p in (folder / f"{name}.pem", folder / f"{name}.key")):
        raise CertError(f"{folder}/{name}.pem or .key is already there: remove it first")
    cert = _issue(
        folder,
        ca,
        ca_key,
        name,
        cn,
        _host_names(hosts) if role == "router" else [x509.DNSName(name)],
        server=role == "router",
        days=days,
        not_before=not_before,
        serial=serial,
    )
    clients[name] = Client(
        name, role, format(serial, "x"), cert.not_valid_after_utc.isoformat(), cn, tuple(robots), elsewhere
    )
    _write_roles(folder, clients.values())
    return [folder / f"{name}.pem", folder / f"{name}.key"]


def revoke(folder: Path, name: str) -> Revoked:
    """Move name's certificate to revoked.toml (by serial: never valid again) and delete
    its files here. The daemon refuses it from its next start or SIGHUP."""
    clients = {c.name: c for c in read_roles(folder)}
    if name not in clients:
        raise CertError(f"{folder}/roles.toml: no client {name!r}")
    c = clients.pop(name)
    gone = Revoked(c.name, c.serial, c.identity, dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    _write_revoked(folder, [*read_revoked(folder), gone])
    _write_roles(folder, clients.values())
    for suffix in (".pem", ".key"):
        (folder / f"{name}{suffix}").unlink(missing_ok=True)
    return gone


def _read_table(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CertError(f"{path}: missing (run exoctl certs init {path.parent})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CertError(f"{path}: not valid TOML: {exc}") from None


def read_roles(folder: Path) -> list[Client]:
    path = folder / "roles.toml"
    out = []
    folded: dict[str, str] = {}
    for name, entry in _read_table(path).get("clients", {}).items():
        if not NAME_RE.fullmatch(name) or not isinstance(entry, dict) or entry.get("role") not in ISSUABLE:
            raise CertError(f"{path}: clients.{name}: needs role = {' | '.join(ISSUABLE)}")
        if name.casefold() in folded:
            raise CertError(f"{path}: clients.{name} and clients.{folded[name.casefold()]} are one name (case aside)")
        folded[name.casefold()] = name
        cn = str(entry.get("cn", ""))
        if cn and not (cn.startswith(name + ".") and NAME_RE.fullmatch(cn.rpartition(".")[2])):
            raise CertError(f"{path}: clients.{name}: cn {cn!r} is not NAME.SERIAL")
        robots = entry.get("robots", [])
        if not isinstance(robots, list) or not all(isinstance(r, str) and NAME_RE.fullmatch(r) for r in robots):
            raise CertError(f"{path}: clients.{name}: robots must be a list of robot names")
        elsewhere = entry.get("elsewhere", "")
        if elsewhere not in ("", "viewer"):
            raise CertError(f'{path}: clients.{name}: elsewhere must be "viewer" or absent')
        out.append(
            Client(
                name,
                entry["role"],
                str(entry.get("serial", "")),
                str(entry.get("not_after", "")),
                cn,
                tuple(robots),
                elsewhere,
            )
        )
    return out


def read_revoked(folder: Path) -> list[Revoked]:
    """Every revoked certificate; a folder from before revoked.toml has none."""
    path = folder / "revoked.toml"
    if not path.exists():
        return []
    out = []
    for i, entry in enumerate(_read_table(path).get("revoked", [])):
        if not isinstance(entry, dict) or not entry.get("serial") or not entry.get("cn"):
            raise CertError(f"{path}: revoked[{i}]: needs serial and cn")
        out.append(
            Revoked(
                str(entry.get("name", "")), str(entry["serial"]), str(entry["cn"]), str(entry.get("revoked_at", ""))
            )
        )
    return out


def valid_clients(folder: Path) -> list[Client]:
    """Every issued certificate whose serial (and identity) is not revoked."""
    revoked = read_revoked(folder)
    serials, cns = {r.serial for r in revoked}, {r.cn for r in revoked}
    return [c for c in read_roles(folder) if c.serial not in serials and c.identity not in cns]


def valid_identities(folder: Path, robot: str | None = None) -> dict[str, str]:
    """identity (CN) → role of every valid certificate; with `robot`, a person's role on that
    robot (per-robot roles: --robots), and only those who have one there."""
    if robot is None:
        return {c.identity: c.role for c in valid_clients(folder)}
    out = {}
    for c in valid_clients(folder):
        role = c.role_on(robot)
        if role is not None:
            out[c.identity] = role
    return out


def _q(text: str) -> str:
    """A TOML basic string (json's escaping is TOML's for these characters)."""
    return json.dumps(text)


def _write_roles(folder: Path, clients) -> None:
    lines = [
        "# exoctl remote operation: who may do what. Written by `exoctl certs`; a client whose entry",
        "# is gone (or whose serial is in revoked.toml) is refused from the daemon's next start or SIGHUP.",
        "",
    ]
    for c in sorted(clients, key=lambda c: c.name):
        lines += [
            f"[clients.{_q(c.name)}]",
            f"role = {_q(c.role)}",
            f"serial = {_q(c.serial)}",
            f"cn = {_q(c.identity)}",
            f"not_after = {_q(c.not_after)}",
            *([f"robots = [{', '.join(_q(r) for r in c.robots)}]"] if c.robots else []),
            *([f"elsewhere = {_q(c.elsewhere)}"] if c.elsewhere else []),
            "",
        ]
    _replace_text(folder / "roles.toml", "\n".join(lines))


def _write_revoked(folder: Path, revoked: list[Revoked]) -> None:
    lines = [
        "# exoctl remote operation: certificates that are never valid again, by serial. Written by",
        "# `exoctl certs revoke`; the daemon reads it at start and on SIGHUP. Never remove an entry.",
        "",
    ]
    for r in revoked:
        lines += [
            "[[revoked]]",
            f"name = {_q(r.name)}",
            f"serial = {_q(r.serial)}",
            f"cn = {_q(r.cn)}",
            f"revoked_at = {_q(r.revoked_at)}",
            "",
        ]
    _replace_text(folder / "revoked.toml", "\n".join(lines))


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
