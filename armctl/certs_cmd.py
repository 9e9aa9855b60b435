"""`armctl certs`: a CA and TLS certificates for the router and clients (lab setups).

    armctl certs init  --out DIR                               # DIR/ca.pem, DIR/ca-key.pem
    armctl certs issue router --out DIR --host 127.0.0.1 --host robot.local
    armctl certs issue laptop --out DIR --client               # for mutual TLS

Keys are written 0600, certificates 0644; nothing is overwritten without --force. Each step
prints what it wrote and the Zenoh configuration that uses it (docs/deployment.md,
"Certificates and TLS"; templates in deploy/zenoh/router-tls.json5 and client-tls.json5).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hybrid_arm.tools import certs

DEFAULT_PORT = 7447


def _arg_type(check):
    """An argparse `type=` from a certs.check_*; its ValueError text becomes argparse's error."""

    def convert(text: str):
        try:
            return check(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = check.__name__.removeprefix("check_")
    return convert


def add_parser(sub) -> None:
    p = sub.add_parser(
        "certs",
        help="make a CA and TLS certificates for the router and clients (lab setups)",
        description="A certificate authority and certificates for Zenoh's tls/ endpoints. "
        "For a lab: the CA key stays on the machine that makes the certificates.",
    )
    csub = p.add_subparsers(dest="certs_command", required=True, metavar="{init,issue}")
    _add_init_parser(csub)
    _add_issue_parser(csub)
    p.set_defaults(run=run_certs)


def _add_init_parser(csub) -> None:
    init = csub.add_parser("init", help="make a CA: DIR/ca.pem and DIR/ca-key.pem (5 years)")
    init.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="directory for the CA's files"
    )
    init.add_argument(
        "--cn",
        metavar="TEXT",
        help=(
            f"the CA's common name (default {certs.CA_COMMON_NAME!r}"
            " and 8 hex digits of its key id)"
        ),
    )
    _common(init, certs.CA_DAYS)


def _add_issue_parser(csub) -> None:
    issue = csub.add_parser(
        "issue",
        help="a key and certificate signed by the CA in DIR: DIR/NAME.pem, DIR/NAME-key.pem",
        description="A server certificate (the router's: the default) needs every DNS "
        "name and IP address clients connect to as --host. --client makes a "
        "client certificate for mutual TLS; --client --server makes one for "
        "both roles (a router that also connects to another router).",
    )
    issue.add_argument(
        "name",
        type=_arg_type(certs.check_name),
        metavar="NAME",
        help="the certificate's name: its common name and file names",
    )
    issue.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="the directory `armctl certs init` wrote the CA into; the files go there too",
    )
    issue.add_argument(
        "--host",
        action="append",
        default=[],
        type=_arg_type(certs.check_host),
        metavar="HOST_OR_IP",
        help="a DNS name or IP address for the subjectAltName, repeatable "
        "(a server certificate needs the address clients connect to)",
    )
    issue.add_argument(
        "--client", action="store_true", help="a client certificate (extendedKeyUsage clientAuth)"
    )
    issue.add_argument(
        "--server",
        action="store_true",
        help="a server certificate (serverAuth); the default unless --client is given",
    )
    _common(issue, certs.LEAF_DAYS, "cut to the CA's end")


