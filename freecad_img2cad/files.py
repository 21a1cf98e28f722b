"""File handling shared by both halves: reading a file a user named without trusting it, checking
that an output already on disk is what its name claims, and atomic writes (a file is either
complete or untouched).

The reading rule, for every path a user or a client names: a regular file only (no folder,
FIFO, device or socket), at most a given size, opened non-blocking (a FIFO or a device never
blocks the reader) and read within a deadline. Anything else raises UnreadableFile naming the
file and the reason.
"""

import contextlib
import os
import stat
import tempfile
import time
import zipfile

READ_SECONDS = 30.0  # a regular file this size arrives in milliseconds; slower is a stuck mount
CHUNK_BYTES = 1 << 20
STEP_MAGIC = b"ISO-10303-21"
MAX_OUTPUT_BYTES = 1 << 30  # an FCStd or STEP checked for --resume: larger is not one of ours

_KINDS = ((stat.S_ISDIR, "is a folder, not a file"), (stat.S_ISFIFO, "is a named pipe (FIFO), not a regular file"),
          (stat.S_ISCHR, "is a device, not a regular file"), (stat.S_ISBLK, "is a device, not a regular file"),
          (stat.S_ISSOCK, "is a socket, not a regular file"))


class UnreadableFile(OSError):
    """A user-named file that is not read; `reason` says why (missing, a folder, a FIFO, too big…)."""

    def __init__(self, path, reason):
        self.reason = reason
        super().__init__("%s: %s" % (path, reason))


@contextlib.contextmanager
def open_user_file(path, limit):
    """A binary file object for the regular file at `path` of at most `limit` bytes.

    Checked with stat before opening (a device is never opened) and with fstat after (the path
    cannot be swapped in between); O_NONBLOCK keeps the open itself from waiting."""
    try:
        _check_kind(path, os.stat(path), limit)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
    except ValueError:  # a NUL byte in the name
        raise UnreadableFile(repr(path), "the name contains a NUL byte") from None
    except OSError as e:
        if isinstance(e, UnreadableFile):
            raise
        raise UnreadableFile(path, "cannot read (%s)" % (e.strerror or e)) from None
    with os.fdopen(fd, "rb") as f:
        _check_kind(path, os.fstat(fd), limit)
        yield f


def check_user_file(path, limit):
    """Raise UnreadableFile unless read_user_file would read `path` (for a clear error early)."""
    with open_user_file(path, limit):
        pass


def read_user_file(path, limit, seconds=READ_SECONDS):
    """The bytes of the regular file at `path` (see open_user_file), read within `seconds`."""
    with open_user_file(path, limit) as f:
        deadline = time.monotonic() + seconds
        chunks, size = [], 0
        while True:
            try:
                chunk = f.read(min(CHUNK_BYTES, limit + 1 - size))
            except OSError as e:
                raise UnreadableFile(path, "cannot read (%s)" % (e.strerror or e)) from None
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)
            size += len(chunk)
            if size > limit:  # it grew, or it lies about its size (/proc)
                raise UnreadableFile(path, "is larger than the limit of %d bytes" % limit)
            if time.monotonic() > deadline:
                raise UnreadableFile(path, "could not be read within %g s" % seconds)


def _check_kind(path, info, limit):
    for is_kind, reason in _KINDS:
        if is_kind(info.st_mode):
            raise UnreadableFile(path, reason)
    if not stat.S_ISREG(info.st_mode):
        raise UnreadableFile(path, "is not a regular file")
    if info.st_size > limit:
        raise UnreadableFile(path, "is %d bytes, the limit is %d" % (info.st_size, limit))


# ----------------------------------------------------------------------------- outputs on disk


def is_fcstd(path):
    """True if `path` is a regular file holding a FreeCAD document (a zip with Document.xml)."""
    try:
        with open_user_file(path, MAX_OUTPUT_BYTES) as f, zipfile.ZipFile(f) as archive:
            return "Document.xml" in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def is_step(path):
    """True if `path` is a regular file that starts like a STEP file."""
    try:
        with open_user_file(path, MAX_OUTPUT_BYTES) as f:
            return f.read(len(STEP_MAGIC)) == STEP_MAGIC
    except OSError:
        return False


# ----------------------------------------------------------------------------- atomic writes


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
