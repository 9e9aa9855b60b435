"""TLS and mutual TLS between Zenoh clients and `armctl router`.

The certificates come from `armctl certs`.

Real parts: the CA and certificates are made by `python -m armctl certs` in tmp_path, the routers
are `python -m armctl router --listen tls/127.0.0.1:PORT --config FILE` processes with the
shipped deploy/zenoh/router-tls.json5 (its /etc/hybrid-arm/certs paths pointed at tmp_path), and
the clients are zenoh sessions from deploy/zenoh/client-tls.json5 the same way. Loopback only;
session_config keeps multicast scouting off.

What a refused client sees (Zenoh 1.10, a client's default connect settings: one attempt, exit
on failure): zenoh.open raises zenoh.ZError "Unable to connect to any of [Single(tls/...)]" at
once; the TLS handshake failed (the router's rustls logs "invalid peer certificate" or "peer sent
no certificates" with RUST_LOG=warn where logging is initialised). OPEN_TIMEOUT_S bounds it.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
import stat
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from cryptography.x509.verification import PolicyBuilder, Store, VerificationError

from common.session import session_config
from hybrid_arm.tools import certs
from tests.conftest import REPO, Lines, free_port, stop_process, wait_alive

CERTS_CMD = [sys.executable, "-m", "armctl", "certs"]
ROUTER_TEMPLATE = REPO / "deploy" / "zenoh" / "router-tls.json5"
CLIENT_TEMPLATE = REPO / "deploy" / "zenoh" / "client-tls.json5"
TEMPLATE_DIR = "/etc/hybrid-arm/certs/"
ROUTER_START_S = 30.0
OPEN_TIMEOUT_S = 20.0  # zenoh.open must return or raise within this
MESSAGE_TIMEOUT_S = 10.0


def run_certs(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [*CERTS_CMD, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


# -- the lab's certificates, made with the real command ---------------------------------------


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """lab/: our CA, the router's certificate (127.0.0.1, localhost), clients alice and bob, a
    server certificate for another host; other/: another CA with its own client and router."""
    root = tmp_path_factory.mktemp("pki")
    lab, other = root / "lab", root / "other"
    run_certs("init", "--out", lab)
    run_certs("issue", "router", "--out", lab, "--host", "127.0.0.1", "--host", "localhost")
    run_certs("issue", "alice", "--out", lab, "--client")
    run_certs("issue", "bob", "--out", lab, "--client", "--key-type", "rsa")
    run_certs(
        "issue", "elsewhere", "--out", lab, "--host", "robot.invalid", "--host", "10.11.12.13"
    )
    run_certs("init", "--out", other)
    run_certs("issue", "mallory", "--out", other, "--client")
    # An expired client certificate from our CA (the command makes none: the library does).
    ca = certs.load_ca(lab)
    old = certs.issue(
        ca,
        "expired",
        server=False,
        client=True,
        days=1,
        now=dt.datetime.now(dt.UTC) - dt.timedelta(days=10),
    )
    certs.write_leaf(lab, "expired", old)
    return {"lab": lab, "other": other}


def router_config(tmp: Path, cert_dir: Path, cert: str = "router", mtls: bool = True) -> Path:
    """deploy/zenoh/router-tls.json5 with its paths pointed at cert_dir."""
    text = ROUTER_TEMPLATE.read_text().replace(TEMPLATE_DIR, f"{cert_dir}/")
    text = text.replace("/router.pem", f"/{cert}.pem").replace(
        "/router-key.pem", f"/{cert}-key.pem"
    )
    if not mtls:
        text, n = re.subn(r"enable_mtls: true", "enable_mtls: false", text)
        assert n == 1
    path = tmp / f"router-{cert}-{'mtls' if mtls else 'tls'}.json5"
    path.write_text(text)
    return path


def client_config(
    ca_dir: Path,
    cert_dir: Path | None = None,
    name: str | None = None,
    mtls: bool = True,
    verify_name: bool = True,
) -> zenoh.Config:
    """deploy/zenoh/client-tls.json5 with ca_dir's ca.pem and (mTLS) cert_dir's NAME.pem/-key.pem;
    name None: the template without its certificate lines (server-only TLS)."""
    text = CLIENT_TEMPLATE.read_text().replace(f"{TEMPLATE_DIR}ca.pem", f"{ca_dir}/ca.pem")
    if name is None:
        text = "\n".join(
            line
            for line in text.splitlines()
            if not re.match(r"\s*(connect_certificate|connect_private_key|enable_mtls):", line)
        )
    else:
        text = text.replace(f"{TEMPLATE_DIR}client.pem", f"{cert_dir}/{name}.pem")
        text = text.replace(f"{TEMPLATE_DIR}client-key.pem", f"{cert_dir}/{name}-key.pem")
        if not mtls:
            text = text.replace("enable_mtls: true", "enable_mtls: false")
    if not verify_name:
        text = text.replace("verify_name_on_connect: true", "verify_name_on_connect: false")
    assert TEMPLATE_DIR not in text
    return zenoh.Config.from_json5(text)


def with_session_defaults(conf: zenoh.Config, connect: str) -> zenoh.Config:
    """What session_config does to a --config file: endpoints, mode, scouting off."""
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class Router:
    def __init__(self, proc: subprocess.Popen, endpoint: str, lines: Lines):
        self.proc, self.endpoint, self.lines = proc, endpoint, lines


def start_router(config: Path) -> Router:
    ep = f"tls/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "armctl", "router", "--listen", ep, "--config", str(config)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    lines = Lines(proc)
    try:
        lines.wait_for(f"router on {ep}", ROUTER_START_S)  # printed once its listener is open
    except BaseException as exc:
        stop_process(proc)
        raise AssertionError(f"the router did not start: {''.join(lines.all)}") from exc
    return Router(proc, ep, lines)


def stop_router(router: Router) -> None:
    code = stop_process(router.proc)
    assert code == 0, f"the router exited with {code}: {''.join(router.lines.all)}"


@pytest.fixture(scope="module")
def mtls_router(pki, tmp_path_factory):
    router = start_router(router_config(tmp_path_factory.mktemp("cfg"), pki["lab"], mtls=True))
    yield router
    stop_router(router)  # refused handshakes did not hurt it: it stops cleanly


@pytest.fixture(scope="module")
def tls_router(pki, tmp_path_factory):
    router = start_router(router_config(tmp_path_factory.mktemp("cfg"), pki["lab"], mtls=False))
    yield router
    stop_router(router)


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """zenoh.open(conf); zenoh.ZError when refused; AssertionError when it does neither within
    OPEN_TIMEOUT_S."""
    out: dict = {}

    def run():
        try:
            out["session"] = zenoh.open(conf)
        except BaseException as exc:  # handed to the test's thread
            out["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(OPEN_TIMEOUT_S)
    if t.is_alive():
        raise AssertionError(f"zenoh.open neither connected nor failed within {OPEN_TIMEOUT_S} s")
    if "error" in out:
        raise out["error"]
    return out["session"]


def assert_refused(conf: zenoh.Config, endpoint: str) -> None:
    with pytest.raises(zenoh.ZError) as err:
        session = open_session(conf)
        session.close()  # (not reached when refused)
    assert f"Unable to connect to any of [Single({endpoint}" in str(err.value), str(err.value)


def round_trip(a: zenoh.Session, b: zenoh.Session) -> bytes:
    """b subscribes, a puts once b's subscription has reached the router; what b received."""
    key = f"tls_test/{uuid.uuid4().hex}"
    got: list[bytes] = []
    arrived = threading.Event()

    def on_sample(sample):
        got.append(sample.payload.to_bytes())
        arrived.set()

    sub = b.declare_subscriber(f"{key}/data", on_sample)
    # The token follows the subscriber on b's link to the router: seeing it through the router
    # means the router knows the subscriber.
    token = b.liveliness().declare_token(f"{key}/ready")
    try:
        wait_alive(a, f"{key}/ready", timeout_s=MESSAGE_TIMEOUT_S)
        a.put(f"{key}/data", b"over tls")
        assert arrived.wait(MESSAGE_TIMEOUT_S), (
            f"no sample on {key}/data within {MESSAGE_TIMEOUT_S} s"
        )
    finally:
        token.undeclare()
        sub.undeclare()
    return got[0]


