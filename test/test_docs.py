"""The docs stay navigable: a short README, relative links that resolve, cited sections that exist.

Links are checked as GitHub renders them: a relative target must be a file or folder of the
repository, and a ``#fragment`` into a Markdown page must be one of its headings' anchors.
Links inside code (fenced blocks, inline code) and HTML comments are not links.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 300
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]

_FENCE = re.compile(r'^(```|~~~).*?^\1[^\n]*$', re.M | re.S)
_COMMENT = re.compile(r'<!--.*?-->', re.S)
_INLINE_CODE = re.compile(r'(`+)(?!`).+?(?<!`)\1(?!`)', re.S)
_LINK = re.compile(r'!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')
_SCHEME = re.compile(r'^[a-zA-Z][a-zA-Z0-9+.-]*:')


def _prose(text: str) -> str:
    """The text without fenced code, HTML comments and inline code."""
    text = _FENCE.sub('', text)
    text = _COMMENT.sub('', text)
    return _INLINE_CODE.sub('code', text)


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown page (duplicates get -1, -2, ...)."""
    seen: dict[str, int] = {}
    anchors = set()
    for line in _FENCE.sub('', page.read_text(encoding='utf-8')).splitlines():
        match = re.match(r'^#{1,6}\s+(.*?)\s*#*\s*$', line)
        if not match:
            continue
        slug = re.sub(r'[^\w\- ]', '', match.group(1).lower()).replace(' ', '-')
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f'{slug}-{count}')
    return anchors


def _links(page: Path) -> list[str]:
    return _LINK.findall(_prose(page.read_text(encoding='utf-8')))


def test_readme_is_a_front_door():
    lines = (ROOT / 'README.md').read_text(encoding='utf-8').count('\n')
    assert lines <= README_MAX_LINES, (
        f'README.md has {lines} lines, more than {README_MAX_LINES}: move the detail to docs/')


@pytest.mark.parametrize('page', PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    broken = []
    for target in _links(page):
        if _SCHEME.match(target):
            continue
        path_part, _, fragment = target.partition('#')
        dest = (page.parent / path_part).resolve() if path_part else page
        if not dest.exists():
            broken.append(f'{target}: no such file')
        elif fragment and dest.suffix == '.md' and fragment not in _anchors(dest):
            broken.append(f'{target}: no heading with anchor #{fragment} in {dest.name}')
    assert not broken, f'{page.relative_to(ROOT)}: ' + '; '.join(broken)


def test_link_checker_sees_links_and_skips_code(tmp_path):
    page = tmp_path / 'p.md'
    page.write_text('# A title: with `code`\n[a](x.md) ![b](img/y.png) [c](https://e.org)\n'
                    '`[d](not-a-link.md)`\n```\n[e](also-not.md)\n```\n<!-- [f](no.md) -->\n'
                    '## A title: with `code`\n', encoding='utf-8')
    assert _links(page) == ['x.md', 'img/y.png', 'https://e.org']
    assert _anchors(page) == {'a-title-with-code', 'a-title-with-code-1'}


def _cited_sections() -> set[tuple[str, str]]:
    """(file:line, section) for every code comment or docstring that cites architecture.md."""
    cited = set()
    for path in sorted([*ROOT.glob('cf_recognition/**/*.py'), *ROOT.glob('cf_sim_bridge/**/*.py'),
                        *ROOT.glob('test/*.py'), *ROOT.glob('bench/*.py')]):
        text = path.read_text(encoding='utf-8')
        # a citation may wrap: join continued comment and docstring lines
        flat = re.sub(r'\n\s*(?:#:?\s*)?', ' ', text)
        for match in re.finditer(r'docs/architecture\.md\W{0,4}\(?"([^"]+)"', flat):
            cited.add((str(path.relative_to(ROOT)), ' '.join(match.group(1).split())))
    return cited


def test_cited_architecture_sections_exist():
    headings = [h for h in re.findall(r'^#{2,3}\s+(.+?)\s*$',
                                      (ROOT / 'docs' / 'architecture.md').read_text(
                                          encoding='utf-8'), re.M)]
    cited = _cited_sections()
    assert cited, 'no citation of docs/architecture.md found: the pattern is wrong'
    missing = sorted(f'{where}: "{name}"' for where, name in cited
                     if not any(h == name or h.startswith(name + ':') for h in headings))
    assert not missing, ('sections cited from code are not headings of docs/architecture.md '
                         '(keep a stub heading with a link): ' + '; '.join(missing))


def test_a_section_written_again_replaces_only_itself(tmp_path):
    from cf_recognition.cli.docs_page import markdown_table, sections, write_page_section
    page = tmp_path / 'results.md'
    write_page_section(page, 'study-x', 'X', markdown_table(['a'], [[1]]), ['python', 'x.py'],
                       repo=ROOT)
    write_page_section(page, 'study-x-3demos', 'X, 3', 'three\n', ['python', 'x.py', '--demos',
                                                                    '3'], repo=ROOT)
    write_page_section(page, 'study-x', 'X', markdown_table(['a'], [[2]]), ['python', 'x.py'],
                       repo=ROOT)
    text = page.read_text(encoding='utf-8')
    found = sections(text)
    assert list(found) == ['study-x', 'study-x-3demos']
    assert '| 2 |' in found['study-x'] and '| 1 |' not in text
    assert 'three' in found['study-x-3demos'] and 'Command: `python x.py --demos 3`' in text
    assert re.search(r'Commit `[0-9a-f]{4,}', found['study-x']) and 'load average' in text


def test_a_page_with_broken_markers_is_left_as_it_is(tmp_path):
    from cf_recognition.cli.docs_page import write_page_section
    from cf_recognition.errors import OutputError
    page = tmp_path / 'results.md'
    page.write_text('# R\n\n<!-- BEGIN s -->\nkept\n', encoding='utf-8')
    with pytest.raises(OutputError, match='unmatched'):
        write_page_section(page, 's', 'S', 'new', ['x'])
    with pytest.raises(OutputError, match='letters, digits and dashes'):
        write_page_section(page, 'a b', 'S', 'new', ['x'])
    assert page.read_text(encoding='utf-8') == '# R\n\n<!-- BEGIN s -->\nkept\n'


def test_section_names_and_printed_output():
    from cf_recognition.cli.docs_page import printed, section_name
    name = section_name('study-fixture', None, '3demos', 'seed600')
    assert name == 'study-fixture-3demos-seed600'
    assert section_name('fri-error', 'A_21', 'runs/A.22') == 'fri-error-A-21-runs-A-22'
    assert printed('a\nb\n').startswith('```text\na\nb\n```')
    assert printed('head\n| x |\n|---|\n| 1 |\ntail\n') == (
        'head  \n\n| x |\n|---|\n| 1 |\n\ntail  \n')


def test_capture_stdout_copies_what_is_printed(capsys):
    import sys

    from cf_recognition.cli.docs_page import capture_stdout
    saved = sys.stdout
    try:
        copy = capture_stdout()
        print('table row')
    finally:
        sys.stdout = saved
    assert copy.getvalue() == 'table row\n' and 'table row' in capsys.readouterr().out


def test_results_page_writes_into_a_scratch_copy_when_asked(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / 'bench'))
    import results_page
    monkeypatch.setenv(results_page.DOCS_DIR_ENV, str(tmp_path))
    path = results_page.write_section('benchmarks', 'bench-x', 'X', 'body\n',
                                      argv=[str(ROOT / 'bench' / 'bench_x.py'), '--docs'])
    assert path == tmp_path / 'benchmarks.md'
    text = path.read_text(encoding='utf-8')
    assert text.startswith('# Benchmarks\n') and 'Command: `python bench/bench_x.py --docs`' in text


