#!/usr/bin/env bash
# Make this machine ready for the Docker tests; .ci/run calls it before pytest. Idempotent and
# quick when done before: Debian's docker.io and docker-compose (and debootstrap, apt-get
# download's source of Prometheus) if missing, a hand-started dockerd if none answers, the base
# image (debootstrap, once; then a cached tarball), the wheels and both images (cached layers),
# and the Zenoh secrets. It never fails the CI run: where Docker cannot be set up it says why,
# and tests/test_deploy_compose.py skips with the reason; a broken build is the test's failure.
set -uo pipefail
cd "$(dirname "$0")/.."
LOG=deploy/.cache/ci-prepare.log
mkdir -p deploy/.cache
SUDO=$([ "$(id -u)" = 0 ] || { command -v sudo >/dev/null && echo "sudo -n"; })

give_up() { echo "ci-prepare: $* -- the Docker tests will skip" >&2; exit 0; }
step() { echo "ci-prepare: $*" >&2; }

if [ "$(id -u)" != 0 ] && [ -z "$SUDO" ]; then
    give_up "not root and no sudo: cannot install or start Docker"
fi

missing=""
command -v dockerd >/dev/null || missing="$missing docker.io"
command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 ||
    missing="$missing docker-compose"
command -v debootstrap >/dev/null || missing="$missing debootstrap"
if [ -n "$missing" ]; then
    step "apt-get install$missing"
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q $missing >"$LOG" 2>&1 ||
        { $SUDO apt-get update -q >>"$LOG" 2>&1 &&
          $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q $missing >>"$LOG" 2>&1; } ||
        give_up "apt-get install$missing failed (see $LOG)"
fi

if ! docker info >/dev/null 2>&1; then
    # No init system runs services here: start the daemon by hand, detached from this shell.
    step "starting dockerd (log: /var/log/bobmimic-dockerd.log)"
    $SUDO sh -c 'setsid nohup dockerd >/var/log/bobmimic-dockerd.log 2>&1 &'
    for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    docker info >/dev/null 2>&1 || give_up "dockerd did not come up (see /var/log/bobmimic-dockerd.log)"
fi

# The wheels for the image are pinned to .venv's versions: make sure it exists (idempotent).
[ -x .venv/bin/python ] || ./setup.sh >>"$LOG" 2>&1 || give_up "./setup.sh failed (see $LOG)"

step "images (cached after the first build)"
start=$(date +%s)
deploy/build.sh || { echo "ci-prepare: deploy/build.sh failed; the e2e test will show why" >&2; }
step "images ready in $(($(date +%s) - start)) s"
deploy/make-secrets.sh
