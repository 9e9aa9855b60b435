"""A certificate authority and TLS certificates for a lab setup of the stack (`armctl certs`).

Pure certificate making with `cryptography`: no argparse, no printing. Zenoh's TLS (rustls and
webpki) accepts what is made here: X.509 v3, a self-signed CA with basicConstraints CA:TRUE and
pathlen 0, leaves signed by it with subjectAltName (DNS names and IP addresses), extendedKeyUsage
serverAuth and/or clientAuth, and unencrypted PKCS#8 PEM keys (Zenoh cannot read encrypted ones).

    ca = make_ca()                                   # (key, cert)
    leaf = issue(ca, "router", hosts=["127.0.0.1", "robot.local"], server=True)
    write_ca(out_dir, ca); write_leaf(out_dir, "router", leaf)

A lab CA lives 5 years; a leaf never outlives its CA (its validity is cut to the CA's end).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

PrivateKey = ec.EllipticCurvePrivateKey | rsa.RSAPrivateKey

KEY_TYPES = ("ec", "rsa")  # ECDSA P-256 (the default) or RSA-3072
RSA_BITS = 3072
CA_DAYS = 5 * 365 + 1  # a lab CA: 5 years
LEAF_DAYS = 5 * 365 + 1  # cut to the CA's end in any case
#: Certificates start this long before "now", so a host whose clock is a little behind the one
#: that made them still accepts them.
BACKDATE = dt.timedelta(hours=1)
CA_CERT, CA_KEY = "ca.pem", "ca-key.pem"
CA_COMMON_NAME = "hybrid-arm lab CA"
ORGANIZATION = "hybrid-arm lab"
#: A certificate's NAME is the stem of its file names: letters, digits, '.', '_' and '-'.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,62}$")
RESERVED_NAMES = ("ca",)  # NAME.pem / NAME-key.pem would be the CA's files
_DNS_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


EKU_NAMES = {
    ExtendedKeyUsageOID.SERVER_AUTH: "serverAuth",
    ExtendedKeyUsageOID.CLIENT_AUTH: "clientAuth",
}


class CertError(ValueError):
    """A request that cannot be made (a bad name, a missing CA, a file in the way)."""


@dataclass(frozen=True)
class KeyAndCert:
    key: PrivateKey
    cert: x509.Certificate


@dataclass(frozen=True)
class Written:
    """The files one step wrote."""

    cert: Path
    key: Path


# -- checks of the inputs (argparse uses them as `type=`; they raise ValueError) -------------


def check_name(name: str) -> str:
    if not NAME_RE.match(name):
        raise ValueError(
            f"{name!r} is not a usable name: 1-63 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (it becomes NAME.pem and NAME-key.pem)"
        )
    if name.lower() in RESERVED_NAMES:
        raise ValueError(f"{name!r} is the CA's own file name (ca.pem); choose another name")
    return name


def parse_host(host: str) -> x509.GeneralName:
    """An IP address (v4 or v6, brackets allowed) or a DNS name, as a subjectAltName entry."""
    text = host.strip()
    try:
        return x509.IPAddress(ipaddress.ip_address(text.strip("[]")))
    except ValueError:
        pass
    name = text.rstrip(".")
    labels = name.split(".")
    if labels and labels[0] == "*":  # one leading wildcard label, as webpki allows
        labels = labels[1:]
    if (
        not name
        or len(name) > 253
        or not labels
        or not all(_DNS_LABEL.match(lbl) for lbl in labels)
    ):
        raise ValueError(f"{host!r} is neither an IP address nor a DNS name")
    return x509.DNSName(name.lower())


def check_host(host: str) -> str:
    parse_host(host)
    return host


def check_days(text: str) -> int:
    try:
        days = int(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a whole number of days") from None
    if not 1 <= days <= 100 * 365:
        raise ValueError(f"{text} days is out of range (1 to 36500)")
    return days


# -- making keys and certificates ------------------------------------------------------------


def new_key(key_type: str = "ec") -> PrivateKey:
    if key_type == "ec":
        return ec.generate_private_key(ec.SECP256R1())
    if key_type == "rsa":
        return rsa.generate_private_key(public_exponent=65537, key_size=RSA_BITS)
    raise CertError(f"unknown key type {key_type!r}; one of {', '.join(KEY_TYPES)}")


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(microsecond=0)


def _key_usage(key: PrivateKey, *, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True,
        # RSA key exchange (TLS 1.2 RSA suites) encrypts to the key; ECDSA keys only sign.
        key_encipherment=isinstance(key, rsa.RSAPrivateKey) and not ca,
        content_commitment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def make_ca(
    common_name: str | None = None,
    key_type: str = "ec",
    days: int = CA_DAYS,
    now: dt.datetime | None = None,
) -> KeyAndCert:
    """A self-signed CA: basicConstraints CA:TRUE pathlen 0 (it signs leaves only). Its common
    name is CA_COMMON_NAME and the start of its key's identifier unless given, so two labs' CAs
    never share a subject (a verifier then reports "unknown issuer", not a bad signature)."""
    key = new_key(key_type)
    start = (now or _now()) - BACKDATE
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    if not common_name:
        common_name = f"{CA_COMMON_NAME} {ski.digest[:4].hex()}"
    name = _subject(common_name)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + BACKDATE + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(key, ca=True), critical=True)
        .add_extension(ski, critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ski), critical=False
        )
        .sign(key, hashes.SHA256())
    )
    return KeyAndCert(key, cert)


def issue(
    ca: KeyAndCert,
    name: str,
    hosts: Iterable[str] = (),
    *,
    server: bool = True,
    client: bool = False,
    key_type: str = "ec",
    days: int = LEAF_DAYS,
    now: dt.datetime | None = None,
) -> KeyAndCert:
    """A leaf signed by `ca`: CN=name, SAN = hosts, EKU serverAuth (server) and/or clientAuth
    (client). A server certificate needs the names/addresses clients connect to in `hosts`."""
    check_name(name)
    if not (server or client):
        raise CertError("a certificate must be for a server, a client or both")
    sans = _leaf_sans(name, hosts, server)
    key = new_key(key_type)
    start = (now or _now()) - BACKDATE
    end = min(start + BACKDATE + dt.timedelta(days=days), ca.cert.not_valid_after_utc)
    if end <= start:
        raise CertError(f"the CA expired on {ca.cert.not_valid_after_utc:%Y-%m-%d}; make a new one")
    usages = ([ExtendedKeyUsageOID.SERVER_AUTH] if server else []) + (
        [ExtendedKeyUsageOID.CLIENT_AUTH] if client else []
    )
    ca_ski = ca.cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (
        x509.CertificateBuilder()
        .subject_name(_subject(name))
        .issuer_name(ca.cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(key, ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
    )
    if sans:
        # Critical only when the subject is empty (RFC 5280); ours has a CN.
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return KeyAndCert(key, builder.sign(ca.key, hashes.SHA256()))


def _subject(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _leaf_sans(name: str, hosts: Iterable[str], server: bool) -> list[x509.GeneralName]:
    """The subjectAltNames of a leaf: its hosts, once each (a client without hosts: its name)."""
    sans = [parse_host(h) for h in hosts]
    if server and not sans:
        raise CertError(
            "a server certificate needs at least one host: the DNS name or IP address "
            "clients connect to (e.g. 127.0.0.1 or the robot's hostname)"
        )
    if not sans:
        # A client certificate without hosts names itself: rustls does not need a SAN on a
        # client certificate, but stricter verifiers (cryptography's) reject one without.
        try:
            sans = [parse_host(name)]
        except ValueError:
            pass  # NAME has a '_': no SAN then
    return list(dict.fromkeys(sans))  # repeated --host: once


# -- PEM and files ---------------------------------------------------------------------------


def key_pem(key: PrivateKey) -> bytes:
    """Unencrypted PKCS#8 PEM: what Zenoh's TLS reads (it has no passphrase setting)."""
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def leaf_paths(out_dir: Path, name: str) -> Written:
    return Written(Path(out_dir) / f"{name}.pem", Path(out_dir) / f"{name}-key.pem")


