"""Every ``src``/``href`` of a report must name a file beside it: no broken pictures, no network.

Parsing uses the standard library's HTML parser (no browser), so the check runs in any test.
"""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

__all__ = ["broken_links", "external_references", "local_references"]


class _References(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.refs.append(value)


def _all_references(html_path: Path) -> list[str]:
    parser = _References()
    parser.feed(Path(html_path).read_text(encoding="utf-8"))
    return parser.refs


def external_references(html_path: str | Path) -> list[str]:
    """References that leave the folder: ``http(s)://``, ``//host``, ``data:`` excluded."""
    out = []
    for ref in _all_references(Path(html_path)):
        parts = urlsplit(ref)
        if parts.scheme in ("http", "https", "ftp") or ref.startswith("//"):
            out.append(ref)
    return out


def local_references(html_path: str | Path) -> list[str]:
    """Relative file references of the page (in-page ``#anchors`` and ``data:`` URIs left out)."""
    out = []
    for ref in _all_references(Path(html_path)):
        parts = urlsplit(ref)
        if parts.scheme or ref.startswith("//") or not parts.path:
            continue
        out.append(unquote(parts.path))
    return out


def broken_links(html_path: str | Path) -> list[str]:
    """References of the page that do not resolve to an existing file inside its folder, plus any
    external reference (a self-contained report has none)."""
    html_path = Path(html_path)
    root = html_path.parent.resolve()
    broken = list(external_references(html_path))
    for ref in local_references(html_path):
        target = (html_path.parent / ref).resolve()
        if not target.is_file() or root not in (target, *target.parents):
            broken.append(ref)
    return broken
