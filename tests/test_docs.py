"""Doc links stay honest: every relative markdown link in README.md and docs/**/*.md names a file or
folder that exists, and every ``#anchor`` names a heading of its target by GitHub's slug. Links in
fenced code blocks and inline code are not links and are skipped; so are URLs with a scheme
(http(s)://, mailto: and the like)."""

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)(?:[ \t]+#+)?[ \t]*$")
# [text](target) or ![alt](target), with an optional "title"; the text may run over lines
LINK = re.compile(r"!?\[([^\]]*)\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE_SPAN = re.compile(r"(`+)(.+?)(?<!`)\1(?!`)", re.DOTALL)
PARAGRAPH_BREAK = re.compile(r"(\n[ \t]*\n)")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def doc_files() -> list[Path]:
    """README.md and every markdown file under docs/."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def drop_fences(text: str) -> str:
    """The text with every fenced code block blanked, lines kept so that line numbers hold."""
    out, fence = [], None
    for line in text.split("\n"):
        match = FENCE.match(line)
        if fence is None and match:
            fence = match.group(1)
            out.append("")
        elif fence is not None:
            # a closing fence: the same character, at least as long, nothing after it
            closing = match and match.group(1)[0] == fence[0] and len(match.group(1)) >= len(fence)
            if closing and not line.strip().strip(fence[0]):
                fence = None
            out.append("")
        else:
            out.append(line)
    return "\n".join(out)


def drop_code_spans(text: str) -> str:
    """The text with inline code removed (its newlines kept); a span does not cross a paragraph."""
    parts = PARAGRAPH_BREAK.split(text)
    return "".join(CODE_SPAN.sub(lambda m: "\n" * m.group().count("\n"), part) for part in parts)


def prose(text: str) -> str:
    """What markdown renders as text and links: no fenced blocks, no inline code."""
    return drop_code_spans(drop_fences(text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text: links reduced to their text, lowercased, every
    character but letters, digits, spaces, hyphens and underscores removed, spaces to hyphens."""
    text = LINK.sub(lambda m: m.group(1), heading).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The anchors of a markdown file's headings, a repeated slug suffixed -1, -2, ... as GitHub does."""
    seen: dict[str, int] = {}
    for line in drop_fences(text).split("\n"):
        match = HEADING.match(line)
        if not match:
            continue
        base = name = slug(match.group(2))
        while name in seen:
            seen[base] += 1
            name = f"{base}-{seen[base]}"
        seen[name] = 0
    return set(seen)


def links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every link in a markdown file's prose."""
    text = prose(path.read_text(encoding="utf-8"))
    return [(text.count("\n", 0, m.start(2)) + 1, m.group(2)) for m in LINK.finditer(text)]


def is_relative(target: str) -> bool:
    return bool(target) and not SCHEME.match(target)


def broken(path: Path, target: str) -> str | None:
    """Why a relative link from ``path`` is broken, or None when it resolves."""
    file_part, _, anchor = target.partition("#")
    file_part = unquote(file_part)
    if not file_part:
        dest = path
    elif file_part.startswith("/"):
        dest = ROOT / file_part.lstrip("/")
    else:
        dest = path.parent / file_part
    if not dest.exists():
        return f"{dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest} does not exist"
    if anchor and dest.is_file() and dest.suffix == ".md":
        names = anchors(dest.read_text(encoding="utf-8"))
        if unquote(anchor) not in names:
            return f"no heading of {dest.relative_to(ROOT)} has the slug {anchor!r}"
    return None


DOC_LINKS = [
    pytest.param(path, target, id=f"{path.relative_to(ROOT)}:{line}:{target}")
    for path in doc_files()
    for line, target in links(path)
    if is_relative(target)
]


@pytest.mark.parametrize(("path", "target"), DOC_LINKS)
def test_link_resolves(path: Path, target: str):
    assert broken(path, target) is None, broken(path, target)


def test_there_are_links():
    assert len(DOC_LINKS) > 50


@pytest.mark.parametrize(
    ("heading", "expected"),
    [
        ("What ships: `artifacts/dima_tiny/`", "what-ships-artifactsdima_tiny"),
        (
            "The image-size study: 144x240 cameras do not help at this budget either",
            "the-image-size-study-144x240-cameras-do-not-help-at-this-budget-either",
        ),
        (
            "DiMA over tiny+: with the speed given, the distillation still does not pay",
            "dima-over-tiny-with-the-speed-given-the-distillation-still-does-not-pay",
        ),
        (
            "DiMA-Tiny at 4,000 steps: no gain over its control either",
            "dima-tiny-at-4000-steps-no-gain-over-its-control-either",
        ),
        ("Où ça coince (a study)", "où-ça-coince-a-study"),
    ],
)
def test_slug(heading: str, expected: str):
    assert slug(heading) == expected


def test_repeated_headings_are_numbered():
    text = "# A\n\n```\n# not a heading\n```\n\n## A\n\n### A\n\n## A-1\n"
    assert anchors(text) == {"a", "a-1", "a-2", "a-1-1"}


def test_code_is_not_links():
    text = "[a](x.md) `[b](y.md)` and `two\nlines [c](z.md)`\n\n```\n[d](w.md)\n```\n[e](v.md)\n"
    assert [m.group(2) for m in LINK.finditer(prose(text))] == ["x.md", "v.md"]
