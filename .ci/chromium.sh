#!/usr/bin/env bash
# Install Debian's Chromium and its WebDriver for the browser tests of `carma view`.
#
#   bash .ci/chromium.sh      # no-op when /usr/bin/chromium and /usr/bin/chromedriver exist
#
# The tests drive this system browser through chromedriver; nothing downloads a browser
# build of its own (selenium is given the driver's path, so Selenium Manager never runs).
set -euo pipefail

log() { echo "chromium.sh: $*" >&2; }

if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" != 0 ]; then
    log "not root: install Debian's chromium and chromium-driver by hand (the browser tests skip without them)"
    exit 0
fi
log "installing chromium and chromium-driver from Debian"
export DEBIAN_FRONTEND=noninteractive
apt-get update >&2
apt-get install -y --no-install-recommends chromium chromium-driver fonts-dejavu-core >&2
