"""`img2cad data generate` at scale: shards (one folder, concurrent-safe locks), the style mixes and
the training style set, cluttered views, and Ray (`--ray ADDRESS` against a local head)."""

import hashlib
import importlib.util
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from cli_runner import assert_same_data, run_cli
from freecad_img2cad import program
from img2cad.data import commands, dataset, photo, sample

TINY = ("--views", "1", "--size", "64")


def run(*argv):
    return run_cli(["data", "generate", *argv])


def files(root):
    """{id/name: bytes} of every file of every sample folder."""
    out = {}
    for folder in os.listdir(root):
        if os.path.isdir(os.path.join(root, folder)) and not folder.startswith("."):
            for name in os.listdir(os.path.join(root, folder)):
                with open(os.path.join(root, folder, name), "rb") as f:
                    out[folder + "/" + name] = f.read()
    return out


def assert_same_samples(a, b):
    """The same sample folders with the same contents (cli_runner.assert_same_data)."""
    assert_same_data(a, b, files(a), files(b))


def manifest(root):
    with open(os.path.join(root, dataset.MANIFEST_FILE)) as f:
        return json.load(f)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """One unsharded run: the reference for shards and for Ray."""
    root = str(tmp_path_factory.mktemp("whole"))
    assert run("--category", "table", "-n", "3", "--seed", "3", "--out", root, *TINY) == 0
    return root


def test_two_shards_in_one_folder_make_the_dataset_of_one_run(whole, tmp_path, capsys):
    root = str(tmp_path / "sharded")
    assert run("--category", "table", "-n", "3", "--seed", "3", "--out", root, "--shard", "2/2", *TINY) == 0
    assert "shard 2/2: 1 table samples (1 made now); 2 of 3 samples of the dataset are still to be made" \
        in capsys.readouterr().out
    assert not os.path.exists(os.path.join(root, dataset.MANIFEST_FILE))  # samples 0 and 2 are missing
    assert sorted(n for n in os.listdir(root) if not n.startswith(".") and n != dataset.CONFIG_FILE) == \
        [dataset.sample_id("table", 3, 1)]
    assert run("--category", "table", "-n", "3", "--seed", "3", "--out", root, "--shard", "1/2", *TINY) == 0
    assert "shard 1/2: all 3 table samples (2 made now)" in capsys.readouterr().out  # the last shard writes it
    assert_same_samples(whole, root)
    assert manifest(root) == manifest(whole)
    assert not [n for n in os.listdir(root) if n.startswith(".")]  # no lock, no temp folder left


def test_shard_locks_refuse_only_overlapping_runs(tmp_path):
    root = str(tmp_path)
    with commands._Lock(root, (1, 2)):  # indices 0, 2, 4, …
        for shard in ((2, 2), (2, 4)):  # 1, 3, 5, … and 1, 5, 9, …
            with commands._Lock(root, shard):
                pass
        for shard in ((1, 1), (3, 4), (1, 3)):
            with pytest.raises(dataset.DatasetError, match="another generator \\(pid %d\\)" % os.getpid()) as e:
                commands._Lock(root, shard).__enter__()
            assert e.value.path.endswith(".generate-1of2.lock")
    assert os.listdir(root) == []
    # a temp folder of another shard's sample may be a live run's: only this shard's (and junk) go
    for name in ("%stable-s0-000001-%d-ab" % (sample.TEMP_PREFIX, os.getpid()),
                 "%stable-s0-000002-%d-cd" % (sample.TEMP_PREFIX, os.getpid()), sample.TEMP_PREFIX + "junk"):
        os.mkdir(os.path.join(root, name))
    commands._remove_stale_temps(root, "table", 0, (1, 2))
    assert os.listdir(root) == ["%stable-s0-000001-%d-ab" % (sample.TEMP_PREFIX, os.getpid())]


@pytest.mark.parametrize("shard", ["0/2", "3/2", "2", "a/b", "1/0", "-1/2", ""])
def test_bad_shards_are_refused(tmp_path, capsys, shard):
    assert run("--category", "chair", "-n", "2", "--out", str(tmp_path / "x"), "--shard=" + shard) == 2
    assert "--shard must be I/N with 1 <= I <= N" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x")


