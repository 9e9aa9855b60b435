"""An ARM_CONFIG_DIR for deploy/compose/access.yml, as docs/deployment.md sets one up."""

from __future__ import annotations

import os
import re
import secrets
from pathlib import Path

from tests.conftest import REPO

ZENOH = REPO / "deploy" / "zenoh"
ROLES = {"service": "arm-service", "operator": "arm-operator", "viewer": "arm-viewer"}
CONTAINER_UID = 1000  # the image's user `arm`: it must read what is mounted for it


def _client(role: str, password: str) -> str:
    text = (ZENOH / f"client-{role}.json5").read_text()
    field = 'password: "REPLACE-ME"'
    assert text.count(field) == 1, f"client-{role}.json5 should hold one {field}"
    return text.replace(field, f'password: "{password}"')


def _private(path: Path, text: str, uid: int | None) -> None:
    path.write_text(text)
    path.chmod(0o600)
    if uid is not None:
        os.chown(path, uid, uid)


def access_config(tmp: Path) -> tuple[Path, dict[str, str]]:
    """(the config dir to mount, {role: host-side client config file}) with fresh passwords."""
    passwords = {role: secrets.token_urlsafe(18) for role in ROLES}
    config = tmp / "config"
    (config / "zenoh").mkdir(parents=True)
    uid = CONTAINER_UID if os.geteuid() == 0 else None
    router = (ZENOH / "router.json5").read_text()
    assert re.search(r'dictionary_file: "/etc/hybrid-arm/zenoh/users.txt"', router)
    _private(config / "zenoh" / "router.json5", router, uid)
    _private(
        config / "zenoh" / "users.txt",
        "".join(f"{ROLES[r]}:{p}\n" for r, p in passwords.items()),
        uid,
    )
    _private(
        config / "zenoh" / "client-service.json5", _client("service", passwords["service"]), uid
    )
    for d in (config, config / "zenoh"):
        d.chmod(0o755)
        if uid is not None:
            os.chown(d, uid, uid)
    clients = {}
    for role in ("viewer", "operator"):
        clients[role] = str(tmp / f"client-{role}.json5")
        _private(Path(clients[role]), _client(role, passwords[role]), None)
    return config, clients