def _common(p: argparse.ArgumentParser, days: int, days_note: str = "") -> None:
    p.add_argument(
        "--key-type",
        choices=certs.KEY_TYPES,
        default="ec",
        help="ec: ECDSA P-256 (default); rsa: RSA-3072",
    )
    p.add_argument(
        "--days",
        type=_arg_type(certs.check_days),
        default=days,
        metavar="N",
        help=f"validity in days (default {days}{', ' + days_note if days_note else ''})",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing files")


def _fail(command: str, message: str) -> int:
    print(f"armctl certs {command}: error: {message}", file=sys.stderr)
    return 2


def run_certs(args: argparse.Namespace) -> int:
    try:
        if args.certs_command == "init":
            return _init(args)
        return _issue(args)
    except FileExistsError as exc:
        return _fail(args.certs_command, f"--out {args.out}: {exc}")
    except certs.CertError as exc:
        return _fail(args.certs_command, str(exc))
    except OSError as exc:
        return _fail(
            args.certs_command,
            f"--out {args.out}: {exc.strerror or exc}: {exc.filename or args.out}",
        )


def _init(args: argparse.Namespace) -> int:
    out = args.out
    if out.exists() and not out.is_dir():
        return _fail("init", f"--out {out}: not a directory")
    paths = certs.ca_paths(out)
    certs.check_free(paths, args.force)
    replaced = args.force and paths.cert.exists()
    ca = certs.make_ca(args.cn, args.key_type, args.days)
    written = certs.write_ca(out, ca, args.force)
    print(f"wrote {written.cert}  (the CA certificate: give it to every router and client)")
    print(
        f"wrote {written.key}  (the CA key, mode 0600: keep it on this machine, never in an image)"
    )
    print(f"  {certs.describe(ca.cert)}")
    if replaced:
        print(
            "note: a new CA; certificates issued by the old one are no longer accepted by hosts "
            "given this ca.pem"
        )
    print("next:")
    print(
        f"  armctl certs issue router --out {out} --host 127.0.0.1 --host ROBOT_HOSTNAME"
        "   # the router's"
    )
    print(
        f"  armctl certs issue CLIENT_NAME --out {out} --client"
        "                           # one per client (mTLS)"
    )
    return 0


def _issue(args: argparse.Namespace) -> int:
    out = args.out
    if not out.is_dir():
        return _fail(
            "issue",
            f"--out {out}: no such directory; make the CA first: armctl certs init --out {out}",
        )
    server = args.server or not args.client
    if server and not args.host:
        return _fail(
            "issue",
            "--host is required for a server certificate: the DNS name or IP address clients "
            "connect to (e.g. --host 127.0.0.1 --host ROBOT_HOSTNAME); add --client for a "
            "client certificate",
        )
    try:
        ca = certs.load_ca(out)
    except certs.CertError as exc:
        return _fail("issue", f"--out {out}: {exc}")
    paths = certs.leaf_paths(out, args.name)
    certs.check_free(paths, args.force)
    leaf = certs.issue(
        ca,
        args.name,
        args.host,
        server=server,
        client=args.client,
        key_type=args.key_type,
        days=args.days,
    )
    written = certs.write_leaf(out, args.name, leaf, args.force)
    role = " and ".join([r for r, on in (("server", server), ("client", args.client)) if on])
    print(f"wrote {written.cert}  ({role} certificate, signed by {certs.ca_paths(out).cert})")
    print(f"wrote {written.key}  (its key, mode 0600)")
    print(f"  {certs.describe(leaf.cert)}")
    ca_pem = certs.ca_paths(out).cert.resolve()
    cert, key = written.cert.resolve(), written.key.resolve()
    if server:
        print(
            "\nZenoh configuration of the router"
            " (armctl router --listen tls/0.0.0.0:7447 --config FILE.json5;"
        )
        print(
            "deploy/zenoh/router-tls.json5 is a template; enable_mtls: false for server-only TLS):"
        )
        print(router_snippet(ca_pem, cert, key))
    if args.client:
        host = "ROUTER_HOST"
        print(
            "\nZenoh configuration of a client"
            f" (armctl ... --connect tls/{host}:{DEFAULT_PORT} --config FILE.json5;"
        )
        print("deploy/zenoh/client-tls.json5 is a template):")
        print(client_snippet(ca_pem, cert, key, host))
    return 0


def _q(path: Path) -> str:
    return json.dumps(str(path))


def router_snippet(
    ca: Path, cert: Path, key: Path, listen: str = f"tls/0.0.0.0:{DEFAULT_PORT}"
) -> str:
    return f"""{{
  mode: "router",
  listen: {{ endpoints: ["{listen}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{
    root_ca_certificate: {_q(ca)},   // verifies clients' certificates (mTLS)
    listen_certificate: {_q(cert)},
    listen_private_key: {_q(key)},
    enable_mtls: true,              // clients must present a certificate from this CA
  }} }} }},
}}"""


def client_snippet(ca: Path, cert: Path | None, key: Path | None, host: str = "ROUTER_HOST") -> str:
    mtls = (
        ""
        if cert is None
        else f"""
    connect_certificate: {_q(cert)},
    connect_private_key: {_q(key)},
    enable_mtls: true,              // present the certificate above"""
    )
    return f"""{{
  mode: "client",
  connect: {{ endpoints: ["tls/{host}:{DEFAULT_PORT}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{
    root_ca_certificate: {_q(ca)},   // verifies the router's certificate{mtls}
    verify_name_on_connect: true,   // the router's certificate must name {host}
  }} }} }},
}}"""
