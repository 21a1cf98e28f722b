# Img2CAD start-up (GUI and freecadcmd). FreeCAD runs this file with exec: no __file__,
# FreeCAD already in the namespace. Registers file types and a document observer; both
# modules import nothing heavy, so start-up stays cheap.

FreeCAD.addImportType("Img2CAD program (*.img2cad.json)", "freecad_img2cad.importer")
FreeCAD.addExportType("Img2CAD program (*.img2cad.json)", "freecad_img2cad.importer")
FreeCAD.__unit_test__ += ["freecad_img2cad.selftest"]

import freecad_img2cad.importer as img2cad_importer
import freecad_img2cad.watcher as img2cad_watcher

# chair.img2cad.json on the command line or in FreeCAD.loadFile goes by its last suffix,
# "json": take that entry over (see importer.py). FEM registers it first when this add-on sits
# in the user's Mod folder; InitGui.py tries again for a system-wide install.
img2cad_importer.claim_json_suffix()
# Names the failing part and cells after a recompute; keeps copies when their first instance goes.
img2cad_watcher.watch()
del img2cad_importer, img2cad_watcher