# -- mutual TLS --------------------------------------------------------------------------------


def test_mtls_clients_of_our_ca_talk_through_the_router(pki, mtls_router):
    lab = pki["lab"]
    alice = open_session(
        with_session_defaults(client_config(lab, lab, "alice"), mtls_router.endpoint)
    )
    try:
        # bob's key is RSA
        bob = open_session(
            with_session_defaults(client_config(lab, lab, "bob"), mtls_router.endpoint)
        )
        try:
            routers = list(alice.info.routers_zid())
            assert len(routers) == 1 and list(bob.info.routers_zid()) == routers
            assert round_trip(alice, bob) == b"over tls"
            assert round_trip(bob, alice) == b"over tls"
        finally:
            bob.close()
    finally:
        alice.close()


def test_mtls_client_with_a_certificate_from_another_ca_is_refused(pki, mtls_router):
    """mallory trusts our CA (so it accepts the router) but its own certificate is from another
    CA: the router refuses it in the handshake. The same config with alice's files connects."""
    conf = client_config(pki["lab"], pki["other"], "mallory")
    assert_refused(with_session_defaults(conf, mtls_router.endpoint), mtls_router.endpoint)
    control = open_session(
        with_session_defaults(client_config(pki["lab"], pki["lab"], "alice"), mtls_router.endpoint)
    )
    control.close()


