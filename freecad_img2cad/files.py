"""Atomic file writes shared by both halves: a file is either complete or untouched."""

import contextlib
import os
import tempfile


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside `path`; on success it replaces `path`, on error it vanishes.

    The temporary file gets an ordinary file's mode (mkstemp makes it private).
    """
    directory = os.path.dirname(os.path.abspath(path))
    suffix = "." + os.path.basename(path).split(".", 1)[-1] if "." in os.path.basename(path) else ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=".img2cad-", suffix=suffix, dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path, text):
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
