"""Options of `img2cad serve`, `predict` and `convert`. Light on purpose: img2cad.cli imports
this for every command, and the work (numpy, opencv, the models) is imported only when one
of these three runs."""

import argparse
import functools
import math

from freecad_img2cad import program

from . import service

CATEGORIES = ("auto",) + program.CATEGORIES
# One sample per photo. Each more costs about two thirds of stage 2's time again, and on 30
# val chairs the most typical of 4 samples was no closer (Chamfer 0.294 vs 0.285 for one
# sample) at 3.2 times the time; a photo whose sample does not build gets a new draw
# (pipeline.RESAMPLES), so one sample loses no photos either.
DEFAULT_CANDIDATES = 1
# The models' tensors are small: a second thread gains little on an idle machine and costs
# several times its share when the cores are busy (measured: 0.8 s vs 6 s per chair sample).
DEFAULT_THREADS = 1


def add_parsers(sub):
    """The three subcommands, registered on the top-level parser by img2cad.cli."""
    s = sub.add_parser("serve", help="the inference server on a loopback socket (JSON-RPC lines)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=port_number, default=0, help="TCP port (default 0: any free port)")
    s.add_argument("--unix", metavar="PATH", help="listen on this Unix socket instead of TCP (an existing socket "
                                                  "nobody listens on is replaced, anything else is refused)")
    s.add_argument("--allow-remote", action="store_true",
                   help="accept peers that are not on this machine (the token and the data travel unencrypted)")
    s.add_argument("--queue", type=positive_int, default=service.DEFAULT_QUEUE,
                   help="requests that may wait (default %(default)s)")
    s.add_argument("--time-limit", type=positive_seconds, default=service.DEFAULT_TIME_LIMIT,
                   help="seconds per request (default %(default)g)")
    s.add_argument("--structure-model", metavar="PATH", help="stage-1 weights (default: the shipped ones)")
    s.add_argument("--assembler-model", metavar="PATH", help="stage-2 weights: a folder holding assembler-<category>.json and .safetensors "
                   "for each category, or one weights file (its own category only); default: the shipped ones")
    s.add_argument("--lazy", action="store_true", help="load the models on the first request, not at start")
    s.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                   help="torch threads for the models (default %(default)s)")
    s.set_defaults(run=_serve)
    for name, run, help_text in (("predict", _predict, "photos -> DIR/<stem>.img2cad.json, .stl, .step"),
                                 ("convert", _convert, "photos -> DIR/<stem>.FCStd, .step, .img2cad.json via FreeCADCmd")):
        p = sub.add_parser(name, help=help_text)
        p.add_argument("images", nargs="+", metavar="IMAGE")
        p.add_argument("--category", default="auto", choices=CATEGORIES)
        p.add_argument("--out", required=True, metavar="DIR")
        p.add_argument("--candidates", type=int, default=DEFAULT_CANDIDATES,
                       help="programs to sample; the most typical one that builds is written (default %(default)s)")
        p.add_argument("--steps", type=int, default=32, help="stage-2 sampling steps")
        p.add_argument("--no-guidance", action="store_true", help="turn symmetry guidance off")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--fit", default="fast", choices=("off", "fast", "full"),
                       help="fit each candidate's camera and attributes to the photo's object mask and keep the best "
                            "(default %(default)s; off: stage 1's order, unchecked)")
        p.add_argument("--retrieved", type=int, default=None,
                       help="nearest library programs added to the candidates (default: the server's, "
                            "img2cad.pipeline.Options; 0: none)")
        p.add_argument("--known-dimension", metavar="TEXT", help='real size, e.g. "seat height 450 mm"')
        p.add_argument("--server", metavar="ADDRESS", help="server address (default: the running one, else start one)")
        p.add_argument("--token-file", metavar="PATH", help="token file of --server")
        if name == "convert":
            p.add_argument("--freecadcmd", default=None, help="FreeCADCmd executable (default: on PATH)")
            p.add_argument("--timeout", type=float, default=300.0, help="seconds for the FreeCADCmd run")
        p.set_defaults(run=run)



def port_number(text):
    """A TCP port for argparse: 0 (any free one) to 65535."""
    value = _parsed(int, text, "an integer")
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError("%s is not a TCP port (0 to 65535; 0: any free port)" % text)
    return value


def positive_int(text):
    """A count of at least 1 for argparse (--queue 0 would make the queue unbounded)."""
    value = _parsed(int, text, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1, got %s" % text)
    return value


def positive_seconds(text):
    """A finite number of seconds above 0 (nan and inf are refused: they would disable or break the limit)."""
    value = _parsed(float, text, "a number of seconds")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError("must be a finite number of seconds above 0, got %s" % text)
    return value


def _parsed(kind, text, expected):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError("expected %s, got %r" % (expected, text)) from None


def _run(name, args):
    from . import commands

    return getattr(commands, name)(args)


_serve = functools.partial(_run, "serve")
_predict = functools.partial(_run, "predict")
_convert = functools.partial(_run, "convert")
