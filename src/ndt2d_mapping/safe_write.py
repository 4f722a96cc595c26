"""Every output goes through one path: write a temporary file beside the target, check
it by reading it back, ask whether it may replace what is there, then fsync and rename.
A crash leaves the old file; a result that does not load, or is worse than the file it
would replace, is refused (:class:`~ndt2d_mapping.errors.WriteRefused`) and the target
is left byte for byte as it was.  No rospy.

    with checked_write("maps/x.yaml", check=load_back, refuse=keep_better) as stream:
        stream.write(text)

``check(temporary_path)`` raises if the file is not what it should be and returns
whatever ``refuse`` needs (e.g. the loaded map); ``refuse(target_path, checked)``
returns a reason to keep the existing target, or None.  Without a ``check`` the file's
extension picks one (:func:`check_by_extension`: PNG signature and header, PGM header
and size, YAML that loads under the limits of :mod:`~ndt2d_mapping.validation`, rosbag
that opens).  ``force=True`` skips ``refuse`` (never ``check``).

Temporary files are named ``.<target>.<pid>.<random>.tmp``; those of a process that no
longer runs (a save killed half way) are removed at the next write of the same target.
"""
from __future__ import annotations

import errno
import os
import struct
import tempfile
from contextlib import contextmanager
from typing import Any, Callable, Iterable, List, Optional

from .errors import WriteRefused

Check = Callable[[str], Any]
Refuse = Callable[[str, Any], Optional[str]]
AUTO = "auto"
_NAME_LIMIT = 100   # characters of the target's name kept in a temporary's name


def _temporary_prefix(path: str) -> str:
    return "." + os.path.basename(path)[:_NAME_LIMIT] + "."


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # someone else's process
        return True
    return True


def remove_stale_temporaries(path: str) -> List[str]:
    """Remove the temporaries of ``path`` left by processes that are gone (a save that
    was killed); returns the removed paths."""
    folder = os.path.dirname(os.path.abspath(path))
    prefix = _temporary_prefix(path)
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(prefix) and name.endswith(".tmp")):
            continue
        pid_text = name[len(prefix):-len(".tmp")].split(".", 1)[0]
        if not pid_text.isdigit() or _pid_alive(int(pid_text)):
            continue
        try:
            os.unlink(os.path.join(folder, name))
            removed.append(os.path.join(folder, name))
        except OSError:
            pass
    return removed


def _fsync_folder(folder: str) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def target_problem(path: str) -> Optional[str]:
    """Why ``path`` cannot be written as a regular file (None if it can): a folder that
    cannot be made, is not writable, a target that is a folder, a symbolic link or not a
    regular file.  Creates the folder and a temporary file to find out (then removes it)."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        return "cannot create the folder {}: {}".format(folder, exc.strerror or exc)
    if os.path.islink(path):
        return "{} is a symbolic link (to {}); it is not written through or replaced".format(path, os.readlink(path))
    if os.path.exists(path) and not os.path.isfile(path):
        return "{} exists and is not a regular file".format(path)
    try:
        handle, probe = tempfile.mkstemp(prefix=_temporary_prefix(path) + "{}.".format(os.getpid()), suffix=".tmp",
                                         dir=folder)
    except OSError as exc:
        return "cannot write in {}: {}".format(folder, exc.strerror or exc)
    try:
        os.write(handle, b"\0" * 4096)      # a full disk shows here, not only at the rename
        os.fsync(handle)
    except OSError as exc:
        return "cannot write in {}: {}".format(folder, exc.strerror or exc)
    finally:
        os.close(handle)
        try:
            os.unlink(probe)
        except OSError:
            pass
    return None


def fallback_path(path: str, folders: Iterable[str]) -> Optional[str]:
    """The first ``folder/<basename of path>`` of ``folders`` that can be written, or None."""
    for folder in folders:
        if not folder:
            continue
        candidate = os.path.join(folder, os.path.basename(path))
        if os.path.abspath(candidate) != os.path.abspath(path) and target_problem(candidate) is None:
            return candidate
    return None


@contextmanager
def checked_path(path: str, check: Optional[Check] = AUTO, refuse: Optional[Refuse] = None, force: bool = False):
    """A temporary path beside ``path`` to write to.  On success it is checked, may be
    refused, then fsynced and renamed over ``path`` (keeping the target's permissions,
    else rw-r--r--); on any failure it is removed and ``path`` is left as it was.  A
    symbolic link at ``path`` is never written through, only refused (or replaced with
    ``force``)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    if os.path.isdir(path):
        raise IsADirectoryError(errno.EISDIR, "is a folder", path)
    remove_stale_temporaries(path)
    handle, temporary = tempfile.mkstemp(prefix=_temporary_prefix(path) + "{}.".format(os.getpid()), suffix=".tmp",
                                         dir=folder)
    os.close(handle)
    try:
        try:   # mkstemp makes the file private (0600)
            os.chmod(temporary, os.lstat(path).st_mode & 0o777 if os.path.isfile(path) and not os.path.islink(path)
                     else 0o644)
        except OSError:
            os.chmod(temporary, 0o644)
        yield temporary
        if check == AUTO:
            check = check_by_extension(path)
        checked = None
        if check is not None:
            try:
                checked = check(temporary)
            except WriteRefused:
                raise
            except Exception as exc:   # noqa: BLE001 - whatever the reader says, the file is not written
                raise WriteRefused("{}: not written: the new file does not read back: {}".format(path, exc)) from None
        if not force:
            if os.path.islink(path):
                raise WriteRefused("{}: not replaced: it is a symbolic link (to {}); remove it or force".format(
                    path, os.readlink(path)))
            reason = refuse(path, checked) if refuse is not None and os.path.lexists(path) else None
            if reason:
                raise WriteRefused("{}: not replaced: {}".format(path, reason))
        with open(temporary, "rb+") as stream:
            os.fsync(stream.fileno())
        os.replace(temporary, path)
        _fsync_folder(folder)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        raise


