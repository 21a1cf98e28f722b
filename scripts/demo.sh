#!/usr/bin/env bash
# The README's main job: the example photos -> FreeCAD PartDesign models (FCStd, STEP, the
# predicted program) and a picture of each photo beside the model drawn over it, through the
# inference server (started for the run) and FreeCADCmd; then the example programs -> CadQuery
# STL, STEP and a picture, and FreeCAD models built by FreeCADCmd.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
out=${1:-out/examples}
photos=(examples/images/chair.jpg examples/images/table.jpg examples/images/cabinet.jpg)
.venv/bin/img2cad convert "${photos[@]}" --out "$out/photos"
.venv/bin/img2cad build examples/*.img2cad.json --out "$out/cadquery" --formats stl,step,png
.venv/bin/img2cad fcstd examples/*.img2cad.json --out "$out/freecad"
echo "demo: photos -> $out/photos (<stem>.FCStd, .step, .img2cad.json, .overlay.png: photo | model over it," \
     "report.csv); programs -> $out/cadquery (STL, STEP, PNG) and $out/freecad (FCStd, STEP)" >&2
