"""Outputs never destroy inputs: checks made before anything is written or deleted, and the
one way a file output is written.

* :func:`check_output_path` refuses an output that is one of the inputs, lies inside an
  input, holds an input, or lies inside any rosbag2 directory (``train BAG --out
  BAG/metadata.yaml`` would otherwise replace the recording's metadata with a model), after
  resolving symlinks and ``..``;
* :func:`check_output_file` adds what a file output needs: not a directory, not a hard link
  to an input, a name the file system takes with the suffixes the writer adds, and an existing
  file only of the output's own kind (a segmentation CSV, a PNG, ...);
* :func:`atomic_file` writes a file output under a temporary name in the same folder,
  flushes it and renames it only when whole; on any failure the temporary file is removed,
  the output (if it existed) is as it was, and an OSError becomes one :class:`OutputError`
  line (:func:`os_error_reason`: permission, read-only, disk full, name too long);
* :func:`remove_bag` deletes a rosbag2 directory only when it holds nothing but its
  ``metadata.yaml`` and its storage files (an ``--overwrite`` aimed at the wrong folder deletes
  nothing);
* :func:`check_leftover_partial` refuses to start a recording over an unfinished one (a
  ``<out>.partial/`` left by a killed writer holds data that can still be recovered).
"""
from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO

from cf_recognition.errors import DatasetError, OutputError

#: longest name of one file or folder on the file systems this runs on (bytes)
NAME_MAX = 255
#: files of an input folder looked at for hard links (a bag holds a few)
_MAX_LINK_SCAN = 10_000
#: what atomic_file adds to a name for its temporary file: '.' + name + '.' + 8 + '.tmp'
TMP_NAME_EXTRA = len('.') + len('.xxxxxxxx') + len('.tmp')

#: files a rosbag2 directory may hold besides metadata.yaml (storage files and SQLite's
#: journal/WAL companions)
_STORAGE_SUFFIXES = ('.mcap', '.db3', '.db3-wal', '.db3-shm', '.db3-journal', '.mcap.zstd',
                     '.db3.zstd')
#: the file of zeros a bag being written keeps (bagio.BagWriter): room for its end
SPACE_RESERVE = '.space_reserve'


def _resolved(path: str | Path) -> Path:
    return Path(os.path.abspath(os.path.realpath(path)))


def enclosing_bag(path: str | Path) -> Path | None:
    """The rosbag2 directory ``path`` is or lies in (a folder with a metadata.yaml), or None."""
    p = _resolved(path)
    for folder in (p, *p.parents):
        if folder.is_dir() and (folder / 'metadata.yaml').is_file():
            return folder
    return None


def check_output_path(out: str | Path, inputs: Iterable[str | Path], what: str = '--out'
                      ) -> None:
    """DatasetError when ``out`` (symlinks and ``..`` resolved) equals an input, lies inside
    an input, holds an input, or lies inside a bag."""
    target = _resolved(out)
    for source in inputs:
        src = _resolved(source)
        if target == src:
            raise DatasetError(f'{what} {out} is also an input ({source}): writing it would '
                               'destroy the input; choose another output')
        if src in target.parents:
            raise DatasetError(f'{what} {out} lies inside the input {source}: writing it '
                               'would change the input; choose an output outside it')
        if target in src.parents:
            raise DatasetError(f'{what} {out} holds the input {source}: replacing it would '
                               'destroy the input; choose an output that does not hold it')
    bag = enclosing_bag(target.parent) if not target.is_dir() else enclosing_bag(target)
    if bag is not None and bag != target:
        raise DatasetError(f'{what} {out} lies inside the rosbag2 recording {bag}: writing '
                           'there would damage it; choose an output outside it')


def bag_files(path: str | Path) -> list[Path] | None:
    """The files of the rosbag2 directory ``path`` (metadata.yaml and its storage files), or
    None when ``path`` is not a directory holding only those (a sub-folder or any other file
    means it is not, or no longer only, a bag)."""
    folder = Path(path)
    if folder.is_symlink() or not folder.is_dir() or not (folder / 'metadata.yaml').is_file():
        return None
    files = []
    for entry in folder.iterdir():
        if entry.is_symlink() or not entry.is_file():
            return None
        if entry.name not in ('metadata.yaml', SPACE_RESERVE) \
                and not entry.name.endswith(_STORAGE_SUFFIXES):
            return None
        files.append(entry)
    return files


