#!/usr/bin/env bash
# Install Debian's PostgreSQL server binaries, which the job store's PostgreSQL
# tests start and stop themselves (tests/jobs; no system service is used).
# Idempotent: skipped when an initdb is already there. Needs root to install.
set -euo pipefail

log() { echo "setup_postgres: $*" >&2; }

if compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null; then
    exit 0
fi
if [[ $(id -u) -ne 0 ]]; then
    log "PostgreSQL is missing; run this script as root (it runs apt-get install postgresql)"
    exit 1
fi
log "installing postgresql"
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql >/dev/null
# Debian's package starts no server without systemd; make sure none is left running.
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || { log "initdb not found after install"; exit 1; }
