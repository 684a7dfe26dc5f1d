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
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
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



# --- the README's summary tables, taken from named sections of docs/results.md -----------------

@dataclass(frozen=True)
class Summary:
    """Rows of the first table of a results section, shown in a marked block of the README.

    ``keys`` picks rows by the cells of the ``key`` columns, in the order given. With ``pivot``
    the rows that differ only in that column become one row whose cells are ``values`` joined
    with `` / `` under each of the column's values, plus the ``extra`` cells (heading, pivot
    value, column).
    """
    section: str
    key: tuple[str, ...]
    keys: tuple[tuple[str, ...], ...]
    pivot: str | None = None
    values: tuple[str, ...] = ()
    extra: tuple[tuple[str, str, str], ...] = ()


#: README block name -> what it shows
README_SUMMARIES = {
    'summary-repeats': Summary(
        'study-generalization-seed2000-2100-2200-2300-methods-default-preset-paper-'
        'single-Gaussian-Bayes-SGB', ('train', 'demos'),
        (('default', '1'), ('default', '3'), ('--preset paper', '1'), ('--preset paper', '3'),
         ('single-Gaussian Bayes', '1'), ('SGB', '1'), ('SGB', '3'))),
    'summary-programs': Summary(
        'study-programs-held-out-2', ('method', 'demos'),
        (('default', '1'), ('paper', '1'), ('SGB', '1'), ('geometry', '1'), ('geometry', '3')),
        pivot='test', values=('CSR median %', 'CSR worst %'),
        extra=(('worst CF on a program %', 'programs (held-out-2)', 'worst CF in a run %'),)),
}
README = ROOT / 'README.md'


def first_table(text: str) -> tuple[list[str], list[list[str]]]:
    """The header and rows of the first Markdown table in ``text``."""
    lines: list[str] = []
    for line in text.splitlines():
        if line.startswith('|'):
            lines.append(line)
        elif lines:
            break
    if len(lines) < 2:
        raise ValueError('no Markdown table')

    def cells(line: str) -> list[str]:
        parts = re.split(r'(?<!\\)\|', line.strip())[1:-1]
        return [p.strip().replace('\\|', '|') for p in parts]
    return cells(lines[0]), [cells(line) for line in lines[2:]]


def _origin(name: str, body: str) -> str:
    commit = re.search(r'^Commit `([^`]*)`, ([^,]*),', body, re.M)
    command = re.search(r'^Command: `(.*)`$', body, re.M)
    where = f'[docs/results.md](docs/results.md), section `{name}`'
    if commit and command:
        return (f'Generated: {where}, commit `{commit.group(1)}`, {commit.group(2)}, by '
                f'`{command.group(1)}`.')
    return f'From {where}: a copy of the README at commit `e316313`, not yet regenerated.'


def render_summary(summary: Summary, page_text: str) -> str:
    """The README block of ``summary``: its rows of the section's table, and where they are from."""
    found = sections(page_text)
    if summary.section not in found:
        raise ValueError(f'docs/results.md has no section {summary.section}')
    body = found[summary.section]
    header, rows = first_table(body)
    col = {h: i for i, h in enumerate(header)}
    missing = [h for h in (*summary.key, *summary.values, *(e[2] for e in summary.extra),
                           *([summary.pivot] if summary.pivot else [])) if h not in col]
    if missing:
        raise ValueError(f'section {summary.section}: no column {missing}')

    def label(cell: str) -> str:
        return f'`{cell}`' if cell.startswith('--') else cell
    by_key: dict[tuple[str, ...], list[list[str]]] = {}
    for row in rows:
        by_key.setdefault(tuple(row[col[k]] for k in summary.key), []).append(row)
    absent = [k for k in summary.keys if k not in by_key]
    if absent:
        raise ValueError(f'section {summary.section}: no rows {absent}')
    if summary.pivot is None:
        out_header = header
        out_rows = [[label(c) if i == 0 else c for i, c in enumerate(r)]
                    for k in summary.keys for r in by_key[k]]
    else:
        tests = list(dict.fromkeys(r[col[summary.pivot]] for r in rows))
        out_header = [*summary.key, *tests, *(e[0] for e in summary.extra)]
        out_rows = []
        for k in summary.keys:
            at = {r[col[summary.pivot]]: r for r in by_key[k]}
            out_rows.append([label(k[0]), *k[1:],
                             *(' / '.join(at[t][col[v]] for v in summary.values)
                               if t in at else '-' for t in tests),
                             *(at[p][col[c]] if p in at else '-' for _, p, c in summary.extra)])
    return markdown_table(out_header, out_rows) + '\n' + _origin(summary.section, body) + '\n'


def readme_blocks(page_text: str) -> dict[str, str]:
    """Every README summary block as it follows from the results page's text."""
    return {name: render_summary(s, page_text) for name, s in README_SUMMARIES.items()}


def write_readme(readme: Path = README, results: Path | None = None) -> list[str]:
    """Rewrite the README's marked summary blocks from docs/results.md; the names it changed."""
    page_text = (results or page_path('results')).read_text(encoding='utf-8')
    text = readme.read_text(encoding='utf-8')
    changed = []
    for name, block in readme_blocks(page_text).items():
        begin, end = f'<!-- BEGIN {name} -->', f'<!-- END {name} -->'
        if text.count(begin) != 1 or text.count(end) != 1:
            raise SystemExit(f'{readme}: needs exactly one {begin} ... {end}')
        head, rest = text.split(begin, 1)
        old, tail = rest.split(end, 1)
        new = f'\n{block}'
        if old != new:
            changed.append(name)
        text = head + begin + new + end + tail
    readme.write_text(text, encoding='utf-8')
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description='Generated docs: the README summary blocks.')
    parser.add_argument('--readme', action='store_true',
                        help="rewrite the README's summary blocks from docs/results.md")
    args = parser.parse_args(argv)
    if not args.readme:
        parser.error('nothing to do: give --readme')
    changed = write_readme()
    print(f'README.md: {len(changed)} block(s) rewritten {changed}' if changed else
          'README.md: every summary block already follows from docs/results.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