def test_more_cluttered_views_than_views_are_refused(tmp_path, capsys):
    assert run("--category", "chair", "-n", "2", "--out", str(tmp_path / "x"), "--views", "1", "--cluttered", "2") == 2
    assert "--cluttered must be from 0 to --views (1), got 2" in capsys.readouterr().err


# Recorded with the code before --mix existed: the default mix must draw exactly these.
BEFORE_STYLES = {  # sample.draw_program(c, sample.object_seed(c, 7, i))[0], i = 0 … 11
    "chair": "office bench office office bench armchair dining club office armchair armchair bench",
    "table": "coffee dining dining dining pedestal dining pedestal pedestal coffee coffee trestle pedestal",
    "storagefurniture": "open_shelving open_shelving cabinet bookcase nightstand wardrobe wardrobe wardrobe "
                        "bookcase sideboard sideboard cabinet",
}
BEFORE_PROGRAMS = {  # sha1 of program.dumps of object 0 of seed 5
    "chair": "e030f4208b1917aced9762b832b0deaa0c1804b3", "table": "95a4d87ddbe068cc094a3468b86ab2428571bd3d",
    "storagefurniture": "b20b8211f10e9b00bb7dd4093841ede3c03af852",
}


@pytest.mark.parametrize("category", sorted(BEFORE_STYLES))
def test_the_default_mix_draws_what_was_drawn_before(category):
    styles = [sample.draw_program(category, sample.object_seed(category, 7, i))[0] for i in range(12)]
    assert " ".join(styles) == BEFORE_STYLES[category]
    assert styles == [sample.draw_program(category, sample.object_seed(category, 7, i), "default", "all")[0]
                      for i in range(12)]
    prog = sample.draw_program(category, sample.object_seed(category, 5, 0))[1]
    assert hashlib.sha1(program.dumps(prog).encode("utf-8")).hexdigest() == BEFORE_PROGRAMS[category]
    module = sample.MODULES[category]
    assert all(list(table) == list(module.STYLES) for table in module.MIXES.values())  # every style, in order


@pytest.mark.parametrize("category", sorted(BEFORE_STYLES))
def test_training_styles_never_draw_a_held_out_style(category):
    held_out = set(dataset.HELDOUT_STYLES[category])
    for mix in sample.MIXES:
        drawn = [sample.draw_program(category, seed, mix, "training")[0] for seed in range(40)]
        assert not held_out & set(drawn), mix
    assert held_out & {sample.draw_program(category, seed, "home")[0] for seed in range(40)}  # "all" does draw them
    assert set(sample.style_weights(category, "home", "training")) == set(sample.MODULES[category].STYLES) - held_out
    with pytest.raises(ValueError, match="unknown style mix 'office'"):
        sample.style_weights(category, "office")


def test_the_home_mix_leans_to_the_common_styles():
    top = {c: max(sample.style_weights(c, "home"), key=sample.style_weights(c, "home").get) for c in BEFORE_STYLES}
    assert top == {"chair": "dining", "table": "dining", "storagefurniture": "bookcase"}


def test_mix_styles_and_cluttered_views_are_settings_of_the_dataset(tmp_path, capsys):
    root = str(tmp_path / "home")
    argv = ("--category", "chair", "-n", "1", "--seed", "2", "--out", root, "--views", "2", "--size", "64")
    assert run(*argv, "--mix", "home", "--styles", "training", "--cluttered", "1") == 0
    with open(os.path.join(root, dataset.CONFIG_FILE)) as f:
        settings = json.load(f)
    assert (settings["mix"], settings["styles"], settings["cluttered"]) == ("home", "training", 1)
    record = dataset.records(root)[0]
    assert record.look(1)["background"] in photo.CLUTTERED and record.camera(1)["view"] == "arbitrary"
    assert manifest(root)["samples"][0]["style"] not in dataset.HELDOUT_STYLES["chair"]
    capsys.readouterr()
    assert run(*argv, "--styles", "training", "--cluttered", "1") == 1
    assert "mix='home', not 'default'" in capsys.readouterr().err
    # a dataset.json from before these settings existed means the defaults, and still resumes
    old = str(tmp_path / "old")
    shutil.copytree(root, old)
    settings.update(mix="default", styles="all", cluttered=0)
    with open(os.path.join(old, dataset.CONFIG_FILE), "w") as f:
        json.dump({k: v for k, v in settings.items() if k not in dataset.SETTING_DEFAULTS}, f)
    assert run("--category", "chair", "-n", "1", "--seed", "2", "--out", old, "--views", "2", "--size", "64") == 0
    assert "(0 made now)" in capsys.readouterr().out


