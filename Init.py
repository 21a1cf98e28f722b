# Img2CAD start-up (GUI and freecadcmd). FreeCAD runs this file with exec: no __file__,
# FreeCAD already in the namespace. Registers strings only, so start-up stays cheap.

FreeCAD.addImportType("Img2CAD program (*.img2cad.json)", "freecad_img2cad.importer")
FreeCAD.addExportType("Img2CAD program (*.img2cad.json)", "freecad_img2cad.importer")
FreeCAD.__unit_test__ += ["freecad_img2cad.selftest"]
