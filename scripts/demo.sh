#!/usr/bin/env bash
# The README's main job (for now): the example programs -> CadQuery STL, STEP and a picture,
# and FreeCAD PartDesign models (FCStd + STEP) built by FreeCADCmd.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
out=${1:-out/examples}
.venv/bin/img2cad build examples/*.img2cad.json --out "$out/cadquery" --formats stl,step,png
.venv/bin/img2cad fcstd examples/*.img2cad.json --out "$out/freecad"
echo "demo: results in $out/cadquery (STL, STEP, PNG) and $out/freecad (FCStd, STEP)" >&2