def test_readme_summary_tables_are_what_the_results_page_holds(monkeypatch):
    """The README's summary blocks are generated (bench/results_page.py --readme): they equal
    what docs/results.md holds now, so a regenerated results section cannot leave them stale."""
    monkeypatch.syspath_prepend(str(ROOT / 'bench'))
    import results_page

    from cf_recognition.cli.docs_page import sections
    readme = sections((ROOT / 'README.md').read_text(encoding='utf-8'))
    expected = results_page.readme_blocks((ROOT / 'docs' / 'results.md').read_text(
        encoding='utf-8'))
    assert set(expected) <= set(readme), 'README lacks a summary block'
    for name, block in expected.items():
        assert readme[name] == block, (
            f'README block {name} differs from docs/results.md: run '
            'python bench/results_page.py --readme')


def test_a_summary_follows_its_section(tmp_path):
    import sys
    sys.path.insert(0, str(ROOT / 'bench'))
    import results_page
    page = ('<!-- BEGIN s -->\n## S\n\nCommit `abc1234`, 2026-12-22 10:00 UTC, 2 cores.  \n'
            'Command: `python bench/x.py --docs`\n\n| method | demos | test | CSR median % | '
            'CSR worst % | worst CF in a run % |\n|---|---|---|---|---|---|\n'
            '| default | 1 | programs (held-out) | 75.8 | 75.4 | 0.0 |\n'
            '| default | 1 | repeats | 99.6 | 99.5 | 98.8 |\n<!-- END s -->\n')
    summary = results_page.Summary('s', ('method', 'demos'), (('default', '1'),), pivot='test',
                                   values=('CSR median %', 'CSR worst %'),
                                   extra=(('worst', 'programs (held-out)',
                                           'worst CF in a run %'),))
    block = results_page.render_summary(summary, page)
    assert '| default | 1 | 75.8 / 75.4 | 99.6 / 99.5 | 0.0 |' in block
    assert 'commit `abc1234`' in block and '`python bench/x.py --docs`' in block
    with pytest.raises(ValueError, match='no rows'):
        results_page.render_summary(results_page.Summary('s', ('method', 'demos'),
                                                         (('SGB', '1'),)), page)
