#!/usr/bin/env bash
# The base image `python:3.11-slim` made locally, for engines that cannot pull it (no registry
# reachable): a minimal Debian bookworm from the mirror apt already uses, Python 3.11 and venv.
# Skipped when the engine already has an image of that name carrying our label. No python3-pip
# package: `python -m venv` brings pip into a venv from python3-venv's wheels, and the image's
# runtime stage needs no pip (25 MB less).
#   usage: scripts/compose_test_base.sh            (DOCKER_HOST names the engine)
set -euo pipefail
TAG=python:3.11-slim
LABEL=org.hybrid-arm.base=debootstrap-bookworm-3
DOCKER=${DOCKER:-docker}

if [ "$($DOCKER image inspect -f '{{index .Config.Labels "org.hybrid-arm.base"}}' "$TAG" 2>/dev/null)" = "${LABEL#*=}" ]; then
    echo "base image $TAG: cached (label $LABEL)"
    exit 0
fi
# The Debian mirror apt itself uses for bookworm's main archive (not -security, -updates).
mirror=$(apt-cache policy 2>/dev/null | awk '$3 == "bookworm/main" {print $2; exit}')
[ -n "$mirror" ] || { echo "no Debian mirror in the apt sources" >&2; exit 1; }
command -v debootstrap >/dev/null || { echo "debootstrap is not installed (apt-get install debootstrap)" >&2; exit 1; }
rootfs=$(mktemp -d "${TMPDIR:-/tmp}/hybrid-arm-rootfs.XXXXXX")
trap 'rm -rf "$rootfs"' EXIT
echo "base image $TAG: debootstrap bookworm from $mirror"
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
    bookworm "$rootfs" "$mirror" >"$rootfs.log" 2>&1 || { tail -20 "$rootfs.log" >&2; exit 1; }
rm -f "$rootfs.log"
# pip installs into the system Python, as in the official image (PEP 668's marker removed).
rm -f "$rootfs"/usr/lib/python3*/EXTERNALLY-MANAGED
ln -sf python3 "$rootfs/usr/bin/python"
# The host's CA bundle: pip's HTTPS to the package index needs the same trust as the host's.
cp /etc/ssl/certs/ca-certificates.crt "$rootfs/etc/ssl/certs/ca-certificates.crt"
# What the official slim images leave out too: documentation, manuals, translations, apt's caches.
rm -rf "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
       "$rootfs"/usr/share/locale/* "$rootfs"/var/cache/apt/* "$rootfs"/var/lib/apt/lists/*
tar -C "$rootfs" -c . | $DOCKER import --change "LABEL $LABEL" --change 'CMD ["python3"]' - "$TAG"
echo "base image $TAG: imported"
