"""The course's website: every notebook run top to bottom and turned into a static HTML page.

One command builds the site and checks it::

    python -m course_lib.instructor.site                  # run every notebook (class preset)
    python -m course_lib.instructor.site --no-execute     # convert them with their saved outputs
    python3 -m http.server -d site                        # then open http://localhost:8000

:func:`build_site` runs each notebook in a fresh Jupyter kernel (nbclient) with
``COURSE_PRESET`` set to the chosen preset and the notebook's own folder as the working
directory, and converts it with nbconvert's ``HTMLExporter`` (the ``lab`` template): the
figures of the outputs are embedded as ``data:`` URIs, and so are the images of the markdown
cells (``embed_images``), so that a page is one self-contained file. Math is left as LaTeX for
MathJax, which the page loads from its CDN. A link between notebooks
(``[notebook 03](03_flownet.ipynb#The-correlation-layer)``) is pointed at the other notebook's
page, and each page gets a navigation bar (index, previous, next). ``index.html`` shows the
README's table of the notebooks with each name linked to its page, and ``site.json`` (the
manifest) records when and in which preset the site was built and how many figures each
page must show.

The site is written into a temporary folder next to the output folder and renamed into place
when whole, so an interrupted or failed build leaves the previous site as it was.

:func:`~course_lib.instructor.site_check.check_site` then reads the site back and lists
every broken link and missing figure.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
import secrets
import shutil
import sys
import time
from datetime import datetime
from pathlib import Path
from urllib.parse import unquote, urlsplit

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError
from nbconvert import HTMLExporter
from nbconvert.filters.markdown_mistune import markdown2html_mistune

from course_lib import config
from course_lib.instructor.site_check import FIGURE_TYPES, INDEX, MANIFEST, check_site
from course_lib.io import remove_stale_temporaries, temporary_prefix

__all__ = ["SiteError", "build_site", "read_readme", "add_arguments", "run", "main"]

REPOSITORY = Path(__file__).resolve().parents[2]
NOTEBOOKS_HEADING = "## The notebooks"
"""The README's section whose table becomes the index."""
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"
"""matplotlib's backend in the kernels: every figure becomes an image output, as in Jupyter."""


class SiteError(RuntimeError):
    """The site cannot be built: the message names the notebook or file and what went wrong."""


# ----------------------------------------------------------------------------------- building

