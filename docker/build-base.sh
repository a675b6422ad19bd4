#!/bin/sh
# Build a Python 3.11 base image from Debian packages, for where `python:3.11-slim` cannot be
# pulled (no image registry reachable) but Debian's archive can. Run as root:
#
#   docker/build-base.sh [TAG]        default TAG: phalanx-base:bookworm
#   docker build --network host --build-arg BASE=phalanx-base:bookworm -f docker/Dockerfile -t phalanx:latest .
#
# debootstrap --variant=minbase bookworm with python3, python3-venv and ca-certificates, plus this
# host's CA bundle (so pip inside the build trusts what this host trusts), imported with
# `docker import`. An existing TAG is kept (the cache): delete it with `docker rmi TAG` to rebuild.
# Environment: MIRROR (default: debootstrap's own), SUITE (default: bookworm).
set -eu
TAG=${1:-phalanx-base:bookworm}
SUITE=${SUITE:-bookworm}
if docker image inspect "$TAG" > /dev/null 2>&1; then
    echo "build-base: $TAG exists (cached)"
    exit 0
fi
command -v debootstrap > /dev/null || { echo "build-base: debootstrap is missing: apt-get install debootstrap" >&2; exit 2; }
ROOT=$(mktemp -d /tmp/phalanx-base-XXXXXX)
trap 'rm -rf "$ROOT"' EXIT
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,passwd "$SUITE" "$ROOT" ${MIRROR:-} > "$ROOT.log" 2>&1 \
    || { tail -20 "$ROOT.log" >&2; rm -f "$ROOT.log"; exit 1; }
rm -f "$ROOT.log"
if [ -f /etc/ssl/certs/ca-certificates.crt ]; then
    cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/ca-certificates.crt"
fi
rm -rf "$ROOT/var/cache/apt/archives/"*.deb "$ROOT/var/lib/apt/lists/"*
tar -C "$ROOT" -c . | docker import -c 'ENV LANG=C.UTF-8' -c 'CMD ["/bin/bash"]' - "$TAG" > /dev/null
echo "build-base: $TAG built ($(docker image inspect -f '{{.Size}}' "$TAG") bytes)"