def remove_bag(path: str | Path, option: str = '--overwrite') -> None:
    """Delete the rosbag2 directory ``path`` file by file; DatasetError (nothing deleted) when
    it holds anything but a bag's files."""
    files = bag_files(path)
    if files is None:
        raise DatasetError(f'{path} exists and is not a rosbag2 recording (or holds other files '
                           f'too): {option} replaces only a rosbag2 directory; choose another '
                           'output or remove it yourself')
    for entry in files:
        entry.unlink()
    Path(path).rmdir()


def check_replaceable(path: str | Path, overwrite: bool, option: str = '--overwrite') -> None:
    """Before a long run: DatasetError when the bag ``path`` exists and ``overwrite`` is off,
    or when ``overwrite`` could not replace it (a file, or a folder that is not only a bag)."""
    p = Path(path)
    if not os.path.lexists(p):
        return
    if not overwrite:
        raise DatasetError(f'{p} exists: choose another output, or pass {option} to replace '
                           'a rosbag2 recording')
    if bag_files(p) is None:
        raise DatasetError(f'{p} exists and is not a rosbag2 recording (or holds other files '
                           f'too): {option} replaces only a rosbag2 directory; choose another '
                           'output or remove it yourself')


def _partial_files(root: Path, bag_name: str) -> list[Path] | None:
    """The files of an unfinished recording ``root/bag_name/`` (storage files, maybe a
    metadata.yaml), or None when ``root`` holds anything else."""
    entries = list(root.iterdir())
    if len(entries) != 1 or entries[0].name != bag_name or entries[0].is_symlink() \
            or not entries[0].is_dir():
        return None
    files = []
    for entry in entries[0].iterdir():
        if entry.is_symlink() or not entry.is_file() or not (
                entry.name in ('metadata.yaml', SPACE_RESERVE)
                or entry.name.endswith(_STORAGE_SUFFIXES)):
            return None
        files.append(entry)
    return files


def check_leftover_partial(partial_root: str | Path, bag_name: str, overwrite: bool = False,
                           option: str = '--overwrite') -> bool:
    """Deal with an unfinished recording ``<out>.partial/`` in the way of a new one.

    It is what a killed writer leaves: a bag without its final metadata, still recoverable, so
    it is never deleted silently. Without ``overwrite``: DatasetError naming the recovery
    (``cf-recognition reindex``) and ``option``. With it, it is deleted when it holds only
    that recording's files (returns True: the caller says so). An empty leftover folder
    (nothing was ever written) is removed either way.
    """
    root = Path(partial_root)
    if not os.path.lexists(root):
        return False
    if root.is_dir() and not root.is_symlink() and not any(root.iterdir()):
        root.rmdir()
        return False
    files = _partial_files(root, bag_name) if root.is_dir() and not root.is_symlink() else None
    if overwrite and files is not None:
        for entry in files:
            entry.unlink()
        (root / bag_name).rmdir()
        root.rmdir()
        return True
    if files is None:
        raise DatasetError(f'{root} exists and holds more than an unfinished recording: move '
                           'or delete it yourself, then run again')
    raise DatasetError(
        f'{root} holds an unfinished recording (its writer was stopped before closing it): '
        f'recover it with `cf-recognition reindex {root}`, or pass {option} to '
        'discard it')


# ------------------------------------------------------------------------------ file outputs

def os_error_reason(err: OSError) -> str:
    """A few words saying why a write failed (the errno a user can act on)."""
    reasons = {errno.EACCES: 'permission denied', errno.EPERM: 'permission denied',
               errno.EROFS: 'the file system is read-only', errno.ENOSPC: 'the disk is full',
               errno.EDQUOT: 'the disk quota is exhausted',
               errno.ENAMETOOLONG: 'the name is too long',
               errno.ENOENT: 'its folder does not exist',
               errno.ENOTDIR: 'a part of its path is not a folder',
               errno.EISDIR: 'it is a directory'}
    return reasons.get(err.errno, ' '.join(str(err.strerror or err).split()))


def check_name_length(path: str | Path, what: str, extra: int = TMP_NAME_EXTRA) -> None:
    """OutputError when the last part of ``path``, with the ``extra`` bytes the writer adds
    (a temporary or ``.partial`` suffix), is longer than the file system takes."""
    name = Path(path).name
    size = len(os.fsencode(name))
    if size + extra > NAME_MAX:
        raise OutputError(f'{what} {path}: the name is too long ({size} bytes, and the writer '
                          f'adds {extra} for its temporary name; at most {NAME_MAX - extra}): '
                          'choose a shorter name')


