"""The architecture's rules, checked on the source (docs/architecture.md): layers import only
downwards, pure cores import no I/O, services do not import each other, and product files and
functions stay small enough to read in one sitting.

Static checks with `ast` (no imports are executed), so a rule broken anywhere fails here with
the file, the line and the rule's name.
"""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PRODUCT = ("common", "services", "armctl", "hybrid_arm")
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60

# Each layer may import only from the layers listed for it (and from itself).
LAYERS: dict[str, set[str]] = {
    "common": set(),
    "hybrid_arm": set(),  # the package's own __init__ only
    "hybrid_arm.kinematics": {"common"},
    "hybrid_arm.collision": {"common", "hybrid_arm.kinematics"},
    "hybrid_arm.model": {"common", "hybrid_arm.kinematics", "hybrid_arm.collision"},
    "hybrid_arm.client": {"common"},
    "services": {"common", "hybrid_arm.kinematics", "hybrid_arm.collision", "hybrid_arm.model"},
    "hybrid_arm.tools": {"common", "hybrid_arm.kinematics", "hybrid_arm.client"},
    "armctl": {
        "common",
        "hybrid_arm.kinematics",
        "hybrid_arm.collision",
        "hybrid_arm.model",
        "hybrid_arm.client",
        "hybrid_arm.tools",
        "services",
    },
}
# The test harness drives whole stacks: it may import every layer (and nothing imports it).
LAYERS["hybrid_arm.testing"] = set(LAYERS) - {"hybrid_arm.testing"}

# Inside the motor bridge: protocol and the configuration (data only) <- core <- io <- the
# Zenoh adapter; the simulated drives use protocol, config and core, never io or the adapter.
BRIDGE = "services.motor_bridge"
_CONFIG = {f"{BRIDGE}.config", f"{BRIDGE}.commissioning"}
BRIDGE_LAYERS: dict[str, set[str]] = {
    f"{BRIDGE}.protocol": set(),
    f"{BRIDGE}.config": {f"{BRIDGE}.commissioning", f"{BRIDGE}.protocol"},
    f"{BRIDGE}.commissioning": set(),
    f"{BRIDGE}.core": {f"{BRIDGE}.protocol", *_CONFIG},
    f"{BRIDGE}.io": {f"{BRIDGE}.protocol", f"{BRIDGE}.core", *_CONFIG},
    f"{BRIDGE}.sim": {f"{BRIDGE}.protocol", f"{BRIDGE}.core", *_CONFIG},
}

# Pure cores: no network, no bus, no files of their own.
IO_PACKAGES = {"zenoh", "can", "canopen", "socket", "subprocess"}
PURE = (
    "hybrid_arm/kinematics/",
    "hybrid_arm/collision/geometry.py",
    "hybrid_arm/collision/distance.py",
    "hybrid_arm/collision/checker.py",
    "hybrid_arm/collision/world.py",
    "common/interp.py",
    "common/fields.py",
    "services/motor_bridge/protocol/",
    "services/motor_bridge/core/",
    "services/supervisor/machine.py",
    "services/trajectory/executor.py",
    "services/trajectory/motions.py",
    "services/trajectory/online.py",
    "services/trajectory/planner.py",
    "services/trajectory/profiles.py",
    "services/trajectory/goals.py",
    "services/trajectory/inputs.py",
    "services/trajectory/late_check.py",
    "services/trajectory/handover.py",
)


def product_files() -> list[str]:
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return sorted(f for f in listed if f.split("/")[0] in PRODUCT and (REPO / f).exists())


def module_of(path: str) -> str:
    parts = path[:-3].split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: str) -> list[tuple[int, str]]:
    """(line, module) of every absolute import, including those inside functions."""
    tree = ast.parse((REPO / path).read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def layer_of(module: str, layers: dict[str, set[str]]) -> str | None:
    best = None
    for name in layers:
        if (module == name or module.startswith(name + ".")) and (
            best is None or len(name) > len(best)
        ):
            best = name
    return best


def within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


FILES = product_files()


def test_the_rules_see_the_product():
    """The checks below look at every product module (an empty list would pass them all)."""
    assert len(FILES) > 100
    for path in FILES:
        assert layer_of(module_of(path), LAYERS), f"{path}: in no layer of LAYERS"


@pytest.mark.parametrize("path", FILES)
def test_layers_import_only_downwards(path):
    own = layer_of(module_of(path), LAYERS)
    allowed = LAYERS[own] | {own}
    for line, target in imports(path):
        other = layer_of(target, LAYERS)
        if other is None:
            continue  # a third-party or standard library module
        assert other in allowed, f"{path}:{line} imports {target} ({other} is above {own})"


@pytest.mark.parametrize("path", [f for f in FILES if f.startswith("services/")])
def test_a_service_does_not_import_another_service(path):
    service = module_of(path).split(".")[1] if module_of(path).count(".") else None
    for line, target in imports(path):
        if within(target, "services") and target.count("."):
            other = target.split(".")[1]
            assert other == service, f"{path}:{line} imports the {other} service"


@pytest.mark.parametrize("path", [f for f in FILES if f.startswith("services/motor_bridge/")])
def test_the_bridge_layers_import_only_downwards(path):
    own = layer_of(module_of(path), BRIDGE_LAYERS)
    if own is None:
        return  # the Zenoh adapter (service.py, __main__.py) sits on top and may use every layer
    allowed = BRIDGE_LAYERS[own] | {own}
    for line, target in imports(path):
        if within(target, BRIDGE):
            other = layer_of(target, BRIDGE_LAYERS) or target
            assert other in allowed, f"{path}:{line} imports {target} (above {own})"


@pytest.mark.parametrize("path", [f for f in FILES if f.startswith(PURE)])
def test_pure_cores_import_no_io(path):
    for line, target in imports(path):
        top = target.split(".")[0]
        assert top not in IO_PACKAGES, f"{path}:{line} imports {target} (a pure core)"
        assert not within(target, f"{BRIDGE}.io"), f"{path}:{line} imports the bridge's I/O"


@pytest.mark.parametrize("path", FILES)
def test_files_and_functions_are_small_enough_to_read(path):
    text = (REPO / path).read_text()
    lines = text.count("\n")
    assert lines <= MAX_FILE_LINES, f"{path}: {lines} lines (at most {MAX_FILE_LINES})"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            assert length <= MAX_FUNCTION_LINES, (
                f"{path}:{node.lineno} {node.name}: {length} lines (at most {MAX_FUNCTION_LINES})"
            )