@contextmanager
def checked_write(path: str, mode: str = "w", check: Optional[Check] = AUTO, refuse: Optional[Refuse] = None,
                  force: bool = False):
    """A stream to a temporary file beside ``path`` (see :func:`checked_path`)."""
    with checked_path(path, check, refuse, force) as temporary:
        with open(temporary, mode) as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())


def write_checked(path: str, data, check: Optional[Check] = AUTO, refuse: Optional[Refuse] = None,
                  force: bool = False) -> int:
    """Write ``data`` (str or bytes) to ``path`` through :func:`checked_path`; returns its size."""
    raw = data.encode() if isinstance(data, str) else bytes(data)
    with checked_write(path, "wb", check, refuse, force) as stream:
        stream.write(raw)
    return len(raw)


# ------------------------------------------------------------------ checks by file type
def check_png(path: str):
    """(width, height) of a PNG file; raises ValueError unless it has the signature, an
    IHDR chunk with a positive size and ends with IEND."""
    with open(path, "rb") as stream:
        head = stream.read(24)
        stream.seek(max(0, os.path.getsize(path) - 12))
        tail = stream.read(12)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError("not a PNG image")
    width, height = struct.unpack(">II", head[16:24])
    if not width or not height or tail[4:8] != b"IEND":
        raise ValueError("a PNG image without pixels or cut off")
    return width, height


def check_pgm(path: str):
    """(width, height) of a binary PGM (P5, 8 bit) whose size matches its header."""
    with open(path, "rb") as stream:
        head = stream.read(512)
    tokens, position, index = [], 0, 0
    while len(tokens) < 4 and index < len(head):
        if head[index:index + 1] == b"#":
            index = head.find(b"\n", index)
            if index < 0:
                break
        elif head[index:index + 1].isspace():
            index += 1
            continue
        else:
            end = index
            while end < len(head) and not head[end:end + 1].isspace():
                end += 1
            tokens.append(head[index:end])
            index = end
            position = end + 1
            continue
        index += 1
    if len(tokens) < 4 or tokens[0] != b"P5" or tokens[3] != b"255":
        raise ValueError("not an 8-bit binary PGM image")
    width, height = int(tokens[1]), int(tokens[2])
    if width <= 0 or height <= 0 or os.path.getsize(path) != position + width * height:
        raise ValueError("the PGM image's size does not match its header ({} x {})".format(width, height))
    return width, height


def check_yaml(path: str):
    from .validation import safe_yaml_load

    return safe_yaml_load(path)


def check_bag(path: str):
    """Number of messages of a rosbag (needs the ROS Python packages)."""
    import rosbag

    with rosbag.Bag(path, "r") as bag:
        return bag.get_message_count()


def check_by_extension(path: str) -> Optional[Check]:
    """The check for ``path``'s kind of file, by its extension (None: unknown kind)."""
    extension = os.path.splitext(path)[1].lower()
    return {".png": check_png, ".pgm": check_pgm, ".yaml": check_yaml, ".yml": check_yaml,
            ".bag": check_bag}.get(extension)
