#!/usr/bin/env bash
# Installs the system libraries the Python wheels need, only when they are missing.
# open3d's wheel links against libusb-1.0 (libusb-1.0.so.0), which slim images lack.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
echo "setup: installing libusb-1.0-0 (needed by open3d)" >&2
if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO="sudo"; else
  echo "setup: libusb-1.0-0 is missing and neither root nor sudo is available." >&2
  echo "       Install it yourself: apt-get install -y libusb-1.0-0" >&2
  exit 1
fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
