#!/usr/bin/env bash
# Generate the Zenoh credentials the routers and services use, into deploy/.secrets (never
# committed). One user per role, because the router's access control tells the roles apart by
# user name: only `learner` may publish weights, only `curriculum` curriculum updates.
#   <role>-password   one password per role, read by the services (BOBMIMIC_ZENOH_PASSWORD_FILE)
#   zenoh-users       the main router's dictionary (user:password lines)
#   edge-users        an edge router's dictionary: the roles that may connect behind it
#   signing-key       the HMAC key of weights, curriculum and run config (BOBMIMIC_SIGNING_KEY)
# Idempotent: existing passwords are kept, so running containers keep working.
set -euo pipefail
cd "$(dirname "$0")"
DIR=${SECRETS_DIR:-.secrets}
ROLES="learner curriculum evaluator actor operator edge"
EDGE_ROLES="actor operator"

umask 077
mkdir -p "$DIR"
chmod 0700 "$DIR"  # only the owner may look inside ...
for role in $ROLES; do
    file="$DIR/$role-password"
    if [ ! -s "$file" ]; then
        # 128 random bits in hex: no ':' or newline, which the user:password format forbids.
        od -An -tx1 -N16 /dev/urandom | tr -d ' \n' >"$file"
    fi
done
if [ ! -s "$DIR/signing-key" ]; then
    od -An -tx1 -N32 /dev/urandom | tr -d ' \n' >"$DIR/signing-key"  # 256 random bits
fi
dictionary() {
    for role in "$@"; do printf '%s:%s\n' "$role" "$(cat "$DIR/$role-password")"; done
}
dictionary $ROLES >"$DIR/zenoh-users.tmp" && mv "$DIR/zenoh-users.tmp" "$DIR/zenoh-users"
dictionary $EDGE_ROLES >"$DIR/edge-users.tmp" && mv "$DIR/edge-users.tmp" "$DIR/edge-users"
# ... but the files themselves are world-readable: compose bind-mounts them into containers that
# run as uid 10001, which is not the owner on the host.
chmod 0644 "$DIR"/*
