"""HTTPS for the monitor: the site's certificate (``tls: {cert, key}``) or a self-signed one made on demand
(``tls: self_signed``) with the ``cryptography`` package.

The self-signed certificate (EC P-256, 825 days, serverAuth) names every address the page is reached by (the
loopback names, the bind address, ``allowed_hosts``) as subject alternative names; it is written to
``<work_dir>/monitor_tls/{cert,key}.pem`` (key mode 0600) and reused while it is valid and names them all.
A browser warns about it once (it is signed by nobody it knows); give the site's CA-signed certificate with
``tls: {cert, key}`` to avoid that.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field


class TlsFiles(BaseModel):
    """A certificate (PEM, with its chain) and its private key (PEM)."""

    model_config = ConfigDict(extra="forbid")

    cert: str = Field(..., description="certificate file (PEM); relative to the config's directory")
    key: str = Field(..., description="private key file (PEM); relative to the config's directory")


def _san(names: list[str]) -> list:
    from cryptography import x509

    out, seen = [], set()
    for n in names:
        n = n.strip("[]").lower()
        if not n or n in seen or n in ("0.0.0.0", "::"):
            continue
        seen.add(n)
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def _covers(cert_path: Path, names: list[str], now: dt.datetime) -> bool:
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        have = set(cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value)
    except (OSError, ValueError, x509.ExtensionNotFound):
        return False
    left = cert.not_valid_after_utc - now
    return left > dt.timedelta(days=7) and all(s in have for s in _san(names))


def self_signed(directory: str | Path, names: list[str], days: int = 825) -> tuple[Path, Path]:
    """(cert, key) paths of a self-signed server certificate for ``names``, made if missing or stale."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    cert_path, key_path = d / "cert.pem", d / "key.pem"
    now = dt.datetime.now(dt.timezone.utc)
    if key_path.exists() and _covers(cert_path, names, now):
        return cert_path, key_path
    d.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "DPS monitor (self-signed)")])
    cert = (
        x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(_san(names)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, content_commitment=False,
                                     data_encipherment=False, key_agreement=True, key_cert_sign=False,
                                     crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                   serialization.NoEncryption()))
    os.chmod(key_path, 0o600)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def cert_files(tls: str | TlsFiles | None, work_dir: str | Path, names: list[str]) -> tuple[str, str] | None:
    """(certfile, keyfile) for uvicorn, or None for plain HTTP."""
    if tls is None:
        return None
    if tls == "self_signed":
        c, k = self_signed(Path(work_dir) / "monitor_tls", names)
        return str(c), str(k)
    assert isinstance(tls, TlsFiles)
    for what, p in (("cert", tls.cert), ("key", tls.key)):
        if not Path(p).is_file():
            raise FileNotFoundError(f"tls.{what}: no file {p}")
    return tls.cert, tls.key
