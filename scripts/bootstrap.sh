#!/usr/bin/env bash
# Idempotent setup: system packages (apt-get, only when missing), then .venv with the
# pinned Python dependencies. Re-running does nothing when everything is in place.
set -euo pipefail
cd "$(dirname "$0")/.."

want_apt=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1)
if [[ "${1:-}" == "--test" ]]; then
  want_apt+=(chromium)
fi
missing=()
for p in "${want_apt[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "bootstrap: installing system packages: ${missing[*]}"
  SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
stamp=.venv/.bunraku-installed
hash=$(cat pyproject.toml | sha256sum | cut -c1-16)
if [[ ! -x .venv/bin/python ]]; then
  "$PY" -m venv .venv
fi
if [[ ! -f $stamp || "$(cat $stamp)" != "$hash" ]]; then
  echo "bootstrap: installing Python dependencies into .venv"
  .venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev]" 2>&1 | grep -v "is ignored" || true
  .venv/bin/python -c "import bunraku, torch, moderngl" 
  echo "$hash" > $stamp
fi
