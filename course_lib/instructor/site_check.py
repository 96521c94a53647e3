"""Check a built site: every link and image leads somewhere, and every figure is there.

:func:`check_site` reads the pages of a site made by :mod:`course_lib.instructor.site` back
with ``html.parser`` and lists every problem: links and images that lead nowhere, fragments
without their heading, images that are not embedded, pages the index does not link, and pages
with fewer (or more) figures than their notebook had (the build's manifest, ``site.json``,
records how many each must show).
"""

from __future__ import annotations

import base64
import binascii
import json
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

__all__ = ["MANIFEST", "INDEX", "FIGURE_TYPES", "check_site"]

MANIFEST = "site.json"
"""The build's record in the site: when, which preset, and each page's notebook and figures."""
INDEX = "index.html"
FIGURE_TYPES = ("image/png", "image/jpeg", "image/svg+xml")
"""The outputs that are figures."""
FIGURE_CLASSES = {"jp-RenderedImage", "jp-RenderedSVG"}
"""The classes of the ``lab`` template's output elements that hold one figure (an ``<img>``)."""
IMAGE_SIGNATURES = {
    "image/png": (b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"),
    "image/jpeg": (b"\xff\xd8\xff", b"\xff\xd9"),
}
"""How a whole PNG or JPEG file begins and ends (its signature, and its last chunk or marker)."""
EXTERNAL_SCHEMES = ("http", "https", "mailto")


def check_site(out_dir) -> list[str]:
    """Every problem of the site in ``out_dir``, each a sentence that starts with the page.

    Checked: every relative ``href`` and ``src`` leads to a file of the site, and its
    ``#fragment`` to an element ``id`` when the target is a page of the site (http(s) and
    mailto links are allowed, not fetched); every ``<img>`` has a ``src`` that is a ``data:``
    URI holding a whole base64 PNG or JPEG, or an SVG, or a file of the site; the index links
    every page; and each page shows as many figures as its notebook had image outputs
    (``site.json``).
    """
    site = Path(out_dir).resolve()
    if not site.is_dir():
        return [f"{out_dir}: no such folder, so no site to check"]
    problems = []
    try:
        manifest = json.loads((site / MANIFEST).read_text(encoding="utf-8"))
        figures = {entry["page"]: entry["figures"] for entry in manifest["pages"]}
    except (OSError, ValueError, KeyError, TypeError) as error:
        problems.append(f"{MANIFEST}: missing or not a manifest of this builder ({error})")
        figures = {}
    names = sorted({path.name for path in site.glob("*.html")} | set(figures) | {INDEX})
    parsed = {name: _parse_page(site / name) for name in names if (site / name).is_file()}
    problems += [f"{name}: the page is missing" for name in names if name not in parsed]
    for name, page in parsed.items():
        problems += [f"{name}: {problem}" for problem in _page_problems(site, name, page, parsed)]
        if name in figures and page.figures != figures[name]:
            problems.append(f"{name}: shows {page.figures} figures, but its notebook had "
                            f"{figures[name]} image outputs")
    if INDEX in parsed:
        reached = {_target(site / INDEX, link)[0] for link in parsed[INDEX].links}
        problems += [f"{INDEX}: does not link the page {name}" for name in names
                     if name != INDEX and site / name not in reached]
    return problems


class _PageParser(HTMLParser):
    """The ids, links (``href`` and ``src`` but ``<img>``'s), image sources and output
    figures of one HTML page."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.links: list[str] = []
        self.images: list[str] = []
        self.figures = 0
        self._divs = 0
        self._figure_div = None  # the depth of the output <div> that holds a figure, if open

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if attrs.get("id"):
            self.ids.add(unquote(attrs["id"]))
        if tag == "a" and attrs.get("name"):
            self.ids.add(unquote(attrs["name"]))
        if tag == "img":
            self.images.append(attrs.get("src") or "")
            self.figures += self._figure_div is not None
        elif attrs.get("src") is not None:
            self.links.append(attrs["src"])
        if attrs.get("href") is not None:
            self.links.append(attrs["href"])
        if tag == "div":
            self._divs += 1
            classes = set((attrs.get("class") or "").split())
            if self._figure_div is None and classes & FIGURE_CLASSES:
                self._figure_div = self._divs

    def handle_endtag(self, tag):
        if tag == "div":
            if self._divs == self._figure_div:
                self._figure_div = None
            self._divs -= 1


def _parse_page(path: Path) -> _PageParser:
    parser = _PageParser()
    parser.feed(path.read_text(encoding="utf-8", errors="replace"))
    parser.close()
    return parser


def _target(page: Path, link: str) -> tuple[Path | None, str]:
    """``(file, fragment)`` that a relative ``link`` on ``page`` leads to; ``(None, "")`` for
    an external link or one with another scheme."""
    parts = urlsplit(link)
    if parts.scheme or parts.netloc:
        return None, ""
    file = (page.parent / unquote(parts.path)).resolve() if parts.path else page
    return file, unquote(parts.fragment)


def _page_problems(site: Path, name: str, page: _PageParser,
                   parsed: dict[str, _PageParser]) -> list[str]:
    """The broken links and images of one page (without the page's name)."""
    problems = []
    for link in page.links:
        problem = _link_problem(site, site / name, link, parsed)
        if problem:
            problems.append(problem)
    for number, source in enumerate(page.images, start=1):
        if not source:
            problems.append(f"image {number} has an empty src")
        elif source.startswith("data:"):
            problem = _data_uri_problem(source)
            if problem:
                problems.append(f"image {number}: {problem}")
        elif _target(site / name, source)[0] is None:
            problems.append(f"image {number} ({source[:80]}) is not embedded, and the site "
                            f"must show it without the internet")
        else:
            problem = _link_problem(site, site / name, source, parsed)
            if problem:
                problems.append(f"image {number}: {problem}")
    return problems


def _link_problem(site: Path, page: Path, link: str, parsed: dict[str, _PageParser]) -> str:
    """What is wrong with ``link`` on ``page``, or ``""``."""
    scheme = urlsplit(link).scheme
    if scheme and scheme not in EXTERNAL_SCHEMES + ("data",):
        return f"the link {link[:80]!r} uses {scheme}:, which works only on the builder's machine"
    file, fragment = _target(page, link)
    if file is None:
        return ""
    if not file.is_relative_to(site):
        return f"the link {link!r} leads out of the site"
    if not file.is_file():
        return f"the link {link!r} leads to {file.relative_to(site)}, which is not in the site"
    target = parsed.get(file.relative_to(site).as_posix())
    if fragment and target is not None and fragment not in target.ids:
        return f"the link {link!r}: {file.name} has no element with the id {fragment!r}"
    return ""


def _data_uri_problem(source: str) -> str:
    """What is wrong with the image ``data:`` URI ``source``, or ``""``."""
    header, comma, payload = source[len("data:"):].partition(",")
    kind, *parameters = header.split(";")
    if not comma or kind not in FIGURE_TYPES:
        return f"a data: URI of {kind or 'no type'!r}, expected one of {', '.join(FIGURE_TYPES)}"
    if "base64" in parameters:
        try:
            data = base64.b64decode("".join(payload.split()), validate=True)
        except (binascii.Error, ValueError):
            return f"its {kind} data is not valid base64"
    elif kind == "image/svg+xml":
        data = unquote(payload).encode()
    else:
        return f"its {kind} data is not base64"
    if kind == "image/svg+xml":
        return "" if b"<svg" in data and b"</svg>" in data else "its SVG data holds no <svg>"
    start, end = IMAGE_SIGNATURES[kind]
    if not (data.startswith(start) and data.rstrip(b"\0").endswith(end)):
        return f"its data is not a whole {kind.split('/')[1].upper()} file"
    return ""