@pytest.mark.parametrize("case", ["no certificate", "certificate but enable_mtls false"])
def test_mtls_client_without_a_certificate_is_refused(pki, mtls_router, case):
    """Also: a client that has the files but not enable_mtls: true does not present them."""
    lab = pki["lab"]
    conf = (
        client_config(lab)
        if case == "no certificate"
        else client_config(lab, lab, "alice", mtls=False)
    )
    assert_refused(with_session_defaults(conf, mtls_router.endpoint), mtls_router.endpoint)


def test_mtls_server_certificate_is_no_client_certificate(pki, mtls_router):
    """The router's certificate (extendedKeyUsage serverAuth only) is not accepted from a client."""
    conf = client_config(pki["lab"], pki["lab"], "router")
    assert_refused(with_session_defaults(conf, mtls_router.endpoint), mtls_router.endpoint)


def test_mtls_expired_client_certificate_is_refused(pki, mtls_router):
    conf = client_config(pki["lab"], pki["lab"], "expired")
    assert_refused(with_session_defaults(conf, mtls_router.endpoint), mtls_router.endpoint)


def test_plain_tcp_client_cannot_talk_to_a_tls_endpoint(mtls_router, tls_router):
    for router in (mtls_router, tls_router):
        tcp = "tcp/" + router.endpoint.removeprefix("tls/")
        assert_refused(session_config(connect=[tcp]), tcp)


# -- server-only TLS (enable_mtls false) -------------------------------------------------------


def test_tls_client_with_our_ca_connects_without_a_certificate(pki, tls_router):
    a = open_session(with_session_defaults(client_config(pki["lab"]), tls_router.endpoint))
    try:
        b = open_session(
            session_config(
                connect=[tls_router.endpoint],
                config_file=str(_write_client_file(pki["lab"], tls_router)),
            )
        )
        try:
            assert round_trip(a, b) == b"over tls"
        finally:
            b.close()
    finally:
        a.close()


def _write_client_file(lab: Path, router: Router) -> Path:
    """The client template as a file, as `armctl ... --config FILE` gets it (server-only TLS)."""
    text = CLIENT_TEMPLATE.read_text().replace(f"{TEMPLATE_DIR}ca.pem", f"{lab}/ca.pem")
    text = "\n".join(
        line
        for line in text.splitlines()
        if not re.match(r"\s*(connect_certificate|connect_private_key|enable_mtls):", line)
    )
    path = lab.parent / f"client-{router.endpoint.rsplit(':', 1)[1]}.json5"
    path.write_text(text)
    return path


def test_tls_client_trusting_another_ca_refuses_the_router(pki, tls_router):
    """The client verifies the router: a router it has no CA for (an impostor) is refused."""
    conf = client_config(pki["other"])
    assert_refused(with_session_defaults(conf, tls_router.endpoint), tls_router.endpoint)


