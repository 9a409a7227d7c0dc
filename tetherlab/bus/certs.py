"""Certificates for a secured bus (`tetherlab certs DIR`): one certificate authority and a
certificate per role, each role's common name its name, so that Zenoh's mutual TLS admits
only the run's roles and its access control tells them apart (docs/bus.md, security).

Pure file making: no Zenoh here. Keys are ECDSA P-256; every certificate is valid for the
hosts given (127.0.0.1 and localhost by default), since Zenoh checks the name it dialled
against the listener's certificate. The CA's key is kept out of the directory the roles
read (by default beside it, DIR.ca.key): whoever holds it can make any role's certificate,
and a run refuses a certs_dir that holds one (bus/session.py).
"""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_NAME = "ca"
VALID_DAYS = 365


class CertsError(ValueError):
    """Certificates that cannot be made as asked, naming the file."""


def default_ca_key(out: Path) -> Path:
    """Where the CA's key goes unless told: beside the roles' directory, not in it."""
    out = out.resolve()
    return out.parent / f"{out.name}.{CA_NAME}.key"


def _key():
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    path.chmod(0o600)


def _san(hosts: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def make_certs(
    out: Path,
    roles: list[str],
    hosts: list[str] | None = None,
    days: int = VALID_DAYS,
    ca_key: Path | None = None,
) -> list[Path]:
    """A CA (`ca.pem` in `out`, its key at `ca_key`, by default `default_ca_key(out)`, never
    in `out`; made if absent, reused if both are there) and `<role>.pem` / `<role>.key` per
    role in `out`, signed by it. Returns the files written."""
    hosts = hosts or ["127.0.0.1", "localhost"]
    ca_pem, ca_keyf = out / f"{CA_NAME}.pem", Path(ca_key or default_ca_key(out))
    if ca_keyf.resolve().is_relative_to(out.resolve()):
        raise CertsError(
            f"CA key {ca_keyf} is inside {out}, the directory the roles read: keep it out "
            "of there (whoever reads it could make any role's certificate)"
        )
    if (out / f"{CA_NAME}.key").exists():
        raise CertsError(
            f"{out / 'ca.key'}: the CA's key is in the directory the roles read; move it "
            f"out (to {ca_keyf}, where it is looked for), then run this again"
        )
    if ca_pem.exists() != ca_keyf.exists():
        have, missing = (ca_pem, ca_keyf) if ca_pem.exists() else (ca_keyf, ca_pem)
        raise CertsError(
            f"{have} is there but not {missing}: a CA is reused only with both its "
            "certificate and its key (give the key's place with --ca-key)"
        )
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    written = []
    if ca_pem.exists():
        ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_keyf.read_bytes(), None)
        if ca_key.public_key().public_numbers() != ca_cert.public_key().public_numbers():
            raise CertsError(f"{ca_keyf} is not the key of {ca_pem}'s CA")
    else:
        ca_key = _key()
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "tetherlab bus CA")])
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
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
        ca_keyf.parent.mkdir(parents=True, exist_ok=True)
        _write_key(ca_keyf, ca_key)
        ca_pem.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
        written += [ca_pem, ca_keyf]
    for role in roles:
        key = _key()
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(_san(hosts), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                # every peer both listens and dials: server and client in one
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        _write_key(out / f"{role}.key", key)
        (out / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written += [out / f"{role}.pem", out / f"{role}.key"]
    return written
