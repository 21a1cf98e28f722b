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

# The fuzz suite (tests/test_fuzz_*.py): a bounded run in CI, a long run on request:
#   HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest -q tests/test_fuzz_*.py
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=5000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def feature_data(tmp_path_factory):
    """ROOT/data/{chair,table}: two tiny datasets (8 objects each) with their feature cache of the
    frozen encoder; two train chairs and one train table are of a held-out style. Shared by the
    tests of both stages on the cached features; each writes its runs elsewhere under ROOT."""
    import torch
    from cli_runner import generate_dataset, mark_heldout, run_cli

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("features")
    for category in ("chair", "table"):
        folder = generate_dataset(str(root / "data" / category), category, 8, seed=3)
        assert run_cli(["data", "features", "--data", folder]) == 0
    mark_heldout(str(root / "data" / "chair"), 2)
    mark_heldout(str(root / "data" / "table"), 1)
    return root
