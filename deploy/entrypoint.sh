#!/bin/sh
# The image's entry point: `bobmimic <command> ...`. A first argument that is a flag, or the word
# zenohd, runs the router with zenohd's flags (--config FILE, --listen EP), so this image can
# stand in for eclipse/zenoh under the same compose `command:`.
set -e
case "${1:-}" in
    zenohd) shift; exec bobmimic router "$@" ;;
    -*) exec bobmimic router "$@" ;;
    bobmimic) shift; exec bobmimic "$@" ;;
    *) exec bobmimic "$@" ;;
esac
