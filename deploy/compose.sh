#!/usr/bin/env bash
# Run Docker Compose: the v2 plugin (`docker compose`) when present, else v1 (`docker-compose`,
# what Debian bookworm packages). Both read the same compose files and deploy/.env.
if docker compose version >/dev/null 2>&1; then
    exec docker compose "$@"
fi
exec docker-compose "$@"
