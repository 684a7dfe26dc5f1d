"""Checks of a command's inputs and outputs made before any work, shared by the commands.

* :func:`writable_directory`: an output folder that can be created and written (checked
  before an evaluation, not after it);
* :func:`overlap_warnings`: the same recording given twice, or test / calibration data that is
  training data: allowed (a user may mean it) but never silent; the command prints the
  warnings first and repeats them under its report.
"""
from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TextIO

from cf_recognition.errors import CFRecognitionError
from cf_recognition.io.outputs import check_output_path, os_error_reason


def writable_directory(directory: str | Path, inputs: Iterable[str | Path], option: str) -> Path:
    """Create ``directory`` if needed and prove it writable (a temporary file); refuse a file,
    a folder inside an input or a bag, or one that cannot be written (one-line error)."""
    path = Path(directory)
    if os.path.lexists(path) and not path.is_dir():
        raise CFRecognitionError(f'{option} {path} exists and is not a directory: name a '
                                 'directory for the plots')
    check_output_path(path, inputs, option)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        raise CFRecognitionError(f'{option} {path} cannot be written: '
                                 f'{os_error_reason(err)}') from err
    return path


def _key(path: str | Path) -> str:
    return os.path.realpath(path)


def overlap_warnings(groups: Sequence[tuple[str, Sequence[str | Path]]],
                     disjoint: Sequence[tuple[str, str]] = ()) -> list[str]:
    """Warnings for recordings given twice within a group, and for recordings shared by two
    groups that should be disjoint (e.g. ('training', 'test')).

    groups : (name, paths) per role; disjoint : pairs of role names.
    """
    warnings = []
    by_name = {}
    for name, paths in groups:
        keys = [_key(p) for p in paths]
        by_name[name] = dict(zip(keys, paths))
        seen: set[str] = set()
        for key, path in zip(keys, paths):
            if key in seen:
                warnings.append(f'{path} is given twice as {name} data: its samples count '
                                'twice')
            seen.add(key)
    for a, b in disjoint:
        for key in sorted(set(by_name.get(a, {})) & set(by_name.get(b, {}))):
            warnings.append(f'{by_name[b][key]} is both {a} and {b} data: the {b} result is '
                            f'not independent of the {a} data')
    return warnings


def print_warnings(warnings: Sequence[str], stream: TextIO | None = None) -> None:
    for text in warnings:
        print(f'warning: {text}', file=stream if stream is not None else sys.stderr)
