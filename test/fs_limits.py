"""Small real file systems for tests: a tiny tmpfs that fills up, a read-only bind mount.

Both need root (mount); a test that asks for one is skipped where it cannot be made. Not a
test module itself.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


def _run(*args: str) -> bool:
    return subprocess.run(list(args), capture_output=True, check=False).returncode == 0


@contextlib.contextmanager
def tiny_filesystem(path: Path, size_kib: int) -> Iterator[Path]:
    """A tmpfs of ``size_kib`` KiB mounted at ``path`` (created), unmounted afterwards."""
    if os.geteuid() != 0 or not shutil.which('mount'):
        pytest.skip('a small real file system needs root (mount)')
    path.mkdir(parents=True, exist_ok=True)
    if not _run('mount', '-t', 'tmpfs', '-o', f'size={size_kib}k', 'tmpfs', str(path)):
        pytest.skip('cannot mount a tmpfs here')
    try:
        yield path
    finally:
        _run('umount', '-l', str(path))


def fill(path: Path, leave_bytes: int = 0) -> None:
    """Fill the file system of the folder ``path`` up to ``leave_bytes`` free."""
    with open(path / 'filler', 'wb') as fh:
        with contextlib.suppress(OSError):
            while True:
                free = os.statvfs(path).f_bavail * os.statvfs(path).f_frsize
                if free <= leave_bytes:
                    break
                fh.write(b'\0' * min(4096, max(free - leave_bytes, 1)))
                fh.flush()


@contextlib.contextmanager
def read_only_folder(path: Path) -> Iterator[Path]:
    """``path`` (created) bind-mounted read-only onto itself, unmounted afterwards."""
    if os.geteuid() != 0 or not shutil.which('mount'):
        pytest.skip('a read-only mount needs root (mount)')
    path.mkdir(parents=True, exist_ok=True)
    if not (_run('mount', '--bind', str(path), str(path))
            and _run('mount', '-o', 'remount,ro,bind', str(path))):
        _run('umount', '-l', str(path))
        pytest.skip('cannot bind-mount read-only here')
    try:
        yield path
    finally:
        _run('umount', '-l', str(path))
