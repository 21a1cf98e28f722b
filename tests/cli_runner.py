"""Running `img2cad` subcommands in-process from tests (imported by the test files; not a test)."""

import os

import numpy as np

from img2cad import cli
from img2cad.data import dataset


def run_cli(argv):
    """The exit code of `img2cad ARGV…`, run in this process so tests see its output via capsys."""
    args = cli.parser().parse_args(argv)
    return args.run(args)


def generate_dataset(root, category, n, seed=0, views=1, size=64):
    """A tiny procedural dataset at `root` (asserts the command succeeded); returns `root`."""
    assert run_cli(["data", "generate", "--category", category, "-n", str(n), "--out", root, "--seed", str(seed),
                    "--views", str(views), "--size", str(size)]) == 0
    return root


def mark_heldout(root, count):
    """Give the first `count` train samples of a dataset a held-out style in its manifest."""
    path = root + "/" + dataset.MANIFEST_FILE
    manifest = dataset.read_json(path)
    train_samples = [s for s in manifest["samples"] if s["split"] == "train"]
    for s in train_samples[:count]:
        s["style"] = dataset.HELDOUT_STYLES[s["category"]][0]
    for s in train_samples[count:]:
        if s["style"] in dataset.HELDOUT_STYLES[s["category"]]:
            s["style"] = "kept"
    dataset.write_json(path, manifest)


def assert_same_data(root_a, root_b, files_a, files_b):
    """Two datasets' files ({path relative to its root: bytes}) agree: the same paths, the same
    programs, texts and JSON, the same arrays (renders may differ in the last bit between processes)."""
    assert sorted(files_a) == sorted(files_b)
    for name in files_a:
        if name.endswith((".json", ".txt")):
            assert files_a[name] == files_b[name], name
        elif name.endswith(".npz"):
            with np.load(os.path.join(root_a, name)) as x, np.load(os.path.join(root_b, name)) as y:
                assert all(np.array_equal(x[k], y[k]) for k in x.files), name
