"""Read a file a user named: only a regular file, only up to a size, only UTF-8 text.

A path on the command line can be anything: a FIFO (``open`` blocks until a writer comes,
forever), ``/dev/zero`` (``read`` fills memory), a directory, or a binary file. Every reader
of a user's file (``--config``, a bag's ``metadata.yaml``, an MCAP file) opens it through
:func:`open_regular`, which opens without blocking and refuses whatever is not a regular
file, in one message naming the path and what it is.

This module imports nothing of the package, so every layer can use it; the caller passes
its own error class.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable

#: ``--config`` and other params files, bytes (config/teleop.yaml is about 10 kB).
MAX_PARAMS_BYTES = 1 << 20
#: A bag's metadata.yaml, bytes (rosbag2 writes a few kB per topic and file).
MAX_METADATA_BYTES = 16 << 20

_KINDS = ((stat.S_ISDIR, 'a directory'), (stat.S_ISFIFO, 'a FIFO (named pipe)'),
          (stat.S_ISCHR, 'a character device'), (stat.S_ISBLK, 'a block device'),
          (stat.S_ISSOCK, 'a socket'))


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return 'not a regular file'


def open_regular(path: str | os.PathLike[str], *, error: Callable[[str], Exception],
                 what: str) -> tuple[int, int]:
    """Open ``path`` read-only without blocking; refuse anything but a regular file.

    :param error: the caller's error class (called with the message).
    :param what: what the file should be, for the message (``'a ROS 2 params YAML file'``).
    :return: ``(fd, size in bytes)``; the caller closes ``fd``.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_NOCTTY', 0))
    except FileNotFoundError:
        raise error(f'{path}: no such file') from None
    except OSError as exc:
        raise error(f'{path}: cannot open it ({exc.strerror or exc})') from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f'{path}: cannot read it: {_kind(st.st_mode)}, not a regular file; '
                        f'expected {what}')
        # A regular file never blocks; clear O_NONBLOCK for the ordinary reads that follow.
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd, st.st_size


def read_user_text(path: str | os.PathLike[str], *, max_bytes: int,
                   error: Callable[[str], Exception], what: str) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``.

    :raises: ``error(message)`` for a missing file, a FIFO, a device, a directory, a file
        over ``max_bytes`` (also one that grows while read) or bytes that are not UTF-8.
    """
    fd, size = open_regular(path, error=error, what=what)
    try:
        if size > max_bytes:
            raise error(f'{path}: {size} bytes; expected {what} of at most {max_bytes} bytes')
        chunks: list[bytes] = []
        total = 0
        while total <= max_bytes:
            b = os.read(fd, min(1 << 16, max_bytes + 1 - total))
            if not b:
                break
            chunks.append(b)
            total += len(b)
        if total > max_bytes:
            raise error(f'{path}: more than {max_bytes} bytes; expected {what} of at most '
                        f'{max_bytes} bytes')
    except OSError as exc:
        raise error(f'{path}: cannot read it ({exc.strerror or exc})') from None
    finally:
        os.close(fd)
    data = b''.join(chunks)
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise error(f'{path}: byte {exc.start} is not UTF-8 text (a binary file?); expected '
                    f'{what}') from None
