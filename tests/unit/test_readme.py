"""The README and docs/ say what the software does: every ``inflasense ...`` line of the README's
bash blocks parses with the CLI's own parser, every relative link resolves to a file of the
repository, nothing points outside it, and the README stays short."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / 'README.md'
DOCS = sorted((ROOT / 'docs').glob('*.md'))
MAX_README_LINES = 260

_FENCE = re.compile(r'^```(\w*)\s*$')
_LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')


def _fenced_regions(text: str) -> list[tuple[str, list[tuple[int, str]]]]:
    """(language, [(line number, line)]) of every fenced block, in order."""
    out: list[tuple[str, list[tuple[int, str]]]] = []
    lang: str | None = None
    body: list[tuple[int, str]] = []
    for no, line in enumerate(text.splitlines(), 1):
        m = _FENCE.match(line.strip())
        if m and lang is None:
            lang, body = m[1], []
        elif line.strip() == '```' and lang is not None:
            out.append((lang, body))
            lang = None
        elif lang is not None:
            body.append((no, line))
    assert lang is None, 'a fenced code block is not closed'
    return out


def readme_commands() -> list[tuple[int, list[str]]]:
    """(line number, argv) of every ``inflasense ...`` command in the README's bash blocks."""
    cmds: list[tuple[int, list[str]]] = []
    for lang, body in _fenced_regions(README.read_text()):
        if lang != 'bash':
            continue
        pending, start = '', 0
        for no, line in body:
            if not pending:
                start = no
            if line.rstrip().endswith('\\'):
                pending += line.rstrip()[:-1] + ' '
                continue
            logical, pending = pending + line, ''
            argv = shlex.split(logical, comments=True)
            # a command may follow environment assignments (VAR=value inflasense ...)
            while argv and re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*=.*', argv[0]):
                argv.pop(0)
            if argv and Path(argv[0]).name == 'inflasense':
                cmds.append((start, argv[1:]))
    return cmds


COMMANDS = readme_commands()


def test_the_readme_has_runnable_inflasense_commands() -> None:
    assert len(COMMANDS) >= 10, 'the README shows the everyday inflasense commands'


@pytest.mark.parametrize('argv', [c[1] for c in COMMANDS],
                         ids=[f'README:{c[0]}:{" ".join(c[1][:2])}' for c in COMMANDS])
def test_readme_command_parses(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    from inflasense_bringup.cli import build_parser
    parser = build_parser()
    try:
        parser.parse_args(argv)
    except SystemExit as exc:
        err = capsys.readouterr().err.strip().splitlines()
        pytest.fail(f'`inflasense {" ".join(argv)}` does not parse (exit {exc.code}): '
                    f'{err[-1] if err else ""}')


def _links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every Markdown link and image outside code blocks."""
    out: list[tuple[int, str]] = []
    in_code = False
    for no, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip().startswith('```'):
            in_code = not in_code
            continue
        if in_code:
            continue
        line = re.sub(r'`[^`]*`', '', line)      # inline code is not a link
        out += [(no, m[1]) for m in _LINK.finditer(line)]
    return out


LINKED = [(p, no, t) for p in [README, *DOCS] for no, t in _links(p)]


def test_the_docs_exist_and_link() -> None:
    names = {p.name for p in DOCS}
    assert {'architecture.md', 'simulator.md', 'hardware.md', 'reliability.md'} <= names
    assert any(t.startswith('docs/') for p, _no, t in LINKED if p == README)


@pytest.mark.parametrize('path, no, target', LINKED,
                         ids=[f'{p.relative_to(ROOT)}:{no}:{t}' for p, no, t in LINKED])
def test_relative_link_resolves_inside_the_repository(path: Path, no: int, target: str) -> None:
    if re.match(r'^[a-z][a-z0-9+.-]*:', target):     # https:, mailto: ...
        return
    file_part = target.split('#', 1)[0]
    if not file_part:                                # an anchor in the same file
        return
    resolved = (path.parent / file_part).resolve()
    assert resolved.is_relative_to(ROOT), f'{path.name}:{no}: {target} leaves the repository'
    assert resolved.exists(), f'{path.name}:{no}: {target} does not exist'


@pytest.mark.parametrize('path', [README, *DOCS], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_document_named_is_in_the_repository(path: Path) -> None:
    """A file name ending in .md, linked or not, names a document of this repository."""
    for no, line in enumerate(path.read_text().splitlines(), 1):
        for name in re.findall(r'[\w./-]*[\w-]\.md\b', line):
            places = [path.parent / name, ROOT / name, ROOT / 'docs' / name]
            inside = [q.resolve() for q in places if q.resolve().is_relative_to(ROOT)]
            assert any(q.exists() for q in inside), \
                f'{path.name}:{no}: {name} is not a document of this repository'


def test_readme_is_short() -> None:
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f'README.md has {n} lines (at most {MAX_README_LINES})'


def _headline_rows() -> list[tuple[str, str]]:
    """(figure, simulation cell) of the README's table of headline figures."""
    text = README.read_text(encoding='utf-8')
    head = text.index('| figure | paper | simulation |')
    rows = []
    for line in text[head:].splitlines()[2:]:
        if not line.startswith('|'):
            break
        cells = [c.strip() for c in line.strip('|').split('|')]
        rows.append((cells[0], cells[2]))
    return rows


def test_the_readme_headline_figures_are_those_of_the_generated_results() -> None:
    """Each figure the README quotes from docs/results.md is there, as it is printed there: a
    regenerated results file with other figures fails this until the README follows it."""
    results = (ROOT / 'docs' / 'results.md').read_text(encoding='utf-8')
    rows = _headline_rows()
    assert len(rows) >= 4, rows
    cells = {c.strip() for line in results.splitlines() if line.startswith('|')
             for c in line.strip('|').split('|')}
    for figure, value in rows:
        parts = re.findall(r'-?\d+\.\d+', value)
        assert parts, (figure, value)
        # a whole cell of the results, or each of its numbers a whole cell there (the ToF's
        # two figures are two rows of the results)
        assert value in cells or all(p in cells for p in parts), \
            f'README.md: {figure}: {value}, not a figure of docs/results.md'
