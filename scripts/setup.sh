#!/usr/bin/env bash
# Set up everything OscId needs, from a machine with only Python and pip:
# a virtual environment in .venv with the project and all extras (torch pinned
# to its CPU build by constraints.txt), and, where this is Debian/Ubuntu as
# root, the OSMesa library for headless MuJoCo rendering.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -c constraints.txt -e ".[all]"
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6) >/dev/null 2>&1 \
      || echo "setup: could not install libosmesa6; rendering (and the env checker tests) will fail" >&2
  fi
fi
