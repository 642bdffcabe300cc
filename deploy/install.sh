#!/usr/bin/env bash
# Install DPS into ./.venv (created if missing) on a Debian machine with Python >= 3.11.
#   bash deploy/install.sh            # the system + the Debian packages `dps demo` needs (espeak-ng, chrony)
#   bash deploy/install.sh test       # the same + test tools + Debian's chromium for the browser tests
set -euo pipefail
cd "$(dirname "$0")/.."
extra="${1:-}"
PY="${PYTHON:-python3}"

"$PY" - <<'PYEOF' || { echo "DPS needs Python >= 3.11 (found $("$PY" --version 2>&1))"; exit 1; }
import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)
PYEOF

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else echo "need root for: $*"; return 1; fi; }
apt_install() {
  [ $# -eq 0 ] && return 0
  echo "installing Debian packages: $*"
  as_root apt-get update -qq
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

need=()
"$PY" -c "import ensurepip, venv" 2>/dev/null || need+=("python3-venv")
# The demo simulates the whole site: espeak-ng renders the talkers' voices for the acoustic agent and chronyd is
# the site's NTP server. Both are small Debian packages; without them the demo would lack an agent or clock sync.
{ command -v chronyd >/dev/null || [ -x /usr/sbin/chronyd ]; } || need+=(chrony)
command -v espeak-ng >/dev/null || need+=(espeak-ng)
if [ "$extra" = "test" ]; then
  command -v chromium >/dev/null || need+=(chromium)
fi
if ! apt_install "${need[@]}"; then
  echo "WARNING: could not install ${need[*]}: 'dps demo' will say which agent cannot run without them"
  [ "$extra" = "test" ] && exit 1
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if [ "$extra" = "test" ]; then
  .venv/bin/python -m pip install -q -e ".[test]"
else
  .venv/bin/python -m pip install -q -e .
fi
echo "DPS installed in $(pwd)/.venv (run: .venv/bin/dps --help)"
