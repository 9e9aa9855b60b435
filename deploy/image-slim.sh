#!/bin/sh
# Run by the Dockerfile's build stage on the venv it copies into the image: what is not needed to
# run the stack goes, and what runs is compiled once.
#   sh deploy/image-slim.sh /opt/venv
set -eu
venv=$1
site=$(echo "$venv"/lib/python3*/site-packages)
# The packages' own test suites, and the installers (the image installs nothing at run time).
find "$site" -depth -type d \( -name tests -o -name __pycache__ \) -exec rm -rf {} +
"$venv/bin/python" -m pip uninstall --yes --quiet pip setuptools
# Build-time files: headers, static libraries and CMake files (ruckig's C++ library), type stubs.
rm -rf "$site/include" "$site/lib64"
find "$site" \( -name '*.a' -o -name '*.pyi' \) -delete
# Extension modules keep their symbol tables (zstandard's two are 12 MB each, 1 MB stripped).
# Not the *.libs directories: auditwheel's patched libraries may break when stripped.
find "$site" -name '*.so' ! -path '*.libs/*' -exec strip --strip-unneeded {} +
# Bytecode for the modules the services and armctl import, not for every module shipped: the
# venv is read-only for the user `arm`, so what is missing here is compiled at each start.
# (Run from /, so that the installed packages are imported, not a source tree in the cwd.)
"$venv/bin/python" -c "
import armctl.cli, armctl.up, armctl.health_cmd, armctl.client, hybrid_arm.client
import services.motor_bridge.service, services.kinematics.service, services.trajectory.service
import services.supervisor.service, services.recorder.service
import services.motor_bridge.sim, common.service
armctl.cli.build_parser()
"
"$venv/bin/python" -m compileall -q "$site/common" "$site/services" "$site/armctl" "$site/hybrid_arm" >/dev/null
