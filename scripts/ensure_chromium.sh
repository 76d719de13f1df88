#!/usr/bin/env bash
# Makes sure a headless Chromium exists for the HTML report test; prints its path.
# Idempotent and quick when one is installed: it looks first, installs Debian's `chromium`
# only when none is found (root or sudo needed), and exits 1 saying why when it cannot.
set -uo pipefail

find_chromium() {
  for c in "${MMBENCH_CHROMIUM:-}" chromium chromium-browser google-chrome; do
    [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 && { command -v "$c"; return 0; }
  done
  return 1
}

if p=$(find_chromium); then echo "$p"; exit 0; fi
command -v apt-get >/dev/null 2>&1 || { echo "no chromium and no apt-get to install it" >&2; exit 1; }
SUDO=""
if [ "$(id -u)" != 0 ]; then
  command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null || {
    echo "no chromium, and installing it needs root (or password-less sudo)" >&2; exit 1; }
  SUDO="sudo -n"
fi
echo "ensure_chromium: installing Debian's chromium (apt-get)" >&2
$SUDO apt-get update -qq >/dev/null 2>&1 || { echo "apt-get update failed" >&2; exit 1; }
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends chromium \
  >/dev/null 2>&1 || { echo "apt-get install chromium failed" >&2; exit 1; }
if p=$(find_chromium); then echo "$p"; exit 0; fi
echo "chromium installed but not found on PATH" >&2
exit 1
