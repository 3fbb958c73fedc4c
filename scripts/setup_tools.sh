#!/usr/bin/env bash
# Debian's command-line tools that tests use against real implementations:
# docker-compose (1.29; `config` validates docker/compose.yaml without a daemon)
# and iproute2 (`ip netns`, for the bus access-control test across two network
# namespaces). Idempotent: skipped when both are there. Needs root to install.
set -euo pipefail

log() { echo "setup_tools: $*" >&2; }

missing=()
command -v docker-compose >/dev/null 2>&1 || missing+=(docker-compose)
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
if [[ ${#missing[@]} -eq 0 ]]; then
    exit 0
fi
if [[ $(id -u) -ne 0 ]]; then
    log "${missing[*]} missing; run this script as root (it runs apt-get install ${missing[*]})"
    exit 1
fi
log "installing ${missing[*]}"
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
