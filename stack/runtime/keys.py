"""`omnizen keys init DIR`: a small certificate authority and the identities of a robot's network.

Zenoh's mutual TLS authenticates each side of a link by a certificate its peer can check
against a CA it trusts, and its access control names a session by the certificate's common
name (`cert_common_names` in a subject). This module makes those files, with the
`cryptography` library (no home-made crypto):

- `ca.pem` / `ca.key`: the CA. Keep the key off the robot once the certificates exist.
- `robot.pem` / `robot.key`: the robot's identity, CN `omnizen-robot`: the router and every
  node of the group (only it may put `{ns}/cmd/**`).
- `operator.pem` / `operator.key`: an operator's identity, CN `omnizen-operator` (goals,
  twists, reading everything).

Keys are EC P-256. Each certificate is for both TLS roles (server and client auth: a node
listens and connects) and names the hosts it may be reached as (`localhost`, `127.0.0.1` and
any `hosts` given). Private keys are written 0600. An existing file is never overwritten
unless `force`.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from omnizen.stack.runtime.errors import ConfigError

ROBOT = "robot"
OPERATOR = "operator"
COMMON_NAMES = {ROBOT: "omnizen-robot", OPERATOR: "omnizen-operator"}
DEFAULT_HOSTS = ("localhost", "127.0.0.1")


@dataclass(frozen=True)
class Identity:
    """One identity's files in a keys folder."""

    name: str
    certificate: Path
    private_key: Path

    @property
    def common_name(self) -> str:
        return COMMON_NAMES.get(self.name, f"omnizen-{self.name}")


@dataclass(frozen=True)
class KeyStore:
    """A keys folder made by `init_keys`."""

    folder: Path

    @property
    def ca_certificate(self) -> Path:
        return self.folder / "ca.pem"

    def identity(self, name: str) -> Identity:
        ident = Identity(name, self.folder / f"{name}.pem", self.folder / f"{name}.key")
        missing = [str(p) for p in (self.ca_certificate, ident.certificate, ident.private_key) if not p.is_file()]
        if missing:
            raise ConfigError(f"keys folder {self.folder}: missing {', '.join(missing)} (run `omnizen keys init`)")
        return ident


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "omnizen"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _san(hosts: tuple[str, ...]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _issue(folder: Path, name: str, ca: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey,
           hosts: tuple[str, ...], not_after: dt.datetime) -> None:
    """Write `name`.pem / `name`.key: a new key and its certificate, signed by the CA."""
    now = dt.datetime.now(dt.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    cn = COMMON_NAMES.get(name, f"omnizen-{name}")
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False, key_cert_sign=False,
                                         crl_sign=False, content_commitment=False, data_encipherment=False,
                                         key_agreement=True, encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(_san((*DEFAULT_HOSTS, *hosts)), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    (folder / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(folder / f"{name}.key", key)


def _refuse_existing(files: list[Path], force: bool) -> None:
    existing = [str(f) for f in files if f.exists()]
    if existing and not force:
        raise ConfigError(f"keys: {', '.join(existing)} exist: pass --force to replace them")


def _check_name(name: str) -> None:
    if not name.replace("-", "").replace("_", "").isalnum() or name == "ca":
        raise ConfigError(f"keys: identity name {name!r}: use letters, digits, - and _ (not 'ca')")


def init_keys(folder: str | Path, hosts: tuple[str, ...] = (), days: int = 365,
              identities: tuple[str, ...] = (ROBOT, OPERATOR), force: bool = False) -> KeyStore:
    """Make the CA and one certificate per identity in `folder` (see the module docstring)."""
    if days < 1:
        raise ConfigError(f"keys: days must be >= 1, got {days}")
    for name in identities:
        _check_name(name)
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    _refuse_existing([out / "ca.pem", out / "ca.key", *(out / f"{n}.{ext}" for n in identities
                                                         for ext in ("pem", "key"))], force)
    now = dt.datetime.now(dt.UTC)
    not_after = now + dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("omnizen CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(not_after)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_key(out / "ca.key", ca_key)
    for name in identities:
        _issue(out, name, ca, ca_key, hosts, not_after)
    return KeyStore(out)


def add_identity(folder: str | Path, name: str, hosts: tuple[str, ...] = (), days: int = 365,
                 force: bool = False) -> Identity:
    """Sign one more identity (CN `omnizen-<name>`, or a known one's) with the folder's CA.

    An identity the access control does not name gets nothing: this is how a second operator
    machine, or a visitor to deny, gets a certificate."""
    if days < 1:
        raise ConfigError(f"keys: days must be >= 1, got {days}")
    _check_name(name)
    out = Path(folder)
    ca_pem, ca_key_path = out / "ca.pem", out / "ca.key"
    if not ca_pem.is_file() or not ca_key_path.is_file():
        raise ConfigError(f"keys folder {out}: no ca.pem and ca.key to sign with (run `omnizen keys init`)")
    _refuse_existing([out / f"{name}.pem", out / f"{name}.key"], force)
    ca = x509.load_pem_x509_certificate(ca_pem.read_bytes())
    ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise ConfigError(f"{ca_key_path}: not an EC private key")
    not_after = min(dt.datetime.now(dt.UTC) + dt.timedelta(days=days), ca.not_valid_after_utc)
    _issue(out, name, ca, ca_key, hosts, not_after)
    return KeyStore(out).identity(name)
