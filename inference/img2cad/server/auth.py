"""Who may talk to the server: a fresh random token in a file only the user can read, checked
on every request, and loopback peers only unless remote ones are explicitly allowed."""

import hmac
import ipaddress
import json
import os
import re
import secrets

from freecad_img2cad import client, files

TOKEN_BYTES = 32


def create_token_file(name, directory=None):
    """Write a fresh token to DIRECTORY/NAME (mode 0600, never readable by others, not even
    for a moment); returns (token, path). The folder defaults to the per-user runtime folder."""
    directory = directory or client.runtime_dir()
    path = os.path.join(directory, name)
    token = secrets.token_hex(TOKEN_BYTES)
    tmp = path + ".%d.tmp" % os.getpid()
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    os.replace(tmp, path)
    return token, path


def token_matches(expected, given):
    """Constant-time comparison; anything that is not a string never matches."""
    return isinstance(given, str) and hmac.compare_digest(expected.encode("utf-8"), given.encode("utf-8", "replace"))


# A "token" member in the start of a line, found without parsing it: a complete JSON string
# without escapes (tokens are hex), so an unfinished line can be checked for the token.
TOKEN_MEMBER = re.compile(rb'"token"\s*:\s*"([^"\\]{1,256})"')


def proves_token(expected, start):
    """True when the bytes `start` (the beginning of a request line) carry the right token.
    Knowing the token is what counts, so a match anywhere in them proves it."""
    return any(token_matches(expected, found.decode("utf-8", "replace"))
               for found in TOKEN_MEMBER.findall(start))


def is_loopback(host):
    try:
        return ipaddress.ip_address(host.split("%", 1)[0]).is_loopback
    except ValueError:
        return host == "localhost"


def check_bind_host(host, allow_remote):
    """ValueError unless `host` is a loopback address or remote peers were explicitly allowed."""
    if not is_loopback(host) and not allow_remote:
        raise ValueError("--host %s is not a loopback address; the server would be reachable from other "
                         "machines. Pass --allow-remote to do that on purpose." % host)


def remote_warning(host):
    """What to tell the user who binds a non-loopback address, or None for a loopback one."""
    if is_loopback(host):
        return None
    return ("warning: listening on %s: any machine that can reach this port can connect, and the token and "
            "every request and reply cross the network unencrypted; use this only on a trusted network, or keep "
            "the server on 127.0.0.1 and reach it through an SSH tunnel" % host)


def write_server_file(address, token_file):
    """Record the running server in the runtime folder so clients can find it (mode 0600)."""
    path = os.path.join(client.runtime_dir(), client.SERVER_FILE)
    with files.atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump({"address": address, "token_file": token_file, "pid": os.getpid()}, f)
        os.chmod(tmp, 0o600)
    os.chmod(path, 0o600)
    return path
