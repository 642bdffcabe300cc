"""The site's public-key infrastructure: one CA, one certificate per process, a roster of who holds which role.

Layout of a PKI directory (``dps pki init DIR``, ``dps pki issue NAME --role ROLE --dir DIR``)::

    DIR/ca.crt          the site CA's certificate (public: every machine gets a copy)
    DIR/ca.key          the CA's private key (0600; stays on the machine that issues certificates)
    DIR/<name>.crt      a process's certificate, common name = <name> (= its agent id on the bus)
    DIR/<name>.key      its private key (0600; copied only to the machine that runs <name>)
    DIR/roster.yaml     name -> roles of every certificate issued (the router builds its access control from it)

Keys are ECDSA P-256, signatures SHA-256; every leaf certificate may act as TLS client and server, so a router
can use one too. Zenoh (rustls) verifies the chain against ``ca.crt`` in both directions (mutual TLS) and
matches the access-control subjects of the router by the certificate's common name.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

import yaml
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.bus import check_name

CA_CERT = "ca.crt"
CA_KEY = "ca.key"
ROSTER = "roster.yaml"
#: hosts every router certificate names unless told otherwise (the two-machine example adds its address)
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")


class PkiError(Exception):
    """A PKI operation that cannot be done; the message says why in words."""


@dataclass(frozen=True)
class Issued:
    """Where an issued certificate and its key were written."""

    name: str
    roles: tuple[str, ...]
    cert: Path
    key: Path


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def write_private(path: Path, data: bytes) -> None:
    """Write a secret file readable by its owner only (0600 from the first byte: no window where it is not)."""
    path = Path(path)
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # in case a umask or filesystem widened it


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    os.chmod(path, 0o644)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def init(directory: str | Path, org: str = "DPS site", days: int = 3650, force: bool = False) -> Path:
    """Create a site CA in ``directory`` (created 0700 if missing); returns the CA certificate's path.

    Refuses to overwrite an existing CA unless ``force`` (every certificate it issued would stop working).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    if (d / CA_KEY).exists() and not force:
        raise PkiError(f"{d / CA_KEY} exists: this directory already has a CA (force to replace it and every "
                       "certificate it issued)")
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, org),
                         x509.NameAttribute(NameOID.COMMON_NAME, f"{org} CA")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject).issuer_name(subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                     crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    write_private(d / CA_KEY, _key_pem(key))
    _write_public(d / CA_CERT, _cert_pem(cert))
    _save_roster(d, {})
    return d / CA_CERT


def _load_ca(d: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
    except FileNotFoundError as e:
        raise PkiError(f"{e.filename}: no CA here (run 'dps pki init {d}' first)") from None
    return cert, key


def issue(directory: str | Path, name: str, roles: list[str] | tuple[str, ...], hosts: list[str] | tuple[str, ...] = (),
          days: int = 825, known_roles: set[str] | None = None) -> Issued:
    """Issue a certificate with common name ``name`` for ``roles``, signed by the CA in ``directory``.

    ``hosts``: DNS names or IP addresses the holder is reached at when it listens (a router's address in the
    ``tls/<host>:<port>`` endpoints the others connect to; a router gets ``localhost`` and ``127.0.0.1`` too).
    The roles are written in the certificate (organizational unit, for a reader) and in the roster (what the
    router enforces). Re-issuing a name replaces its certificate, key and roles.
    """
    d = Path(directory)
    check_name(name, "certificate name")
    if name == "ca":
        raise PkiError("'ca' is the CA's own file name: pick another certificate name")
    roles = tuple(dict.fromkeys(roles))
    if not roles:
        raise PkiError("a certificate needs at least one role")
    if known_roles is not None:
        unknown = [r for r in roles if r not in known_roles]
        if unknown:
            raise PkiError(f"unknown role(s) {unknown}: pick from {sorted(known_roles)}")
    ca_cert, ca_key = _load_ca(d)
    hosts = list(dict.fromkeys([*hosts, *(DEFAULT_ROUTER_HOSTS if "router" in roles else ())]))
    san: list[x509.GeneralName] = []
    for h in hosts:
        try:
            san.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            san.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    org = ca_cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)
    subject = x509.Name([
        x509.NameAttribute(NameOID.ORGANIZATION_NAME, str(org[0].value) if org else "DPS site"),
        *[x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, r) for r in roles],
        x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = _now()
    b = (
        x509.CertificateBuilder()
        .subject_name(subject).issuer_name(ca_cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=True, key_cert_sign=False,
                                     crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                       critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
    )
    if san:
        b = b.add_extension(x509.SubjectAlternativeName(san), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    out = Issued(name, roles, d / f"{name}.crt", d / f"{name}.key")
    write_private(out.key, _key_pem(key))
    _write_public(out.cert, _cert_pem(cert))
    roster = load_roster(d / ROSTER) if (d / ROSTER).exists() else {}
    roster[name] = list(roles)
    _save_roster(d, roster)
    return out


def _save_roster(d: Path, roster: dict[str, list[str]]) -> None:
    text = ("# Written by 'dps pki issue': certificate common name -> roles. The router's access control is built\n"
            "# from it (common/acl.py); removing a name here and restarting the router revokes its rights.\n")
    _write_public(d / ROSTER, (text + yaml.safe_dump({"principals": dict(sorted(roster.items()))},
                                                     sort_keys=False)).encode())


def load_roster(path: str | Path) -> dict[str, list[str]]:
    """``{name: [roles]}`` from a roster file (written by :func:`issue`)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
    except OSError as e:
        raise PkiError(f"{p}: cannot read the roster ({e.strerror})") from None
    principals = data.get("principals") or {}
    if not isinstance(principals, dict):
        raise PkiError(f"{p}: 'principals' must map names to lists of roles")
    out: dict[str, list[str]] = {}
    for name, roles in principals.items():
        roles = [roles] if isinstance(roles, str) else roles
        if not isinstance(roles, list) or not all(isinstance(r, str) for r in roles):
            raise PkiError(f"{p}: roles of '{name}' must be a list of names")
        out[check_name(str(name), "certificate name")] = roles
    return out


def common_name(cert_path: str | Path) -> str:
    """The subject common name of a PEM certificate (what the router's access control matches)."""
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not attrs:
        raise PkiError(f"{cert_path}: the certificate has no common name")
    return str(attrs[0].value)


def name_mismatch(cert_path: str | Path, agent_id: str) -> str | None:
    """Why a process named ``agent_id`` must not start with this certificate (the router grants rights by the
    certificate's common name, so a different name would have none of its own), or None when they agree or the
    file cannot be read (opening the session reports missing files)."""
    try:
        cn = common_name(cert_path)
    except (OSError, ValueError):
        return None
    if cn == agent_id:
        return None
    return (f"bus.tls.cert: the certificate '{cert_path}' names '{cn}', not this process's agent_id '{agent_id}' "
            f"(the router grants rights by that name: issue one with dps pki issue {agent_id} --role ROLE)")


def client_bus(directory: str | Path, name: str, endpoint: str, timeout_s: float = 10.0) -> dict:
    """The ``bus`` config section of process ``name`` joining the router at ``endpoint`` (``tls/host:port``) with
    its certificate from the PKI in ``directory`` (what a launcher such as ``dps demo`` writes per process)."""
    d = Path(directory).resolve()
    return {"mode": "client", "connect": [endpoint], "multicast_scouting": False, "timeout_s": timeout_s,
            "tls": {"ca": str(d / CA_CERT), "cert": str(d / f"{name}.crt"), "key": str(d / f"{name}.key")}}