def _inodes(inputs: Iterable[str | Path]) -> dict[tuple[int, int], str]:
    """(device, inode) -> input, of every input file and of the files in input folders."""
    found: dict[tuple[int, int], str] = {}
    for source in inputs:
        try:
            st = os.stat(source)
        except (OSError, ValueError):
            continue
        if stat.S_ISDIR(st.st_mode):
            seen = 0
            for dirpath, _dirs, names in os.walk(source):
                for name in names:
                    seen += 1
                    if seen > _MAX_LINK_SCAN:
                        break
                    with contextlib.suppress(OSError):
                        inner = os.stat(os.path.join(dirpath, name))
                        found[(inner.st_dev, inner.st_ino)] = str(source)
        else:
            found[(st.st_dev, st.st_ino)] = str(source)
    return found


def check_output_file(out: str | Path, inputs: Iterable[str | Path], what: str,
                      kind: Callable[[Path], bool] | None = None, kind_name: str = '',
                      extra: int = TMP_NAME_EXTRA) -> Path:
    """Before any work: refuse a file output that would destroy an input or another file.

    ``out`` may not be a directory, be an input or a hard link to one, lie in or hold an
    input or lie in a rosbag2 recording (:func:`check_output_path`), or have a name too long
    with the writer's ``extra`` bytes. An existing file is replaced only when it is empty or
    ``kind(path)`` says it is of the output's kind (``kind_name``: what that is, for the
    message); without ``kind`` none is replaced. Its folder must exist. OutputError (or
    DatasetError from check_output_path) with one line; returns ``Path(out)``.
    """
    path = Path(out)
    inputs = [p for p in inputs if p is not None]
    check_name_length(path, what, extra)
    if path.is_dir():
        raise OutputError(f'{what} {path} is a directory: name a file')
    check_output_path(path, inputs, what)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except OSError as err:
        raise OutputError(f'{what} {path} cannot be written: {os_error_reason(err)}') from err
    if st is not None:
        source = _inodes(inputs).get((st.st_dev, st.st_ino))
        if source is not None:
            raise OutputError(f'{what} {path} is a hard link to the input {source}: writing '
                              'it would replace the input; choose another output')
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f'{what} {path} exists and is not a regular file: choose '
                              'another output')
        if st.st_size > 0 and (kind is None or not kind(path)):
            what_it_is = f'not {kind_name}' if kind_name else 'a file'
            raise OutputError(f'{what} {path} exists and is {what_it_is}: choose another '
                              'name, or move it away first')
    folder = path.parent if str(path.parent) else Path('.')
    if not folder.is_dir():
        raise OutputError(f'{what} {path}: the folder {folder} does not exist: create it '
                          'first')
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f'{what} {path} cannot be written: the folder {folder} is not '
                          'writable (read-only or permission denied); choose another place')
    return path


def starts_with(prefix: bytes) -> Callable[[Path], bool]:
    """A ``kind`` test for check_output_file: the file's first bytes are ``prefix``."""
    def test(path: Path) -> bool:
        try:
            with open(path, 'rb', opener=_nonblocking) as fh:
                return fh.read(len(prefix)) == prefix
        except OSError:
            return False
    return test


def _nonblocking(path, flags):
    return os.open(path, flags | os.O_NONBLOCK)


#: the first bytes of a PNG file
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
is_png = starts_with(PNG_MAGIC)


@contextlib.contextmanager
def atomic_file(path: str | Path, what: str, mode: str = 'wb', **open_kwargs
                ) -> Iterator[IO]:
    """An open temporary file beside ``path``, renamed to ``path`` when the block ends.

    The data is flushed and fsync'ed before the rename, so ``path`` is either as it was or
    whole. The temporary file (``.<name>.<random>.tmp``, created exclusively, never through a
    symlink) is removed on any failure; an OSError becomes OutputError naming ``what`` and
    the reason, with nothing written.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path('.')
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=folder)
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            mask = os.umask(0)
            os.umask(mask)
            os.fchmod(fh.fileno(), 0o666 & ~mask)
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as err:
        raise OutputError(f'{what} {path} cannot be written: {os_error_reason(err)}; nothing '
                          'was written') from err
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def save_figure(fig, path: str | Path, what: str, dpi: int = 110) -> Path:
    """``fig.savefig`` through :func:`atomic_file`: the figure appears whole or not at all
    (a full disk leaves no empty image under the name). The format is the suffix's."""
    path = Path(path)
    fmt = path.suffix.lower().lstrip('.') or 'png'
    with atomic_file(path, what) as fh:
        fig.savefig(fh, format=fmt, dpi=dpi)
    return path
