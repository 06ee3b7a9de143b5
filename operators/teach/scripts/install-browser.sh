#!/bin/sh
# Installs the headless browser that `tests/browser.rs` drives: Debian's Chromium and its
# WebDriver (chromedriver). Idempotent: does nothing when both are already installed.
# Needs root (CI runs it as root); run it as `sh operators/teach/scripts/install-browser.sh`.
set -eu

if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
    echo "chromium and chromedriver are already installed"
    exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "install-browser.sh: needs root to apt-get install chromium chromium-driver" >&2
    exit 1
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update
apt-get install -y --no-install-recommends chromium chromium-driver
/usr/bin/chromedriver --version
