"""pytest runs the venv-side tests; tests/freecad/ runs under freecadcmd (see scripts/test.sh)."""
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(REPO, "examples")
collect_ignore = ["freecad"]
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
if REPO not in sys.path:
    sys.path.insert(0, REPO)
