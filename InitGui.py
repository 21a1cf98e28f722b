# Img2CAD workbench registration. FreeCAD runs this file with exec: no __file__, FreeCAD and
# FreeCADGui already in the namespace, and names defined at the top of this file are not
# visible inside the class, so the class body and every method import what they need.


class Img2CADWorkbench(Workbench):
    """Photo of furniture -> editable PartDesign model; the commands live in freecad_img2cad.commands."""

    MenuText = "Img2CAD"
    ToolTip = "Build editable parametric furniture models from Img2CAD programs"
    from freecad_img2cad.resources import icon as _icon
    Icon = _icon("img2cad")
    del _icon

    def Initialize(self):
        import FreeCADGui
        from freecad_img2cad import commands, resources

        commands.register()
        FreeCADGui.addIconPath(resources.ICON_DIR)
        self.appendToolbar("Img2CAD", list(commands.COMMANDS))
        self.appendMenu("Img2CAD", list(commands.COMMANDS))

    def Activated(self):
        pass

    def Deactivated(self):
        pass

    def GetClassName(self):
        return "Gui::PythonWorkbench"


FreeCADGui.addWorkbench(Img2CADWorkbench())
