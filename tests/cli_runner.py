"""Running `img2cad` subcommands in-process from tests (imported by the test files; not a test)."""

from img2cad import cli


def run_cli(argv):
    """The exit code of `img2cad ARGV…`, run in this process so tests see its output via capsys."""
    args = cli.parser().parse_args(argv)
    return args.run(args)


def generate_dataset(root, category, n, seed=0, views=1, size=64):
    """A tiny procedural dataset at `root` (asserts the command succeeded); returns `root`."""
    assert run_cli(["data", "generate", "--category", category, "-n", str(n), "--out", root, "--seed", str(seed),
                    "--views", str(views), "--size", str(size)]) == 0
    return root
