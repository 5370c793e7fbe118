"""Reading untrusted files: regular files only, at most a stated size, without blocking.

Every file flockzoo reads that a user or another program may have written (scenario files,
run folders, checkpoints, pretrained cards and weights, exported actors, `--config` files) is
read through [`read_bytes`][flockzoo._files.read_bytes], so a FIFO (which blocks `open`
forever), a device such as `/dev/zero` (which never ends), a directory or a sparse file of
many gigabytes is refused with one line naming the file, before anything is parsed.

Standard library only: every layer of the package may import it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["FileRefused", "inside", "read_bytes", "read_text"]

_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


class FileRefused(ValueError):
    """A file that is not read: not a regular file, larger than its limit, or (with
    `follow_symlinks=False`) a symbolic link. The message starts with the path."""


def _limit(limit: int, name: str | None) -> str:
    return f"{limit} bytes ({name or f'{limit / 2**20:g} MiB'})"


def read_bytes(
    path: str | os.PathLike[str],
    limit: int,
    *,
    follow_symlinks: bool = True,
    limit_name: str | None = None,
) -> bytes:
    """The contents of the regular file `path`, at most `limit` bytes.

    The file is stat-ed first (a FIFO, device, socket or directory, also behind a symlink, is
    refused before it is opened; so is a file whose size is over `limit`), opened non-blocking
    (should it have been swapped for a FIFO since) and checked again through its descriptor;
    at most `limit + 1` bytes are read, so a file that grows meanwhile is refused too.

    Args:
        path: the file.
        limit: the largest size accepted [bytes].
        follow_symlinks: False refuses a symbolic link (for files inside a run folder, which
            flockzoo writes itself and never as links).
        limit_name: the name of the limit's constant, for the message.

    Raises:
        FileNotFoundError: no such file.
        FileRefused: not a regular file, larger than `limit`, a link with
            `follow_symlinks=False`.
        OSError: the file cannot be opened or read (e.g. no permission).
    """
    source = os.fspath(path)
    info = os.stat(source, follow_symlinks=follow_symlinks)
    if stat.S_ISLNK(info.st_mode):
        raise FileRefused(f"{source}: a symbolic link, not a file flockzoo wrote; refused")
    if not stat.S_ISREG(info.st_mode):
        raise FileRefused(f"{source}: not a regular file (a directory, FIFO, socket or device)")
    if info.st_size > limit:
        raise FileRefused(
            f"{source}: {info.st_size} bytes, larger than the {_limit(limit, limit_name)} "
            "accepted for this kind of file"
        )
    flags = os.O_RDONLY | _NONBLOCK | _CLOEXEC | (0 if follow_symlinks else _NOFOLLOW)
    try:
        fd = os.open(source, flags)
    except OSError as error:
        if not follow_symlinks and os.path.islink(source):
            raise FileRefused(f"{source}: a symbolic link, not a file flockzoo wrote") from None
        raise OSError(error.errno, f"{source}: cannot open it ({error.strerror})") from None
    with os.fdopen(fd, "rb") as handle:
        if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
            raise FileRefused(f"{source}: not a regular file (it changed while being opened)")
        data = handle.read(limit + 1)
    if len(data) > limit:
        raise FileRefused(
            f"{source}: larger than the {_limit(limit, limit_name)} accepted for this kind of file"
        )
    return data


def read_text(
    path: str | os.PathLike[str],
    limit: int,
    *,
    follow_symlinks: bool = True,
    limit_name: str | None = None,
) -> str:
    """[`read_bytes`][flockzoo._files.read_bytes] decoded as UTF-8 (a leading BOM is dropped).

    Raises:
        FileRefused: as `read_bytes`, or the bytes are not UTF-8 (the message says where).
    """
    data = read_bytes(path, limit, follow_symlinks=follow_symlinks, limit_name=limit_name)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileRefused(
            f"{os.fspath(path)}: not UTF-8 text ({exc.reason} at byte {exc.start}); save it "
            "as UTF-8"
        ) from exc


def inside(folder: Path, name: object, what: str) -> Path:
    """`folder / name` when `name` is a plain relative file name that stays inside `folder`
    (no absolute path, no `..`, no link leading out); else `FileRefused` naming `what`."""
    if not isinstance(name, str) or not name or "\x00" in name:
        raise FileRefused(f"{what}: the file name {name!r} is not a non-empty string")
    relative = Path(name)
    if relative.is_absolute() or ".." in relative.parts:
        raise FileRefused(f"{what}: the file {name!r} is not inside {folder} (no absolute "
                          "paths or '..' allowed)")  # fmt: skip
    path = folder / relative
    root = folder.resolve()
    if not path.resolve().is_relative_to(root):
        raise FileRefused(f"{what}: the file {name!r} leads out of {folder} (a symbolic link)")
    return path
