#!/usr/bin/env bash
# GUI smoke test: the real FreeCAD GUI under Xvfb opens examples/chair.img2cad.json from its
# command line and runs tests/freecad/gui_smoke.py.
# Passes only if FreeCAD exits 0 within the time limit AND the script's result file says ok
# (FreeCAD's exit code alone proves nothing). Uses $FREECAD_USER_HOME when set (scripts/test.sh
# links the checkout there as Mod/Img2CAD), else a scratch one with that link.
# Then tests/freecad/gui_edits.py imports each example and edits its cells (screenshots in edits/).
# Then, when the shipped weights exist, tests/freecad/gui_panel.py drives the Image to CAD panel.
# Keeps the screenshots when IMG2CAD_SMOKE_OUT names a folder (the panel's in its panel/).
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
export IMG2CAD_REPO="$root" QTWEBENGINE_DISABLE_SANDBOX=1
# The panel test starts its own inference server; its token and discovery files stay in here.
export IMG2CAD_RUNTIME_DIR="$scratch/run"

# run_gui NAME SCRIPT OUT LIMIT [FILE...]: FreeCAD opens the FILEs, then runs SCRIPT as a macro;
# passes if it exits 0 within LIMIT seconds and OUT/result.json says ok.
run_gui() {
  local name=$1 script=$2 out=$3 limit=$4
  shift 4
  mkdir -p "$out"
  rm -f "$out/result.json"
  IMG2CAD_SMOKE_OUT="$out" timeout -k 10 "$limit" xvfb-run -a -s "-screen 0 1600x1000x24" \
    freecad "$@" "$script" >"$scratch/$name.log" 2>&1
  local rc=$?
  grep '^ok:\|result:' "$scratch/$name.log"
  if [ "$rc" -eq 0 ] && grep -q '"ok": true' "$out/result.json" 2>/dev/null; then
    echo "$name: passed"
    return 0
  fi
  [ "$rc" -eq 124 ] && echo "$name: FreeCAD did not finish within $limit s" >&2
  echo "$name: FAILED (exit code $rc); last lines of the FreeCAD log:" >&2
  tail -n 40 "$scratch/$name.log" >&2
  return 1
}

status=0
# the chair program on the command line: FreeCAD must open it with the Img2CAD importer
run_gui "gui smoke" "$root/tests/freecad/gui_smoke.py" "$IMG2CAD_SMOKE_OUT" "$limit" \
  "$root/examples/chair.img2cad.json" || status=1
# each example imported and edited through its spreadsheet cells, contacts and symmetry checked
run_gui "gui edits" "$root/tests/freecad/gui_edits.py" "$IMG2CAD_SMOKE_OUT/edits" "${IMG2CAD_EDITS_TIMEOUT:-120}" || status=1
# The Image to CAD panel needs the shipped model weights (stage 1 and the chair assembler).
weights="$root/inference/img2cad/weights"
if [ -f "$weights/structure-builtin.safetensors" ] && [ -f "$weights/assembler-chair.safetensors" ]; then
  # model loading and stage-2 sampling on two busy cores take minutes
  run_gui "gui panel" "$root/tests/freecad/gui_panel.py" "$IMG2CAD_SMOKE_OUT/panel" "${IMG2CAD_PANEL_TIMEOUT:-480}" || status=1
else
  echo "gui panel: SKIPPED (no shipped weights in $weights)"
fi
exit $status
