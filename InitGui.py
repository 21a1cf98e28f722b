# Img2CAD workbench registration. FreeCAD runs this file with exec: no __file__, FreeCAD and
# FreeCADGui already in the namespace, and names defined at the top of this file are not
# visible inside the class, so the class body and every method import what they need.

from freecad_img2cad import importer as img2cad_importer, resources as img2cad_resources

# At start-up, not on activation: the preference page's preferences-img2cad.svg lives here too.
FreeCADGui.addIconPath(img2cad_resources.ICON_DIR)
# Every Init.py has run by now: if this add-on's ran before FEM's (a system-wide install),
# *.json is FEM's still, so claim it here (see importer.py).
img2cad_importer.claim_json_suffix()


class Img2CADWorkbench(Workbench):
    """Photo of furniture -> editable PartDesign model; the commands live in freecad_img2cad.commands."""

    MenuText = "Img2CAD"
    ToolTip = "Build editable parametric furniture models from photos and Img2CAD programs"
    from freecad_img2cad.resources import icon as _icon
    Icon = _icon("img2cad")
    del _icon

    def Initialize(self):
        from freecad_img2cad import commands

        from freecad_img2cad import preferences

        commands.register()
        self.appendToolbar("Img2CAD", commands.TOOLBAR)
        self.appendMenu("Img2CAD", commands.MENU)
        FreeCADGui.addPreferencePage(preferences.UI_FILE, "Img2CAD")


FreeCADGui.addWorkbench(Img2CADWorkbench())
