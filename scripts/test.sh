#!/usr/bin/env bash
# The README's test command: installs what is missing, then runs every test:
#   1. venv-side tests (pytest, tests/)
#   2. FreeCAD-side tests under freecadcmd (tests/freecad/test_img2cad_*.py)
#   3. the GUI smoke test under Xvfb
set -uo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh || exit 1

export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 QTWEBENGINE_DISABLE_SANDBOX=1
# An isolated FreeCAD user directory with this checkout as its only add-on.
FREECAD_USER_HOME=$(mktemp -d /tmp/img2cad-fc-XXXXXX)
export FREECAD_USER_HOME
mkdir -p "$FREECAD_USER_HOME/Mod"
ln -s "$root" "$FREECAD_USER_HOME/Mod/Img2CAD"
trap 'rm -rf "$FREECAD_USER_HOME"' EXIT

failed=()
echo "== venv tests (pytest)"
.venv/bin/python -m pytest -q tests "$@" || failed+=("pytest")
echo "== FreeCAD tests (freecadcmd -t freecad_img2cad.selftest)"
# FreeCAD draws recompute progress bars into the same stream as the test report: strip them.
freecadcmd -t freecad_img2cad.selftest 2>&1 | sed -E 's/[[:space:]]*\([0-9]+ %\)//g' || failed+=("freecadcmd")
echo "== GUI smoke test (xvfb-run freecad)"
bash tests/freecad/gui_smoke.sh || failed+=("gui")

if [ ${#failed[@]} -gt 0 ]; then
  echo "FAILED: ${failed[*]}" >&2
  exit 1
fi
echo "all tests passed"
