"""The shared session flags: a configuration file from --config or $ARM_ZENOH_CONFIG, whose own
connect endpoints are used unless --connect is given; multicast scouting always off."""

import argparse
import json
import subprocess
import sys

from common.session import add_session_args, session_config_from_args
from tests.conftest import REPO


def parse(argv):
    parser = argparse.ArgumentParser()
    add_session_args(parser)
    return parser.parse_args(argv)


def endpoints(conf) -> list[str]:
    return json.loads(conf.get_json("connect/endpoints"))


def test_a_config_file_brings_its_own_endpoints_and_flags_override_them(tmp_path):
    cfg = tmp_path / "client.json5"
    cfg.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:7999"] } }')
    assert endpoints(session_config_from_args(parse([]))) == ["tcp/127.0.0.1:7447"]
    conf = session_config_from_args(parse(["--config", str(cfg)]))
    assert endpoints(conf) == ["tcp/127.0.0.1:7999"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert endpoints(
        session_config_from_args(parse(["--config", str(cfg), "-e", "tcp/127.0.0.1:7001"]))
    ) == ["tcp/127.0.0.1:7001"]


def test_the_environment_names_the_default_config_for_every_tool_and_service(tmp_path):
    cfg = tmp_path / "client.json5"
    cfg.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:7998"] } }')
    code = (
        "import argparse, json; from common.session import add_session_args, "
        "session_config_from_args; "
        "p = argparse.ArgumentParser(); add_session_args(p); "
        "print(session_config_from_args(p.parse_args([])).get_json('connect/endpoints'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env={"ARM_ZENOH_CONFIG": str(cfg), "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0 and json.loads(out.stdout) == ["tcp/127.0.0.1:7998"], out.stderr
