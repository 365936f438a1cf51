#!/usr/bin/env bash
# Installs Debian's chromium + chromium-driver for the console's browser test, when possible.
set -u
# the tests drive /usr/bin/chromium (Debian's): another chromium on PATH would leave them skipped
[ -x /usr/bin/chromium ] && exit 0
[ "$(id -u)" = 0 ] || { echo "not root: cannot apt-get install chromium"; exit 1; }
command -v apt-get >/dev/null 2>&1 || exit 1
export DEBIAN_FRONTEND=noninteractive
timeout 600 apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 \
  || { timeout 300 apt-get update -q >/dev/null 2>&1 && timeout 600 apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; }
[ -x /usr/bin/chromium ]
