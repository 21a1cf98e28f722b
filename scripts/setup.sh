#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian 12 machine: FreeCAD and Xvfb from apt,
# the inference venv (.venv) with pinned packages, and the workbench link into FreeCAD's Mod folder.
# Idempotent: a second run only checks.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

apt_packages=(freecad-python3 xvfb libegl1 libegl-mesa0 libgl1-mesa-dri)
missing=()
for p in "${apt_packages[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]} from apt" >&2
  sudo_cmd=""; [ "$(id -u)" -eq 0 ] || sudo_cmd=sudo
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

stamp=.venv/.img2cad-installed
want=$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: creating .venv with the pinned packages" >&2
  python3 -m venv .venv
  .venv/bin/pip install -q --upgrade pip >/dev/null
  .venv/bin/pip install -q -r requirements.lock
  .venv/bin/pip install -q --no-deps -e .
  echo "$want" > "$stamp"
fi

# Link the add-on into the user's FreeCAD Mod folder (Debian 0.20.2: XDG data dir).
mod_dir="${FREECAD_USER_HOME:-${XDG_DATA_HOME:-$HOME/.local/share}/FreeCAD}/Mod"
[ -n "${FREECAD_USER_HOME:-}" ] && mod_dir="$FREECAD_USER_HOME/Mod"
mkdir -p "$mod_dir"
ln -sfn "$root" "$mod_dir/Img2CAD"
echo "setup: ready (.venv/bin/img2cad, workbench linked at $mod_dir/Img2CAD)" >&2
