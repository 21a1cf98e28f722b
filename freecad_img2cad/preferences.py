"""The Img2CAD preferences (Edit > Preferences > Img2CAD) and how the workbench reaches the
inference server with them: the server address and token file (blank: the server recorded
in the runtime folder), the Python interpreter of the Img2CAD venv that starts a server
(never FreeCAD's own executable), and optional model weights for that server.
"""

import os

import FreeCAD

from . import client, resources

PATH = "User parameter:BaseApp/Preferences/Mod/Img2CAD"
UI_FILE = os.path.join(os.path.dirname(resources.ICON_DIR), "preferences.ui")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = ("ServerAddress", "TokenFile", "PythonExecutable", "StructureModel", "AssemblerModel")


def default_python():
    """The venv of this checkout (the README's set-up creates it), if there is one."""
    path = os.path.join(REPO, ".venv", "bin", "python")
    return path if os.path.exists(path) else ""


def settings():
    params = FreeCAD.ParamGet(PATH)
    values = {key: params.GetString(key, "").strip() for key in KEYS}
    values["PythonExecutable"] = values["PythonExecutable"] or default_python()
    return values


def server_options(values):
    options = []
    if values["StructureModel"]:
        options += ["--structure-model", values["StructureModel"]]
    if values["AssemblerModel"]:
        options += ["--assembler-model", values["AssemblerModel"]]
    return options


def connect(start=True, timeout=client.CONNECT_TIMEOUT):
    """(Client, started process or None) for the configured server; with `start`, a server is
    started with the configured interpreter when none answers."""
    values = settings()
    return client.connect(values["ServerAddress"] or None, values["TokenFile"] or None,
                          python=values["PythonExecutable"] if start else None,
                          options=server_options(values), timeout=timeout)
