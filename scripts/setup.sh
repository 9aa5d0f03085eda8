#!/usr/bin/env bash
# Set up everything OscId needs, from a machine with only Python and pip:
# a virtual environment in .venv with the project and all extras (torch pinned
# to its CPU build by constraints.txt), and, where this is Debian/Ubuntu as
# root, the OSMesa library for headless MuJoCo rendering.
#
# pip runs only when the install is not current: .venv/.oscid-setup holds the
# hash of pyproject.toml and constraints.txt it was made from (the project is
# installed editable, so a code change needs no reinstall). OSCID_SETUP=force
# reinstalls anyway.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.oscid-setup
want="$(.venv/bin/python -c 'import hashlib; print(hashlib.sha256(b"".join(open(f, "rb").read() for f in ("pyproject.toml", "constraints.txt"))).hexdigest())')"
if [ "${OSCID_SETUP:-}" = force ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -c constraints.txt -e ".[all]"
  echo "$want" > "$stamp"
fi
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6) >/dev/null 2>&1 \
      || echo "setup: could not install libosmesa6; rendering (and the env checker tests) will fail" >&2
  fi
fi
