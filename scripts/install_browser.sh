#!/usr/bin/env bash
# Headless Chromium and its driver from the Debian packages, for tests/test_browser.py (run as root; CI runs it).
# Does nothing when both are already installed; fails loudly when they cannot be installed.
set -euo pipefail
if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq chromium chromium-driver >/dev/null
command -v chromium >/dev/null && command -v chromedriver >/dev/null
