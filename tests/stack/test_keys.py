"""`omnizen keys init`: a CA and identities a TLS peer accepts, private keys kept private."""

from __future__ import annotations

import datetime as dt
import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from cryptography.x509.verification import PolicyBuilder, Store

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import init_keys


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_each_identity_verifies_against_the_ca_as_a_server_and_a_client(tmp_path: Path) -> None:
    store = init_keys(tmp_path / "keys", hosts=("robot.local", "10.0.0.2"), days=30)
    ca = load(store.ca_certificate)
    for name, cn in (("robot", "omnizen-robot"), ("operator", "omnizen-operator")):
        ident = store.identity(name)
        cert = load(ident.certificate)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn == ident.common_name
        now = dt.datetime.now(dt.UTC)
        policy = PolicyBuilder().store(Store([ca])).time(now)
        # as a server reached at each of its names, and as a client presenting it (mTLS)
        for host in ("localhost", "robot.local"):
            policy.build_server_verifier(x509.DNSName(host)).verify(cert, [])
        policy.build_server_verifier(x509.IPAddress(ipaddress.ip_address("127.0.0.1"))).verify(cert, [])
        policy.build_client_verifier().verify(cert, [])
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert dt.timedelta(days=29) < cert.not_valid_after_utc - now <= dt.timedelta(days=30)
        assert stat.S_IMODE(ident.private_key.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "keys" / "ca.key").stat().st_mode) == 0o600


def test_a_certificate_from_another_ca_is_not_accepted(tmp_path: Path) -> None:
    ours = init_keys(tmp_path / "ours")
    theirs = init_keys(tmp_path / "theirs")
    policy = PolicyBuilder().store(Store([load(ours.ca_certificate)])).time(dt.datetime.now(dt.UTC))
    with pytest.raises(x509.verification.VerificationError):
        policy.build_client_verifier().verify(load(theirs.identity("operator").certificate), [])


def test_keys_are_never_overwritten_by_accident(tmp_path: Path) -> None:
    init_keys(tmp_path)
    before = (tmp_path / "robot.key").read_bytes()
    with pytest.raises(ConfigError, match="--force"):
        init_keys(tmp_path)
    assert (tmp_path / "robot.key").read_bytes() == before
    init_keys(tmp_path, force=True)
    assert (tmp_path / "robot.key").read_bytes() != before
    with pytest.raises(ConfigError, match="missing"):
        init_keys(tmp_path / "x").identity("nobody")
    with pytest.raises(ConfigError, match="days"):
        init_keys(tmp_path / "y", days=0)
