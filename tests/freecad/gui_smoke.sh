#!/usr/bin/env bash
# GUI smoke test: the real FreeCAD GUI under Xvfb runs tests/freecad/gui_smoke.py.
# Passes only if FreeCAD exits 0 within the time limit AND the script's result file says ok
# (FreeCAD's exit code alone proves nothing). Uses $FREECAD_USER_HOME when set (scripts/test.sh
# links the checkout there as Mod/Img2CAD), else a scratch one with that link.
# Keeps the screenshot when IMG2CAD_SMOKE_OUT names a folder.
set -uo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
limit=${IMG2CAD_SMOKE_TIMEOUT:-180}
scratch=$(mktemp -d /tmp/img2cad-gui-XXXXXX)
trap 'rm -rf "$scratch"' EXIT

if [ -z "${FREECAD_USER_HOME:-}" ]; then
  export FREECAD_USER_HOME="$scratch/home"
  mkdir -p "$FREECAD_USER_HOME/Mod"
  ln -s "$root" "$FREECAD_USER_HOME/Mod/Img2CAD"
fi
export IMG2CAD_SMOKE_OUT="${IMG2CAD_SMOKE_OUT:-$scratch/out}"
mkdir -p "$IMG2CAD_SMOKE_OUT"
rm -f "$IMG2CAD_SMOKE_OUT/result.json"
export IMG2CAD_REPO="$root" QTWEBENGINE_DISABLE_SANDBOX=1

timeout -k 10 "$limit" xvfb-run -a -s "-screen 0 1600x1000x24" \
  freecad "$root/tests/freecad/gui_smoke.py" >"$scratch/log" 2>&1
rc=$?
grep '^ok:\|^smoke result:' "$scratch/log"
if [ "$rc" -eq 0 ] && grep -q '"ok": true' "$IMG2CAD_SMOKE_OUT/result.json" 2>/dev/null; then
  echo "gui smoke: passed"
  exit 0
fi
[ "$rc" -eq 124 ] && echo "gui smoke: FreeCAD did not finish within $limit s" >&2
echo "gui smoke: FAILED (exit code $rc); last lines of the FreeCAD log:" >&2
tail -n 40 "$scratch/log" >&2
exit 1
