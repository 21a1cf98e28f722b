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


def server_status(timeout):
    """(health reply or None, text): the server the workbench would use, or why none answers
    (no server recorded, a recorded one gone, the configured address silent) and what
    Predict will do about it."""
    values = settings()
    address = values["ServerAddress"]
    try:
        if address:
            where = "The server set in the Img2CAD preferences (%s)" % address
            connection, _ = client.connect(address, values["TokenFile"] or None, timeout=timeout)
        else:
            found = client.discovered_server()
            if found is None:
                return None, "No Img2CAD server is running (none is recorded in %s). %s" % (
                    client.runtime_dir(), _what_predict_does(values))
            where = "The server recorded in %s (at %s)" % (client.runtime_dir(), found[0])
            connection = client.Client.from_token_file(found[0], found[1], timeout)
        with connection:
            return connection.call("health", timeout=timeout), "Server at %s: running" % connection.address
    except (client.ConnectionFailed, client.ServerError, ValueError) as e:
        then = "Start it, or clear the address to let Predict start one." if address else _what_predict_does(values)
        return None, "%s does not answer (%s). %s" % (where, e, then)


def _what_predict_does(values):
    if values["PythonExecutable"]:
        return "Predict starts one with %s." % values["PythonExecutable"]
    return ("Set the Python of the Img2CAD venv in Edit > Preferences > Img2CAD so that Predict can start one, "
            "or start one yourself with `img2cad serve`.")
