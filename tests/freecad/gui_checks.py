"""The one check of the GUI test scripts (gui_smoke.py, gui_edits.py, gui_panel.py): print what
held, or stop the script's run with the message of what did not."""


class GuiCheckFailed(AssertionError):
    pass


def check(condition, message):
    if not condition:
        raise GuiCheckFailed(message)
    print("ok:", message, flush=True)
