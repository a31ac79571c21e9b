#!/usr/bin/env bash
# Installs what tests/test_viewer.py needs: Debian's chromium (with apt, as root, if it is missing)
# and the viewer's npm packages, pinned by package-lock.json, into viewer/node_modules (gitignored).
set -euo pipefail
cd "$(dirname "$0")"
if ! command -v "${CHROMIUM:-chromium}" >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "viewer: installing Debian's chromium" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "viewer: chromium not found: install Debian's chromium (apt-get install chromium) or set CHROMIUM=PATH" >&2
    exit 1
  fi
fi
command -v npm >/dev/null || { echo "viewer: npm not found: install node 18+ and npm" >&2; exit 1; }
npm ci --no-audit --no-fund --ignore-scripts --loglevel=error
touch node_modules/.installed
