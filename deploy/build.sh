#!/usr/bin/env bash
# Build the images that compose.yaml runs, offline and cached:
#   bobmimic:latest             deploy/Dockerfile: every service, and the router (ROUTER_IMAGE)
#   bobmimic-prometheus:latest  deploy/prometheus/Dockerfile: Debian's Prometheus (PROMETHEUS_IMAGE)
# on the base image that deploy/base-image.sh makes. Environment: BASE_IMAGE, BOBMIMIC_IMAGE,
# PROMETHEUS_LOCAL_IMAGE. Layers are ordered dependencies first, code last, so a code change
# rebuilds seconds of work; dependencies rebuild only when pyproject.toml or the wheels change.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${BASE_IMAGE:-bobmimic-base:bookworm}
IMAGE=${BOBMIMIC_IMAGE:-bobmimic:latest}
PROM_IMAGE=${PROMETHEUS_LOCAL_IMAGE:-bobmimic-prometheus:latest}
CACHE=deploy/.cache
LOG=$CACHE/build.log

mkdir -p "$CACHE"
deploy/base-image.sh "$BASE"
deploy/fetch-wheels.sh

build() {  # build TAG DOCKERFILE [ARGS...] with a tar context on stdin; show the log on failure
    local tag=$1 dockerfile=$2
    shift 2
    if ! docker build -f "$dockerfile" --build-arg "BASE_IMAGE=$BASE" -t "$tag" "$@" - >"$LOG" 2>&1; then
        cat "$LOG" >&2
        echo "build.sh: building $tag failed (log above, also in $LOG)" >&2
        exit 1
    fi
    echo "build.sh: built $tag" >&2
}

# The context is a tar of exactly what the Dockerfile copies: the checkout's .venv (GBs), .git
# and runs/ never reach the daemon, whichever builder (legacy or BuildKit) runs.
tar -c --exclude=__pycache__ --exclude='*.pyc' \
    pyproject.toml README.md shared services \
    deploy/Dockerfile deploy/entrypoint.sh deploy/healthcheck.py deploy/.cache/wheels |
    build "$IMAGE" deploy/Dockerfile --build-arg PIP_INSTALL_ARGS=--no-index

# Each code change leaves the previous runtime image untagged: remove those (only those; the
# untagged deps-stage image is the layer cache and stays).
docker image prune -f --filter "label=org.opencontainers.image.title=bobmimic" >/dev/null

# Prometheus: no registry is reachable, so take the binary from Debian's package.
PROM=$CACHE/prometheus
if [ ! -x "$PROM/prometheus" ]; then
    tmp=$(mktemp -d)
    (cd "$tmp" && apt-get download prometheus >/dev/null && dpkg-deb -x prometheus_*.deb root)
    mkdir -p "$PROM"
    cp "$tmp/root/usr/bin/prometheus" "$tmp/root/usr/bin/promtool" "$PROM/"
    rm -rf "$tmp"
fi
tar -c -C "$PROM" prometheus promtool -C "$PWD/deploy/prometheus" Dockerfile |
    build "$PROM_IMAGE" Dockerfile