def ca_paths(out_dir: Path) -> Written:
    return Written(Path(out_dir) / CA_CERT, Path(out_dir) / CA_KEY)


def _in_the_way(paths: Written, force: bool) -> None:
    if force:
        return
    there = [str(p) for p in (paths.cert, paths.key) if p.exists()]
    if there:
        raise FileExistsError(
            f"{' and '.join(there)} already exist{'s' * (len(there) == 1)}; --force overwrites"
        )


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write `data` to `path` with permissions `mode` from the first byte on (no window in which
    a key is world-readable); an existing file is replaced and gets `mode` too."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)  # umask narrowed it at most; set it exactly
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


KEY_MODE, CERT_MODE = 0o600, 0o644


def _write_pair(paths: Written, kc: KeyAndCert, force: bool) -> Written:
    _in_the_way(paths, force)
    paths.cert.parent.mkdir(parents=True, exist_ok=True)
    _write(paths.key, key_pem(kc.key), KEY_MODE)
    _write(paths.cert, cert_pem(kc.cert), CERT_MODE)
    return paths


def write_ca(out_dir: Path, ca: KeyAndCert, force: bool = False) -> Written:
    return _write_pair(ca_paths(out_dir), ca, force)


def write_leaf(out_dir: Path, name: str, leaf: KeyAndCert, force: bool = False) -> Written:
    return _write_pair(leaf_paths(out_dir, name), leaf, force)


