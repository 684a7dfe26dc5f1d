"""Generated docs pages: a bench or study script writes its tables into one section of a page.

Each script owns named sections of ``docs/results.md`` or ``docs/benchmarks.md``, between
``<!-- BEGIN name -->`` and ``<!-- END name -->``, one per configuration it is run with
(``section_name``). A re-run replaces that section and keeps the others, so a page always shows
what its scripts printed last, each section with the commit, the date, the machine (cores, load
average, niceness) and the exact command that made it. The writer itself is
``cf_recognition.cli.docs_page``, which the ``--docs`` option of ``cf-recognition compare`` and
``fri-error`` uses too.

Typical use in a script::

    from results_page import add_docs_argument, markdown_table, section_name, write_section
    add_docs_argument(parser)
    ...
    if args.docs:
        write_section('results', section_name('study-programs', args.set), 'Other programs',
                      markdown_table(header, rows))

A script whose tables are plain text starts ``capture_stdout()`` after parsing its arguments
and writes ``fenced(buffer.getvalue())`` at its end.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from cf_recognition.cli.docs_page import (
    capture_stdout,
    fenced,
    markdown_table,
    printed,
    provenance,
    section_name,
    sections,
    write_page_section,
)

__all__ = ['PAGES', 'add_docs_argument', 'capture_stdout', 'command', 'fenced',
           'markdown_table', 'printed', 'provenance', 'section_name', 'sections',
           'write_section']

ROOT = Path(__file__).resolve().parent.parent
PAGES = {'results': ROOT / 'docs' / 'results.md', 'benchmarks': ROOT / 'docs' / 'benchmarks.md'}
TITLES = {'results': 'Results', 'benchmarks': 'Benchmarks'}
#: another directory for the pages (a scratch copy): CF_DOCS_DIR=/tmp/x writes /tmp/x/results.md
DOCS_DIR_ENV = 'CF_DOCS_DIR'


def add_docs_argument(parser: argparse.ArgumentParser, page: str = 'results') -> None:
    """The ``--docs`` flag: write the tables into ``docs/<page>.md`` as well as printing them."""
    parser.add_argument('--docs', action='store_true',
                        help=f'also write the tables into docs/{page}.md (bench/results_page.py; '
                             f'${DOCS_DIR_ENV} names another directory for the pages)')


def command(argv: Sequence[str] | None = None) -> list[str]:
    """This script's command line, the script relative to the repository."""
    argv = list(sys.argv if argv is None else argv)
    script = os.path.relpath(argv[0], ROOT) if argv and os.path.isabs(argv[0]) else argv[0]
    return ['python', script, *argv[1:]]


def page_path(page: str) -> Path:
    """``docs/<page>.md``, or ``$CF_DOCS_DIR/<page>.md`` when that variable is set."""
    if page not in PAGES:
        raise ValueError(f'unknown page {page!r}: one of {sorted(PAGES)}')
    other = os.environ.get(DOCS_DIR_ENV)
    return Path(other) / PAGES[page].name if other else PAGES[page]


def write_section(page: str, name: str, title: str, body: str,
                  argv: Sequence[str] | None = None) -> Path:
    """Replace (or append) section ``name`` of ``docs/<page>.md`` with ``body`` and provenance.

    ``page`` is ``'results'`` or ``'benchmarks'``; ``name`` a stable identifier such as
    ``'study-programs'`` (``section_name`` adds the configuration); ``title`` the section
    heading; ``body`` Markdown (tables, notes).
    """
    path = page_path(page)
    written = write_page_section(path, name, title, body, command(argv), TITLES[page],
                                 repo=ROOT)
    print(f'wrote section {name} of {path}', file=sys.stderr)
    return written