def build_site(notebooks, out_dir, *, readme, execute: bool = True, preset: str = "class",
               timeout: int = 3600) -> dict:
    """Build the site of ``notebooks`` (``.ipynb`` paths, in teaching order) in ``out_dir``.

    With ``execute``, each notebook first runs in a fresh kernel with ``COURSE_PRESET=preset``
    (the rest of the environment, ``COURSE_DATA`` and ``OMP_NUM_THREADS`` included, is this
    process's), in its own folder, each cell for at most ``timeout`` seconds; a cell that raises
    stops the build with a :class:`SiteError` naming the notebook, the cell and the error.
    Without, the notebooks are converted with the outputs saved in them. ``readme`` is the
    README whose title and table of notebooks make the index. Returns the manifest (also
    written to ``site.json``).
    """
    notebooks = _checked_notebooks(notebooks)
    if preset not in config.PRESETS:
        raise SiteError(f"preset {preset!r} is not one of {', '.join(config.PRESETS)}")
    out_dir = Path(out_dir)
    _check_replaceable(out_dir)
    title, header, rows = read_readme(readme)
    pages = {path: f"{path.stem}.html" for path in notebooks}
    started, built = time.monotonic(), datetime.now().astimezone()
    manifest = {"title": title, "built": built.isoformat(timespec="seconds"),
                "preset": preset if execute else None, "pages": []}
    exporter = HTMLExporter(template_name="lab", embed_images=True)
    staging = _staging_folder(out_dir)
    try:
        for number, path in enumerate(notebooks):
            step = f"[{number + 1}/{len(notebooks)}] {path.name}"
            if execute:  # a line of its own: the kernel may write warnings to the terminal
                print(f"{step}: running in the preset {preset} ...", flush=True)
            notebook = _read_notebook(path)
            run_seconds = _execute(notebook, path, preset, timeout) if execute else 0.0
            converted = time.monotonic()
            neighbours = (notebooks[number - 1] if number else None,
                          notebooks[number + 1] if number + 1 < len(notebooks) else None)
            page = _notebook_page(exporter, notebook, path, pages, neighbours)
            (staging / pages[path]).write_text(page, encoding="utf-8")
            figures = _count_figures(notebook, exporter.config.NbConvertBase.display_data_priority)
            manifest["pages"].append({"page": pages[path], "notebook": path.name,
                                      "figures": figures, "seconds": round(run_seconds, 1)})
            ran = f"ran in {run_seconds:.1f} s, " if execute else ""
            print(f"{step}: {ran}converted in {time.monotonic() - converted:.1f} s, "
                  f"figures: {figures}", flush=True)
        manifest["seconds"] = round(time.monotonic() - started, 1)
        index = _index_page(title, header, rows, [pages[path] for path in notebooks], manifest)
        (staging / INDEX).write_text(index, encoding="utf-8")
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=1), encoding="utf-8")
        _replace_site(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return manifest


def _checked_notebooks(notebooks) -> list[Path]:
    """``notebooks`` as absolute paths, once each is an existing ``.ipynb`` with its own name."""
    paths = [Path(path).resolve() for path in notebooks]
    if not paths:
        raise SiteError("no notebooks to build: expected at least one .ipynb file")
    for path in paths:
        if path.suffix != ".ipynb" or not path.is_file():
            raise SiteError(f"{path}: expected an existing .ipynb notebook")
    stems = [path.stem for path in paths]
    twice = sorted({stem for stem in stems if stems.count(stem) > 1})
    if twice:
        raise SiteError(f"two notebooks would share one page: {', '.join(twice)}")
    return paths


def _check_replaceable(out_dir: Path) -> None:
    """Refuse to replace a folder that is neither empty nor a site that this module built."""
    if out_dir.exists() and not (out_dir.is_dir() and (
            (out_dir / MANIFEST).is_file() or not any(out_dir.iterdir()))):
        raise SiteError(f"{out_dir} exists and is not a site built by this command (it has no "
                        f"{MANIFEST}); choose another output folder, or delete it")


def _staging_folder(out_dir: Path) -> Path:
    """A new, empty folder next to ``out_dir`` named as course_lib.io names its temporaries."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir.parent, out_dir.name)
    staging = out_dir.parent / f"{temporary_prefix(out_dir.name)}{secrets.token_hex(4)}"
    staging.mkdir()
    return staging


def _replace_site(staging: Path, out_dir: Path) -> None:
    """Rename the finished ``staging`` folder to ``out_dir``, the previous site moved away first."""
    previous = out_dir.parent / f"{temporary_prefix(out_dir.name)}previous"
    shutil.rmtree(previous, ignore_errors=True)
    if out_dir.exists():
        os.replace(out_dir, previous)
    try:
        os.replace(staging, out_dir)
    except BaseException:
        if previous.exists():
            os.replace(previous, out_dir)
        raise
    shutil.rmtree(previous, ignore_errors=True)


def _read_notebook(path: Path) -> nbformat.NotebookNode:
    try:
        return nbformat.read(path, as_version=4)
    except (OSError, ValueError) as error:
        raise SiteError(f"{path}: not a readable notebook ({error})") from error


def _execute(notebook: nbformat.NotebookNode, path: Path, preset: str, timeout: int) -> float:
    """Run every cell of ``notebook`` (read from ``path``) in place; returns the seconds it took."""
    environment = dict(os.environ, COURSE_PRESET=preset, MPLBACKEND=INLINE_BACKEND)
    client = NotebookClient(notebook, timeout=timeout,
                            resources={"metadata": {"path": str(path.parent)}})
    started = time.monotonic()
    try:
        client.execute(env=environment)
    except CellExecutionError as error:
        raised = f"{error.ename}: {error.evalue}" if error.evalue else error.ename
        raise SiteError(f"{path}: {_failed_cell(notebook)} raised {raised}") from error
    except (CellTimeoutError, DeadKernelError) as error:
        raise SiteError(f"{path}: {error}") from error
    return time.monotonic() - started


def _failed_cell(notebook: nbformat.NotebookNode) -> str:
    """``cell 7 (`train(model)`)``: the last cell with an error output (no later cell ran)."""
    for number, cell in reversed(list(enumerate(notebook.cells, start=1))):
        if any(output.output_type == "error" for output in cell.get("outputs", [])):
            first_line = cell.source.strip().splitlines()[0] if cell.source.strip() else ""
            return f"cell {number} (`{first_line}`)"
    return "a cell"


def _count_figures(notebook: nbformat.NotebookNode, priority: list[str]) -> int:
    """How many outputs the page shows as a figure: those whose shown type is an image.

    The exporter shows each output's first type in ``priority``, so an output that also holds
    ``text/html`` shows no figure.
    """
    count = 0
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            shown = next((kind for kind in priority if kind in data), None)
            count += shown in FIGURE_TYPES
    return count


def _notebook_page(exporter: HTMLExporter, notebook: nbformat.NotebookNode, path: Path,
                   pages: dict[Path, str], neighbours: tuple[Path | None, Path | None]) -> str:
    """The HTML page of ``notebook``: its links to other notebooks pointed at their pages."""
    resources = {"metadata": {"name": _notebook_title(notebook, path),
                              "path": str(path.parent)}}
    page, _ = exporter.from_notebook_node(notebook, resources=resources)
    page = _link_pages(page, path.parent, pages)
    previous, following = (pages[neighbour] if neighbour else None for neighbour in neighbours)
    return _add_navigation(page, _navigation(previous, following))


def _notebook_title(notebook: nbformat.NotebookNode, path: Path) -> str:
    """The notebook's first ``# `` heading, else its file name without ``.ipynb``."""
    for cell in notebook.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.startswith("# "):
                    return line[2:].strip()
    return path.stem


HREF = re.compile(r"""(\bhref=)(["'])(.*?)\2""")


def _link_pages(page: str, folder: Path, pages: dict[Path, str]) -> str:
    """``page`` with every relative ``href`` to one of the site's notebooks sent to its page.

    ``03_flownet.ipynb#Training`` (relative to the notebook's ``folder``) becomes
    ``03_flownet.html#Training``; a link to a notebook outside the site stays as it is, and
    :func:`check_site` reports it.
    """
    def relink(match: re.Match) -> str:
        target, hash_sign, fragment = match[3].partition("#")
        parts = urlsplit(html.unescape(target))
        if parts.scheme or parts.netloc or not parts.path.endswith(".ipynb"):
            return match[0]
        notebook = (folder / unquote(parts.path)).resolve()
        if notebook not in pages:
            return match[0]
        return f"{match[1]}{match[2]}{pages[notebook]}{hash_sign}{fragment}{match[2]}"
    return HREF.sub(relink, page)


NAVIGATION_STYLE = ("display:flex; gap:2em; padding:0.6em 1.5em; font-family:sans-serif; "
                    "background:#f4f4f4; border-block:1px solid #ccc")


def _navigation(previous: str | None, following: str | None) -> str:
    """The bar of links to the index and to the previous and next pages (page file names)."""
    links = [f'<a href="{INDEX}">Index</a>']
    if previous:
        links.append(f'<a href="{previous}" rel="prev">&larr; {Path(previous).stem}</a>')
    if following:
        links.append(f'<a href="{following}" rel="next">{Path(following).stem} &rarr;</a>')
    return f'<nav class="course-nav" style="{NAVIGATION_STYLE}">{"".join(links)}</nav>'


def _add_navigation(page: str, navigation: str) -> str:
    """``page`` with ``navigation`` at the top and the bottom of its body."""
    opening = re.search(r"<body[^>]*>", page)
    closing = page.rfind("</body>")
    if opening is None or closing < opening.end():
        raise SiteError("nbconvert's page has no <body> element to put the navigation in: "
                        "has the lab template changed?")
    return (page[:opening.end()] + navigation + page[opening.end():closing] + navigation
            + page[closing:])


def read_readme(path) -> tuple[str, list[str], list[list[str]]]:
    """``(title, header, rows)`` of the README at ``path``: its ``# `` title and the table under
    ``## The notebooks`` (notebook, what it teaches, tiny, class times), each cell as markdown.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as error:
        raise SiteError(f"{path}: cannot read the README ({error})") from error
    title = next((line[2:].strip() for line in lines if line.startswith("# ")), None)
    if title is None or NOTEBOOKS_HEADING not in lines:
        raise SiteError(f"{path}: expected a '# ' title and a '{NOTEBOOKS_HEADING}' section")
    section = lines[lines.index(NOTEBOOKS_HEADING) + 1:]
    section = section[:next((n for n, line in enumerate(section) if line.startswith("## ")),
                            len(section))]
    start = next((n for n, line in enumerate(section) if line.startswith("|")), None)
    table = []
    for line in section[start:] if start is not None else []:
        if not line.startswith("|"):
            break
        table.append([cell.strip() for cell in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
    if len(table) < 3 or not set("".join(table[1])) <= set("-: "):
        raise SiteError(f"{path}: expected a markdown table (a header, a |---| line and a row "
                        f"per notebook) under '{NOTEBOOKS_HEADING}'")
    return title, table[0], table[2:]


INDEX_TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
body {{ font-family: sans-serif; max-width: 70em; margin: 2em auto; padding: 0 1em;
       line-height: 1.4; }}
table {{ border-collapse: collapse; }}
th, td {{ border: 1px solid #ccc; padding: 0.4em 0.6em; vertical-align: top; text-align: left; }}
th {{ background: #f4f4f4; }}
td:first-child {{ white-space: nowrap; }}
.built {{ color: #555; }}
</style>
</head>
<body>
<h1>{title}</h1>
{table}
{others}
<p class="built">{built}</p>
</body>
</html>
"""


def _index_page(title: str, header: list[str], rows: list[list[str]], pages: list[str],
                manifest: dict) -> str:
    """The index: the README's table with each notebook's name linked to its page."""
    lines = [_table_line(header), _table_line(["---"] * len(header))]
    linked = set()
    for row in rows:
        page = f"{row[0].strip('` ')}.html"
        if page in pages:
            row = [f"[{row[0]}]({page})"] + row[1:]
            linked.add(page)
        lines.append(_table_line(row))
    others = ", ".join(f'<a href="{page}">{html.escape(Path(page).stem)}</a>'
                       for page in pages if page not in linked)
    when = datetime.fromisoformat(manifest["built"]).strftime("%Y-%m-%d %H:%M %Z")
    if manifest["preset"] is None:
        built = (f"Converted on {when} without running the notebooks: the outputs are the ones "
                 f"saved in them.")
    else:
        built = (f"Built on {when} in the preset <code>{manifest['preset']}</code>: every "
                 f"notebook ran top to bottom in a fresh kernel.")
    table = markdown2html_mistune("\n".join(lines))
    others = f"<p>Also built: {others}</p>" if others else ""
    return INDEX_TEMPLATE.format(title=html.escape(title), table=table, others=others, built=built)


def _table_line(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


# ------------------------------------------------------------------------------- command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the ``site`` command (also ``python -m course_lib.instructor site``)."""
    parser.add_argument("notebooks", nargs="*", type=Path,
                        help="the notebooks, in order (default: notebooks/*.ipynb of the "
                             "repository)")
    parser.add_argument("--out", type=Path, default=Path("site"),
                        help="the site's folder, replaced when the build succeeds (default: site)")
    parser.add_argument("--preset", choices=config.PRESETS, default=config.DEFAULT_PRESET,
                        help="COURSE_PRESET of the kernels (default: %(default)s)")
    parser.add_argument("--no-execute", action="store_true",
                        help="convert the notebooks with the outputs saved in them")
    parser.add_argument("--check-only", action="store_true",
                        help="check the site in --out without building it")
    parser.add_argument("--readme", type=Path, default=REPOSITORY / "README.md",
                        help="the README whose table of notebooks makes the index")
    parser.add_argument("--timeout", type=int, default=3600,
                        help="seconds one cell may run (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    """Build (unless ``--check-only``), check and summarise; the exit status: 0 when the site
    has no problem, 1 when it has, 2 when the build failed."""
    if not args.check_only:
        notebooks = args.notebooks or sorted((REPOSITORY / "notebooks").glob("*.ipynb"))
        try:
            build_site(notebooks, args.out, readme=args.readme, execute=not args.no_execute,
                       preset=args.preset, timeout=args.timeout)
        except SiteError as error:
            print(f"site: the build failed, {args.out} is unchanged: {error}", file=sys.stderr)
            return 2
    problems = check_site(args.out)
    for problem in problems:
        print(problem)
    print(_summary(Path(args.out), problems))
    return 1 if problems else 0


def _summary(out_dir: Path, problems: list[str]) -> str:
    """One line: pages, figures, when, the preset and how long the build took."""
    try:
        manifest = json.loads((out_dir / MANIFEST).read_text(encoding="utf-8"))
        pages = manifest["pages"]
        how = (f"in the preset {manifest['preset']}" if manifest["preset"]
               else "without running the notebooks")
        built = (f"{len(pages)} pages, {sum(page['figures'] for page in pages)} figures, built "
                 f"{how} on {manifest['built']} in {manifest['seconds']:.0f} s")
    except (OSError, ValueError, KeyError, TypeError):
        built = "no readable manifest"
    return f"{out_dir}: {built}; {len(problems) or 'no'} problems"


def main(argv=None) -> int:
    """``python -m course_lib.instructor.site [notebooks ...] [--out site] [--preset class]``."""
    parser = argparse.ArgumentParser(prog="python -m course_lib.instructor.site",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