# ----------------------------------------------------------------------------- Ray


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head():
    """A one-CPU Ray head of its own (ports, temp folder, auth token), stopped by its process group
    at the end (never `ray stop`, which would stop every Ray cluster of this user)."""
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S="0",
               RAY_USAGE_STATS_ENABLED="0")
    port = free_port()
    head = subprocess.Popen(
        [os.path.join(os.path.dirname(sys.executable), "ray"), "start", "--head", "--block", "--num-cpus", "1",
         "--port", str(port), "--node-ip-address", "127.0.0.1", "--include-dashboard", "false",
         "--dashboard-port", str(free_port()), "--dashboard-agent-listen-port", str(free_port()),
         "--object-store-memory", "80000000", "--temp-dir", temp,
         "--disable-usage-stats"],
        env=env, stdout=subprocess.DEVNULL, stderr=open(os.path.join(temp, "head.log"), "w"), start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while head.poll() is None and time.monotonic() < deadline:  # up once its GCS port answers
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.3)
        assert head.poll() is None, open(os.path.join(temp, "head.log")).read()[-2000:]
        yield "127.0.0.1:%d" % port, env
    finally:
        for stop in (signal.SIGTERM, signal.SIGKILL):  # `ray start --block` stops its processes on SIGTERM
            try:
                os.killpg(head.pid, stop)
                head.wait(timeout=30)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="ray is not installed (scripts/setup.sh installs it from requirements.lock)")
def test_ray_makes_the_same_dataset_as_local_workers(whole, ray_head, tmp_path):
    address, env = ray_head
    root = str(tmp_path / "ray")
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "data", "generate", "--category", "table", "-n", "3",
                           "--seed", "3", "--out", root, "--shard", "1/1", "--ray", address, *TINY],
                          env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "3 table samples (3 made now)" in done.stdout and "3/3" in done.stderr  # the progress line
    assert_same_samples(whole, root)
    assert manifest(root) == manifest(whole)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="ray is not installed (scripts/setup.sh installs it from requirements.lock)")
def test_ray_computes_the_same_features_as_this_process(whole, ray_head, tmp_path):
    address, env = ray_head
    here, there = str(tmp_path / "here"), str(tmp_path / "there")
    shutil.copytree(whole, here)
    shutil.copytree(whole, there)
    assert run_cli(["data", "features", "--data", here]) == 0
    done = subprocess.run([sys.executable, "-m", "img2cad.cli", "data", "features", "--data", there, "--ray", address],
                          env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0 and "(3 made now)" in done.stdout, done.stderr[-2000:]
    for record in dataset.records(here):
        a = os.path.join(here, record.id, "view_00.features.npz")
        with np.load(a) as x, np.load(a.replace(here, there)) as y:
            assert sorted(x.files) == sorted(y.files) and all(np.array_equal(x[k], y[k]) for k in x.files)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="ray is not installed (scripts/setup.sh installs it from requirements.lock)")
def test_a_ray_address_where_nothing_answers_fails_fast(tmp_path, capsys):
    argv = ("--category", "chair", "-n", "1", "--views", "0", "--out", str(tmp_path / "x"))
    assert run(*argv, "--ray", " ") == 2
    assert "--ray needs the address" in capsys.readouterr().err
    assert run(*argv, "--ray", "127.0.0.1:%d" % free_port()) == 1
    assert "no Ray cluster to join (nothing answers there" in capsys.readouterr().err
