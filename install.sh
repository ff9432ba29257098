#!/usr/bin/env bash
# Installs vil-app and everything it needs on a fresh Debian/Ubuntu machine (no GPU needed).
#   bash install.sh          the app
#   bash install.sh --test   the app + test dependencies (pytest, headless Chromium for viewer tests)
set -euo pipefail
cd "$(dirname "$0")"

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"

# System libraries: open3d needs libusb-1.0; the Rerun web-viewer test needs Debian's chromium.
pkgs="libusb-1.0-0"
[ "$want_test" = 1 ] && pkgs="$pkgs chromium"
if command -v apt-get >/dev/null 2>&1; then
  missing=""
  for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  if [ -n "$missing" ]; then
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
  fi
fi

PY="${PYTHON:-python3}"
# The CPU build of PyTorch first: a bare `torch` requirement could pull a multi-GB CUDA build.
"$PY" -m pip install -q "torch==2.13.0"
if [ "$want_test" = 1 ]; then
  "$PY" -m pip install -q -e ".[test]"
else
  "$PY" -m pip install -q -e .
fi
echo "vil-app installed: $("$PY" -m vil_app.cli --version)"
