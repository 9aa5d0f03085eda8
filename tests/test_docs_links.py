"""Every relative link and `#anchor` in README.md and docs/*.md resolves.

A link is a Markdown link or image `[text](target)` outside code fences and code spans. A relative target must
name a file or folder of the repository; an anchor (`#name`, alone or after a `.md` file) must be the GitHub slug
of a heading of that file: the heading's text without its Markdown (code spans, links, emphasis), lower-cased,
every character but letters, digits, `_`, `-` and spaces dropped, each space a `-`, and the n-th repeat of a
slug suffixed `-n`. Headings inside code fences are not headings.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # https:, mailto:, ...


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading's text (before de-duplication)."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"(\*\*|__|\*|_)(\S(?:.*?\S)?)\1", r"\2", text)
    text = re.sub(r"<[^>]+>", "", text)
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


def _outside_fences(text: str) -> list[str]:
    lines, fence = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
            lines.append("")
        else:
            lines.append("" if fence else line)
    return lines


def anchors(text: str) -> set[str]:
    """Every anchor GitHub makes for the headings of a Markdown text, repeats suffixed -1, -2, ..."""
    seen: dict[str, int] = {}
    out = set()
    for line in _outside_fences(text):
        m = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = github_slug(m.group(2))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(text: str) -> list[str]:
    """The targets of the Markdown links and images outside code fences and code spans."""
    prose = "\n".join(_outside_fences(text))
    prose = re.sub(r"`[^`\n]*`", "", prose)
    return re.findall(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", prose)


def broken_links(document: Path, root: Path = ROOT) -> list[str]:
    """`target: why` for each relative link of `document` that does not resolve."""
    bad = []
    text = document.read_text(encoding="utf-8")
    for target in links(text):
        if EXTERNAL.match(target):
            continue
        path, _, anchor = target.partition("#")
        dest = (document.parent / path).resolve() if path else document
        if not dest.exists():
            bad.append(f"{target}: no file {dest.relative_to(root.resolve()) if dest.is_relative_to(root) else dest}")
            continue
        if root.resolve() not in [dest, *dest.parents]:
            bad.append(f"{target}: outside the repository")
            continue
        if anchor:
            if dest.is_dir() or dest.suffix != ".md":
                bad.append(f"{target}: an anchor into a file that is not Markdown")
            elif anchor not in anchors(dest.read_text(encoding="utf-8")):
                bad.append(f"{target}: no heading with the anchor #{anchor} in {dest.name}")
    return bad


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(document: Path) -> None:
    assert broken_links(document) == []


def test_the_readme_links_to_every_docs_page() -> None:
    pages = {"method", "results", "arms", "realism", "speed", "baselines"}
    targets = {t.partition("#")[0] for t in links((ROOT / "README.md").read_text(encoding="utf-8"))}
    assert {f"docs/{p}.md" for p in pages} <= targets


@pytest.mark.parametrize(
    ("heading", "slug"),
    [
        ("Identify your own arm", "identify-your-own-arm"),
        ("`response-fit` on the arms", "response-fit-on-the-arms"),
        (
            "Serial arms: UR5e and KUKA LBR iiwa 14 (the paper's future work)",
            "serial-arms-ur5e-and-kuka-lbr-iiwa-14-the-papers-future-work",
        ),
        ("10. Beyond the paper: any serial arm", "10-beyond-the-paper-any-serial-arm"),
        (
            "Long budget: 10^4 experiments per run (compiled engine)",
            "long-budget-104-experiments-per-run-compiled-engine",
        ),
        (
            "noiseless: OscId-1dof, budget 100 experiments per run",
            "noiseless-oscid-1dof-budget-100-experiments-per-run",
        ),
        ("--noise 1e-4: OscId-2dof", "--noise-1e-4-oscid-2dof"),
        ("The **bold** and [linked](x.md) words", "the-bold-and-linked-words"),
        ("snake_case stays", "snake_case-stays"),
    ],
)
def test_github_slugs(heading: str, slug: str) -> None:
    assert github_slug(heading) == slug


def test_the_checker_finds_what_is_broken(tmp_path: Path) -> None:
    """A missing file, a missing anchor, an anchor inside a code fence and an anchor into a non-Markdown file are
    each reported; a repeated heading's second anchor (-1), an image and a link inside a code span are not."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "page.md").write_text(
        "# Page\n\n## Same\n\n## Same\n\n```text\n## Fenced\n```\n", encoding="utf-8"
    )
    (tmp_path / "docs" / "fig.png").write_bytes(b"png")
    readme = tmp_path / "README.md"
    readme.write_text(
        "[ok](docs/page.md#same) [ok](docs/page.md#same-1) ![fig](docs/fig.png) [web](https://example.org/x)\n"
        "`[not a link](nowhere.md)` [self](#top)\n\n# Top\n\n"
        "[gone](docs/gone.md) [no anchor](docs/page.md#other) [fenced](docs/page.md#fenced) [png](docs/fig.png#x)\n",
        encoding="utf-8",
    )
    bad = broken_links(readme, root=tmp_path)
    assert [b.split(":")[0] for b in bad] == [
        "docs/gone.md",
        "docs/page.md#other",
        "docs/page.md#fenced",
        "docs/fig.png#x",
    ], bad
