#!/usr/bin/env bash
# Chaos soak (issue 11): 30 minutes of `bobmimic up --motion walk --recipe strong` with a kill -9
# of a random service (learner, curriculum, evaluator, actor) every 60 s, then a JSON report:
# kills, the longest stall of the weights version, the last success rate, checkpoint integrity.
# Usage: deploy/chaos-soak.sh [--duration S] [--interval S] [--port P] [--metrics-port P] ...
# (all options: .venv/bin/python -m services.chaos --help). Exit status 1: a stall over
# --max-stall seconds or a corrupt checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m services.chaos "$@"