def test_tls_router_certificate_must_name_the_connected_address(pki, tmp_path):
    """A router certificate for robot.invalid / 10.11.12.13, reached at 127.0.0.1: refused with
    verify_name_on_connect (the default); accepted without (chain checks only)."""
    router = start_router(router_config(tmp_path, pki["lab"], cert="elsewhere", mtls=False))
    try:
        assert_refused(
            with_session_defaults(client_config(pki["lab"]), router.endpoint), router.endpoint
        )
        lax = open_session(
            with_session_defaults(client_config(pki["lab"], verify_name=False), router.endpoint)
        )
        lax.close()
    finally:
        stop_router(router)


# -- the shipped templates ---------------------------------------------------------------------


def test_templates_use_only_zenoh_tls_keys():
    known = set(json.loads(zenoh.Config().get_json("transport/link/tls")))
    for path, expected in (
        (
            ROUTER_TEMPLATE,
            {"root_ca_certificate", "listen_certificate", "listen_private_key", "enable_mtls"},
        ),
        (
            CLIENT_TEMPLATE,
            {
                "root_ca_certificate",
                "connect_certificate",
                "connect_private_key",
                "enable_mtls",
                "verify_name_on_connect",
            },
        ),
    ):
        conf = zenoh.Config.from_file(str(path))  # Zenoh rejects unknown keys
        tls = {
            k: v
            for k, v in json.loads(conf.get_json("transport/link/tls")).items()
            if v is not None
        }
        assert expected <= set(tls) <= known, path
        assert tls["enable_mtls"] is True
        assert all(str(v).startswith(TEMPLATE_DIR) for k, v in tls.items() if isinstance(v, str)), (
            tls
        )
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


# -- armctl certs, the command -----------------------------------------------------------------


def test_certs_command_writes_files_with_modes_and_a_usable_snippet(tmp_path):
    out = tmp_path / "pki"
    init = run_certs("init", "--out", out)
    assert f"wrote {out}/ca.pem" in init.stdout and f"wrote {out}/ca-key.pem" in init.stdout
    issued = run_certs(
        "issue", "router", "--out", out, "--host", "127.0.0.1", "--host", "robot.local"
    )
    client = run_certs("issue", "laptop", "--out", out, "--client")
    for name in ("ca", "router", "laptop"):
        assert stat.S_IMODE((out / f"{name}-key.pem").stat().st_mode) == 0o600
        assert stat.S_IMODE((out / f"{name}.pem").stat().st_mode) == 0o644
    assert (
        f"wrote {out}/router.pem" in issued.stdout
        and f"wrote {out}/router-key.pem" in issued.stdout
    )
    assert "SAN DNS:robot.local, IP:127.0.0.1; EKU serverAuth" in issued.stdout
    assert "EKU clientAuth" in client.stdout
    # The printed snippets are valid Zenoh configuration naming the files just written.
    for proc, keys in (
        (issued, ("listen_certificate", "listen_private_key")),
        (client, ("connect_certificate", "connect_private_key")),
    ):
        snippet = proc.stdout[proc.stdout.index("\n{\n") + 1 : proc.stdout.rindex("\n}") + 2]
        tls = json.loads(zenoh.Config.from_json5(snippet).get_json("transport/link/tls"))
        assert tls["root_ca_certificate"] == str((out / "ca.pem").resolve())
        assert all(Path(tls[k]).is_file() for k in keys) and tls["enable_mtls"] is True


def test_certs_command_refuses_to_overwrite_without_force(tmp_path):
    out = tmp_path / "pki"
    run_certs("init", "--out", out)
    before = (out / "ca.pem").read_bytes()
    again = run_certs("init", "--out", out, check=False)
    assert again.returncode == 2
    assert (
        f"--out {out}" in again.stderr
        and "already exist" in again.stderr
        and "--force" in again.stderr
    )
    assert (out / "ca.pem").read_bytes() == before
    run_certs("issue", "router", "--out", out, "--host", "127.0.0.1")
    key = (out / "router-key.pem").read_bytes()
    refused = run_certs("issue", "router", "--out", out, "--host", "127.0.0.1", check=False)
    assert refused.returncode == 2 and "router.pem" in refused.stderr
    assert (out / "router-key.pem").read_bytes() == key
    run_certs("issue", "router", "--out", out, "--host", "127.0.0.1", "--force")
    assert (out / "router-key.pem").read_bytes() != key
    assert stat.S_IMODE((out / "router-key.pem").stat().st_mode) == 0o600
    run_certs("init", "--out", out, "--force")
    assert (out / "ca.pem").read_bytes() != before


