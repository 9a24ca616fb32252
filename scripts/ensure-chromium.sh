#!/usr/bin/env bash
# Install Debian's chromium (headless browser tests: report.html, the rig dashboard) if it is
# missing. Called by `make test`; needs root or passwordless sudo. Prints one line either way.
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
    echo "chromium: $(command -v chromium)"
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
        echo "chromium: missing and not root; the browser tests will skip (install Debian's chromium)" >&2
        exit 0
    fi
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "chromium: missing and no apt-get; the browser tests will skip (install chromium)" >&2
    exit 0
fi
echo "chromium: installing Debian's chromium package"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
echo "chromium: $(command -v chromium)"
