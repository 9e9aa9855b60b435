"""docker-compose.yml (no Docker engine here, so it is validated, not run) agrees with armctl up."""
import yaml

from armctl.stack import STACK, stack_services
from tests.conftest import REPO


def load():
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def test_compose_has_a_router_and_every_stack_service_with_the_same_module():
    services = load()["services"]
    assert services["router"]["command"][:2] == ["armctl", "router"]
    assert "7447:7447" in services["router"]["ports"]
    for spec in stack_services(record=True):
        cmd = services[spec.name]["command"]
        assert cmd == spec.command("tcp/router:7447", "arm", False, python="python",
                                   out_dir="/logs" if spec.out_flag else None)
        assert "router" in services[spec.name]["depends_on"]
    assert set(services) == {"router"} | {s.name for s in stack_services(record=True)}
    assert set(STACK) < set(stack_services(record=True))


def test_the_recorder_writes_onto_the_logs_volume():
    compose = load()
    assert "logs:/logs" in compose["services"]["recorder"]["volumes"] and "logs" in compose["volumes"]


def test_every_image_builds_from_the_project_dockerfile():
    services = load()["services"]
    assert all(s["build"] == "." for s in services.values())
    text = (REPO / "Dockerfile").read_text()
    assert "python:3.11-slim" in text and "USER arm" in text
