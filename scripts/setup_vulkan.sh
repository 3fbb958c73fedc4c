#!/usr/bin/env bash
# Install a software Vulkan driver that SAPIEN 3.0.3 accepts, without changing
# the machine's apt sources (see /work/shared/PLATFORM.md, "SAPIEN 3.0.3").
#
#   1. apt-get install mesa-vulkan-drivers libvulkan1 from the machine's own
#      Debian suite (the Vulkan loader and the runtime libraries lavapipe needs);
#   2. with a private apt configuration whose only source is the machine's
#      existing Debian URI with the suite bookworm-backports, download the
#      backports' mesa-vulkan-drivers (Mesa 25, whose lavapipe SAPIEN accepts)
#      and extract it with dpkg -x into $DEST (default: <repo>/.cache/vulkan);
#   3. write $DEST/lvp_icd.json pointing at the extracted libvulkan_lvp.so.
#
# Idempotent: each step is skipped when its result is already there.
# Needs root for step 1 (skipped when the packages are installed already).
# Then: export VK_ICD_FILENAMES=$DEST/lvp_icd.json (resem3d.simulator.vulkan.configure() does it).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="${RESEM3D_VULKAN_DIR:-$ROOT/.cache/vulkan}"
SUITE="${RESEM3D_VULKAN_SUITE:-bookworm-backports}"
ICD="$DEST/lvp_icd.json"
ARCH="$(dpkg --print-architecture)"
case "$ARCH" in amd64) TRIPLET=x86_64-linux-gnu ;; arm64) TRIPLET=aarch64-linux-gnu ;; *) TRIPLET="$(uname -m)-linux-gnu" ;; esac

log() { echo "setup_vulkan: $*" >&2; }

if [[ -f "$ICD" ]] && [[ -f "$(sed -n 's/.*"library_path": *"\([^"]*\)".*/\1/p' "$ICD")" ]]; then
    log "already set up: $ICD"
    echo "$ICD"
    exit 0
fi

# 1. runtime libraries from the machine's own suite
if ! dpkg-query -W -f='${Status}' mesa-vulkan-drivers libvulkan1 2>/dev/null | grep -q "install ok installed.*install ok installed"; then
    if [[ $(id -u) -ne 0 ]]; then
        log "mesa-vulkan-drivers and libvulkan1 are missing; run this script as root (it runs apt-get install)"
        exit 1
    fi
    log "installing mesa-vulkan-drivers libvulkan1"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1
fi

# 2. the backports' lavapipe, through a private apt configuration
URI=""
for f in /etc/apt/sources.list.d/debian.sources; do
    [[ -f "$f" ]] || continue
    # first URI of a stanza that lists the plain "bookworm" suite
    URI="$(awk 'BEGIN{RS=""} /Suites:[^\n]*bookworm( |$|\n)/ { if (match($0, /URIs: *[^ \n]+/)) { s=substr($0, RSTART, RLENGTH); sub(/URIs: */, "", s); print s; exit } }' "$f")"
done
if [[ -z "$URI" && -f /etc/apt/sources.list ]]; then
    URI="$(awk '$1=="deb" && $3=="bookworm" {print $2; exit}' /etc/apt/sources.list)"
fi
if [[ -z "$URI" ]]; then
    log "could not find the machine's Debian source (looked in /etc/apt/sources.list.d/debian.sources and /etc/apt/sources.list)"
    exit 1
fi
KEYRING=/usr/share/keyrings/debian-archive-keyring.gpg
log "using $URI $SUITE"

WORK="$DEST/apt"
mkdir -p "$WORK/lists/partial" "$WORK/archives/partial" "$WORK/etc/sources.list.d" "$WORK/etc/preferences.d" "$DEST/pkg"
cat > "$WORK/etc/sources.list.d/backports.sources" <<SRC
Types: deb
URIs: $URI
Suites: $SUITE
Components: main
Signed-By: $KEYRING
SRC
: > "$WORK/etc/sources.list"
APT_OPTS=(-o "Dir::Etc::sourcelist=$WORK/etc/sources.list"
          -o "Dir::Etc::sourceparts=$WORK/etc/sources.list.d"
          -o "Dir::Etc::preferencesparts=$WORK/etc/preferences.d"
          -o "Dir::State::Lists=$WORK/lists"
          -o "Dir::Cache=$WORK/cache"
          -o "Dir::State::status=/var/lib/dpkg/status"
          -o "APT::Sandbox::User=root"
          -o "Debug::NoLocking=1")
mkdir -p "$WORK/cache/archives/partial"
apt-get "${APT_OPTS[@]}" update -qq
DEB="$(ls "$WORK"/mesa-vulkan-drivers_*.deb 2>/dev/null | head -n1 || true)"
if [[ -z "$DEB" ]]; then
    (cd "$WORK" && apt-get "${APT_OPTS[@]}" download "mesa-vulkan-drivers/$SUITE")
    DEB="$(ls "$WORK"/mesa-vulkan-drivers_*.deb | head -n1)"
fi
log "extracting $(basename "$DEB")"
dpkg -x "$DEB" "$DEST/pkg"

LIB="$DEST/pkg/usr/lib/$TRIPLET/libvulkan_lvp.so"
if [[ ! -f "$LIB" ]]; then
    LIB="$(find "$DEST/pkg" -name libvulkan_lvp.so | head -n1)"
fi
if [[ -z "$LIB" || ! -f "$LIB" ]]; then
    log "libvulkan_lvp.so not found in $DEB"
    exit 1
fi

# 3. the ICD file
API="1.3.0"
SHIPPED="$(find "$DEST/pkg" -name 'lvp_icd*.json' | head -n1)"
if [[ -n "$SHIPPED" ]]; then
    API="$(sed -n 's/.*"api_version": *"\([^"]*\)".*/\1/p' "$SHIPPED" | head -n1)"
fi
cat > "$ICD.tmp" <<JSON
{
    "ICD": {
        "api_version": "${API:-1.3.0}",
        "library_path": "$LIB"
    },
    "file_format_version": "1.0.0"
}
JSON
mv "$ICD.tmp" "$ICD"
log "wrote $ICD"
echo "$ICD"