@pytest.mark.parametrize(
    "args, names",
    [
        (["issue", "router", "--host", "bad host!"], "argument --host"),
        (["issue", "../router", "--host", "127.0.0.1"], "argument NAME"),
        (["issue", "ca", "--host", "127.0.0.1"], "argument NAME"),
        (["issue", "router"], "--host is required"),
        (["issue", "router", "--host", "127.0.0.1", "--days", "0"], "argument --days"),
    ],
)
def test_certs_command_errors_name_the_argument(tmp_path, args, names):
    out = tmp_path / "pki"
    run_certs("init", "--out", out)
    proc = run_certs(*args, "--out", out, check=False)
    assert proc.returncode == 2 and names in proc.stderr, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["ca-key.pem", "ca.pem"]


def test_certs_issue_without_a_ca_names_out(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    for out in (empty, tmp_path / "missing"):
        proc = run_certs("issue", "laptop", "--out", out, "--client", check=False)
        assert proc.returncode == 2 and f"error: --out {out}: " in proc.stderr, proc.stderr
        assert f"armctl certs init --out {out}" in proc.stderr


# -- hybrid_arm/tools/certs.py, the library
# --------------------------------------------------------------


@pytest.fixture(scope="module")
def ca():
    return certs.make_ca()


def _ext(cert, cls):
    return cert.extensions.get_extension_for_class(cls)


def test_ca_is_a_self_signed_5_year_ca(ca):
    cert = ca.cert
    bc = _ext(cert, x509.BasicConstraints)
    assert bc.critical and bc.value.ca and bc.value.path_length == 0
    ku = _ext(cert, x509.KeyUsage)
    assert ku.critical and ku.value.key_cert_sign and ku.value.crl_sign
    assert cert.issuer == cert.subject
    cert.verify_directly_issued_by(cert)
    life = cert.not_valid_after_utc - cert.not_valid_before_utc
    assert dt.timedelta(days=5 * 365) < life < dt.timedelta(days=5 * 365 + 2)
    assert cert.not_valid_before_utc < dt.datetime.now(dt.UTC) < cert.not_valid_after_utc
    assert isinstance(ca.key, ec.EllipticCurvePrivateKey) and ca.key.curve.name == "secp256r1"
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    assert re.fullmatch(re.escape(certs.CA_COMMON_NAME) + r" [0-9a-f]{8}", cn)
    assert certs.make_ca().cert.subject != cert.subject  # two labs' CAs never share a subject


def test_server_certificate_san_eku_and_chain(ca):
    leaf = certs.issue(ca, "router", ["127.0.0.1", "Robot.Local", "[::1]", "127.0.0.1"])
    cert = leaf.cert
    san = _ext(cert, x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["robot.local"]
    assert san.get_values_for_type(x509.IPAddress) == [
        ipaddress.ip_address("127.0.0.1"),
        ipaddress.ip_address("::1"),
    ]
    assert list(_ext(cert, x509.ExtendedKeyUsage).value) == [ExtendedKeyUsageOID.SERVER_AUTH]
    bc = _ext(cert, x509.BasicConstraints)
    assert bc.critical and not bc.value.ca
    assert cert.issuer == ca.cert.subject
    cert.verify_directly_issued_by(ca.cert)
    assert ca.cert.not_valid_before_utc <= cert.not_valid_before_utc
    assert cert.not_valid_after_utc <= ca.cert.not_valid_after_utc
    store = Store([ca.cert])
    for name in (x509.DNSName("robot.local"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))):
        chain = PolicyBuilder().store(store).build_server_verifier(name).verify(cert, [])
        assert chain[-1] == ca.cert
    with pytest.raises(VerificationError):
        PolicyBuilder().store(store).build_server_verifier(x509.DNSName("other.local")).verify(
            cert, []
        )
    with pytest.raises(VerificationError):  # serverAuth only: no client certificate
        PolicyBuilder().store(store).build_client_verifier().verify(cert, [])


def test_client_certificate_eku_and_chain(ca):
    cert = certs.issue(ca, "laptop", server=False, client=True).cert
    assert list(_ext(cert, x509.ExtendedKeyUsage).value) == [ExtendedKeyUsageOID.CLIENT_AUTH]
    assert _ext(cert, x509.SubjectAlternativeName).value.get_values_for_type(x509.DNSName) == [
        "laptop"
    ]
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "laptop"
    verified = PolicyBuilder().store(Store([ca.cert])).build_client_verifier().verify(cert, [])
    assert verified.chain[-1] == ca.cert
    other = certs.make_ca()
    with pytest.raises(VerificationError):
        PolicyBuilder().store(Store([other.cert])).build_client_verifier().verify(cert, [])
    both = certs.issue(ca, "router2", ["10.0.0.2"], server=True, client=True).cert
    assert set(_ext(both, x509.ExtendedKeyUsage).value) == {
        ExtendedKeyUsageOID.SERVER_AUTH,
        ExtendedKeyUsageOID.CLIENT_AUTH,
    }


def test_rsa_keys_and_validity_cut_to_the_ca():
    ca = certs.make_ca(key_type="rsa", days=30)
    assert isinstance(ca.key, rsa.RSAPrivateKey) and ca.key.key_size == 3072
    leaf = certs.issue(ca, "router", ["10.0.0.1"], key_type="rsa", days=365)
    assert leaf.key.key_size == 3072
    assert leaf.cert.not_valid_after_utc == ca.cert.not_valid_after_utc
    assert _ext(leaf.cert, x509.KeyUsage).value.key_encipherment
    PolicyBuilder().store(Store([ca.cert])).build_server_verifier(
        x509.IPAddress(ipaddress.ip_address("10.0.0.1"))
    ).verify(leaf.cert, [])


def test_inputs_are_checked(ca):
    assert isinstance(certs.parse_host("10.1.2.3"), x509.IPAddress)
    assert isinstance(certs.parse_host("fe80::1"), x509.IPAddress)
    assert certs.parse_host("robot-1.lab.example.") == x509.DNSName("robot-1.lab.example")
    for bad in ("", "bad host", "-robot", "a..b", "x" * 64, "robot_1", "ünï.example"):
        with pytest.raises(ValueError):
            certs.parse_host(bad)
    for bad in ("", "ca", "CA", "../x", "a/b", ".hidden", "x" * 64):
        with pytest.raises(ValueError):
            certs.check_name(bad)
    with pytest.raises(certs.CertError, match="needs at least one host"):
        certs.issue(ca, "router", [])
    with pytest.raises(certs.CertError):
        certs.issue(ca, "nobody", ["10.0.0.1"], server=False, client=False)


def test_files_round_trip_and_load_ca_checks(tmp_path, ca):
    written = certs.write_ca(tmp_path, ca)
    assert stat.S_IMODE(written.key.stat().st_mode) == 0o600
    loaded = certs.load_ca(tmp_path)
    assert loaded.cert == ca.cert
    with pytest.raises(FileExistsError):
        certs.write_ca(tmp_path, ca)
    leaf = certs.issue(loaded, "router", ["127.0.0.1"])
    certs.write_leaf(tmp_path, "router", leaf)
    # A leaf is no CA, and a key that is not the certificate's is noticed.
    other = tmp_path / "other"
    other.mkdir()
    (other / "ca.pem").write_bytes(certs.cert_pem(leaf.cert))
    (other / "ca-key.pem").write_bytes(certs.key_pem(leaf.key))
    with pytest.raises(certs.CertError, match="not a CA certificate"):
        certs.load_ca(other)
    (other / "ca.pem").write_bytes(certs.cert_pem(ca.cert))
    with pytest.raises(certs.CertError, match="is not the key of"):
        certs.load_ca(other)
    with pytest.raises(certs.CertError, match="no CA in"):
        certs.load_ca(tmp_path / "nowhere")
    assert b"BEGIN PRIVATE KEY" in (tmp_path / "router-key.pem").read_bytes()  # PKCS#8, unencrypted