def check_free(paths: Written, force: bool) -> None:
    """Raise FileExistsError before any key is made when a file is in the way."""
    _in_the_way(paths, force)


def load_ca(out_dir: Path) -> KeyAndCert:
    """The CA that `write_ca` wrote into `out_dir`; CertError when it is missing or unusable."""
    paths = ca_paths(out_dir)
    missing = [p.name for p in (paths.cert, paths.key) if not p.is_file()]
    if missing:
        raise CertError(
            f"no CA in {out_dir} ({' and '.join(missing)} missing); "
            f"make one with `armctl certs init --out {out_dir}`"
        )
    try:
        cert = x509.load_pem_x509_certificate(paths.cert.read_bytes())
        key = serialization.load_pem_private_key(paths.key.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise CertError(f"cannot read the CA in {out_dir}: {exc}") from exc
    if not isinstance(key, (ec.EllipticCurvePrivateKey, rsa.RSAPrivateKey)):
        raise CertError(f"{paths.key}: not an EC or RSA key")
    spki = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    if key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise CertError(f"{paths.key} is not the key of {paths.cert}")
    try:
        bc = cert.extensions.get_extension_for_class(x509.BasicConstraints).value
    except x509.ExtensionNotFound:
        bc = None
    if bc is None or not bc.ca:
        raise CertError(f"{paths.cert} is not a CA certificate (no basicConstraints CA:TRUE)")
    return KeyAndCert(key, cert)


def describe(cert: x509.Certificate) -> str:
    """One line: subject CN, SAN, EKU, validity."""
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    parts = [f"CN={cn[0].value}" if cn else str(cert.subject)]
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        parts.append(
            "SAN "
            + ", ".join(
                [f"DNS:{n}" for n in san.get_values_for_type(x509.DNSName)]
                + [f"IP:{n}" for n in san.get_values_for_type(x509.IPAddress)]
            )
        )
    except x509.ExtensionNotFound:
        pass
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        parts.append("EKU " + ", ".join(EKU_NAMES.get(o, o.dotted_string) for o in eku))
    except x509.ExtensionNotFound:
        pass
    parts.append(
        f"valid {cert.not_valid_before_utc:%Y-%m-%d} to {cert.not_valid_after_utc:%Y-%m-%d}"
    )
    return "; ".join(parts)
