"""Print deploy/requirements.txt: the installed versions of the image's Python packages.

Walks the installed `hybrid-arm` distribution's requirements (no extras) through every package
they need, in the environment this runs in, leaving out what only the plotting commands use
(IMAGE_LEAVES_OUT and what only they pull in):
    .venv/bin/python scripts/compose_test_lock.py > deploy/requirements.txt
"""

from __future__ import annotations

import importlib.metadata as md
import re

from packaging.requirements import Requirement

HEADER = """\
# The image's Python packages, pinned: the runtime dependencies of pyproject.toml (no extras) and
# everything they pull in, at the versions of a venv the test suite passed in. The Dockerfile
# installs exactly these, then the project with --no-deps, so a later build gets the same Zenoh.
# Left out: matplotlib and what only it needs (~90 MB), and foxglove-sdk (~54 MB): `armctl log
# plot`, `armctl workspace` and `armctl foxglove` run on a workstation's install, not in the
# robot PC's containers (the services never import them).
# Regenerate after changing pyproject.toml's dependencies, from a venv that passes `make test`:
#   .venv/bin/python scripts/compose_test_lock.py > deploy/requirements.txt"""


IMAGE_LEAVES_OUT = {"matplotlib", "foxglove-sdk"}


def normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_requirements(dist: md.Distribution) -> list[Requirement]:
    reqs = [Requirement(r) for r in dist.requires or []]
    return [r for r in reqs if r.marker is None or r.marker.evaluate({"extra": ""})]


def closure(root: str = "hybrid-arm") -> dict[str, str]:
    pins: dict[str, str] = {}
    todo = [r.name for r in runtime_requirements(md.distribution(root))]
    while todo:
        name = todo.pop()
        if normal(name) in pins or normal(name) in IMAGE_LEAVES_OUT:
            continue
        dist = md.distribution(name)
        pins[normal(name)] = f"{dist.metadata['Name']}=={dist.version}"
        todo += [r.name for r in runtime_requirements(dist)]
    return pins


if __name__ == "__main__":
    print(HEADER)
    print("\n".join(pins for _, pins in sorted(closure().items())))
