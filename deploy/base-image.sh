#!/usr/bin/env bash
# Make the base image (default bobmimic-base:bookworm) on this machine, where no image registry
# is reachable: a minimal Debian bookworm with Python 3.11 made by debootstrap, then imported
# with `docker import`. Idempotent: nothing to do if the image exists; the rootfs tarball is kept
# in deploy/.cache so that a wiped Docker store re-imports in seconds instead of re-bootstrapping.
set -euo pipefail
cd "$(dirname "$0")"
IMAGE=${1:-bobmimic-base:bookworm}
TAR=.cache/base-bookworm.tar
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
SUDO=$([ "$(id -u)" = 0 ] || echo sudo)

docker image inspect "$IMAGE" >/dev/null 2>&1 && exit 0
if [ ! -s "$TAR" ]; then
    root=$(mktemp -d /tmp/bobmimic-rootfs.XXXXXX)
    # --one-file-system: never follow a /proc or /sys that a failed debootstrap left mounted
    trap '$SUDO rm -rf --one-file-system "$root"' EXIT
    echo "base-image: debootstrap bookworm into $root (about a minute)" >&2
    $SUDO debootstrap --variant=minbase --include=python3,python3-venv,python3-pip \
        bookworm "$root" "$MIRROR" >/dev/null
    # What no container needs: downloaded packages, package lists, docs, man pages, locales.
    $SUDO rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* \
        "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/locale/*
    mkdir -p .cache
    $SUDO tar -C "$root" --numeric-owner -cf "$TAR.tmp" .
    mv "$TAR.tmp" "$TAR"
fi
docker import \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' \
    "$TAR" "$IMAGE" >/dev/null
echo "base-image: imported $IMAGE" >&2
