"""The course's site (course_lib.instructor.site): built from tiny notebooks, checked, then broken.

The notebooks run in real kernels, so this file takes a few seconds per notebook.
"""

import base64
import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import nbformat
import numpy as np
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from course_lib.instructor import site, site_check

REPOSITORY = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

README = """# A tiny course

Some words before the table.

## The notebooks

| notebook | what it teaches | tiny (tests) | class, from scratch / cached |
|---|---|---|---|
| `01_first` | a figure, a link and an image | 1 s | 2 s / 1 s |
| `02_second` | a heading to link to | 1 s | 2 s / 1 s |

## Presets

| preset | for |
|---|---|
| `tiny` | tests |
"""


def write_notebook(path: Path, *cells) -> Path:
    nbformat.write(new_notebook(cells=list(cells)), path)
    return path


@pytest.fixture(scope="module")
def course(tmp_path_factory):
    """Two tiny notebooks, an image beside them and a README, in a fresh folder."""
    folder = tmp_path_factory.mktemp("course")
    data = folder / "data"
    plt.imsave(folder / "square.png", np.tile([1.0, 0.0, 0.0], (4, 4, 1)))
    first = write_notebook(
        folder / "01_first.ipynb",
        new_markdown_cell("# First steps\n\nSee [the method](02_second.ipynb#The-method) and "
                          "this square:\n\n![a red square](square.png)"),
        new_code_cell("import os\n"
                      "assert os.environ['COURSE_PRESET'] == 'tiny', os.environ['COURSE_PRESET']\n"
                      f"assert os.environ['COURSE_DATA'] == {str(data)!r}\n"
                      "assert os.path.isfile('square.png')  # run in the notebook's folder"),
        new_code_cell("import matplotlib.pyplot as plt\nplt.plot([0, 1], [1, 0])\nplt.show()"),
    )
    second = write_notebook(
        folder / "02_second.ipynb",
        new_markdown_cell("# Second steps\n\nBack to [notebook 01](01_first.ipynb).\n\n"
                          "## The method\n\nSquare it: $x^2$."),
        new_code_cell("print(1 + 1)"),
    )
    readme = folder / "README.md"
    readme.write_text(README, encoding="utf-8")
    return SimpleNamespace(folder=folder, data=data, notebooks=[first, second], readme=readme)


@pytest.fixture(scope="module")
def built(course, tmp_path_factory):
    """The site of ``course``, executed in the tiny preset while the caller's preset is class."""
    out = tmp_path_factory.mktemp("built") / "site"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("COURSE_PRESET", "class")
        patch.setenv("COURSE_DATA", str(course.data))
        manifest = site.build_site(course.notebooks, out, readme=course.readme, execute=True,
                                   preset="tiny", timeout=120)
    return SimpleNamespace(out=out, manifest=manifest)


class Elements(HTMLParser):
    """Every start tag of a page, as ``(tag, attributes)``."""

    def __init__(self, text: str):
        super().__init__()
        self.tags = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def elements(path: Path, tag: str) -> list[dict]:
    return [attrs for name, attrs in Elements(path.read_text(encoding="utf-8")).tags
            if name == tag]


def test_every_notebook_gets_a_page_and_the_manifest_counts_its_figures(built):
    assert sorted(path.name for path in built.out.iterdir()) == [
        "01_first.html", "02_second.html", "index.html", "site.json"]
    manifest = json.loads((built.out / "site.json").read_text())
    assert manifest == built.manifest
    assert manifest["preset"] == "tiny"
    assert [(page["page"], page["figures"]) for page in manifest["pages"]] == [
        ("01_first.html", 1), ("02_second.html", 0)]


def test_the_built_site_has_no_problem(built):
    assert site_check.check_site(built.out) == []


def test_the_figure_and_the_markdown_image_are_embedded_as_whole_pngs(built):
    sources = [attrs["src"] for attrs in elements(built.out / "01_first.html", "img")]
    assert len(sources) == 2  # the square of the markdown cell, then the plot
    for source in sources:
        assert source.startswith("data:image/png;base64,")
        data = base64.b64decode(source.partition(",")[2], validate=True)
        assert data.startswith(PNG_SIGNATURE) and data.endswith(b"IEND\xaeB`\x82")


def test_a_link_between_notebooks_points_to_the_page_and_its_heading(built):
    links = [attrs["href"] for attrs in elements(built.out / "01_first.html", "a")]
    assert "02_second.html#The-method" in links
    assert not [link for link in links if ".ipynb" in link]
    ids = {attrs.get("id") for _, attrs in Elements(
        (built.out / "02_second.html").read_text(encoding="utf-8")).tags}
    assert "The-method" in ids
    back = [attrs["href"] for attrs in elements(built.out / "02_second.html", "a")]
    assert "01_first.html" in back


def test_each_page_links_the_index_and_its_neighbours(built):
    first = {attrs["href"] for attrs in elements(built.out / "01_first.html", "a")}
    second = {attrs["href"] for attrs in elements(built.out / "02_second.html", "a")}
    assert {"index.html", "02_second.html"} <= first
    assert {"index.html", "01_first.html"} <= second


def test_the_index_shows_the_readme_table_linked_and_the_preset(built):
    index = (built.out / "index.html").read_text(encoding="utf-8")
    assert "<h1>A tiny course</h1>" in index
    assert '<a href="01_first.html"><code>01_first</code></a>' in index
    assert "a heading to link to" in index and "<td>2 s / 1 s</td>" in index
    assert "<code>tiny</code>" in index
    assert "tests" not in index.partition("</table>")[2]  # the next section's table stays out


def replace(page: str, old: str, new: str):
    def breaks(out: Path):
        text = (out / page).read_text(encoding="utf-8")
        broken = re.sub(old, new, text)
        assert broken != text, f"{old!r} is not in {page}"
        (out / page).write_text(broken, encoding="utf-8")
    return breaks


def delete(page: str):
    return lambda out: (out / page).unlink()


BREAKAGES = {
    "a link to a missing page": (replace("01_first.html", r'"02_second\.html#The-method"',
                                         '"03_missing.html"'),
                                 ["01_first.html", "03_missing.html", "not in the site"]),
    "a fragment without its heading": (replace("01_first.html", "#The-method", "#No-such"),
                                       ["01_first.html", "02_second.html", "'No-such'"]),
    "an img with an empty src": (replace("02_second.html", "</body>", '<img src=""></body>'),
                                 ["02_second.html", "empty src"]),
    "a figure removed": (replace("01_first.html",
                                 r'(<div class="jp-RenderedImage[^>]*>\s*)<img[^>]*>', r"\1"),
                         ["01_first.html", "shows 0 figures", "1 image outputs"]),
    "a truncated png": (replace("01_first.html", r"(data:image/png;base64,.{100})[^\"]*", r"\1"),
                        ["01_first.html", "not a whole PNG"]),
    "an image left outside": (replace("02_second.html", "</body>",
                                      '<img src="https://example.org/a.png"></body>'),
                              ["02_second.html", "not embedded"]),
    "the index missing a page": (replace("index.html", r'<a href="02_second\.html">(.*?)</a>',
                                         r"\1"),
                                 ["index.html", "does not link the page 02_second.html"]),
    "a page deleted": (delete("02_second.html"), ["02_second.html: the page is missing"]),
    "no manifest": (delete("site.json"), ["site.json"]),
}


@pytest.mark.parametrize("breakage", BREAKAGES)
def test_the_check_reports_a_broken_site(built, tmp_path, breakage):
    breaks, words = BREAKAGES[breakage]
    out = shutil.copytree(built.out, tmp_path / "site")
    breaks(out)
    problems = site_check.check_site(out)
    assert any(all(word in problem for word in words) for problem in problems), problems


def test_without_execution_the_command_converts_the_saved_outputs(course, tmp_path, capsys):
    out = tmp_path / "site"
    status = site.main(["--no-execute", "--out", str(out), "--readme", str(course.readme),
                        *map(str, course.notebooks)])
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert "2 pages, 0 figures, built without running the notebooks" in printed
    assert "without running the notebooks" in (out / "index.html").read_text(encoding="utf-8")
    assert json.loads((out / "site.json").read_text())["preset"] is None
    (out / "02_second.html").unlink()
    assert site.main(["--check-only", "--out", str(out)]) == 1
    assert "02_second.html: the page is missing" in capsys.readouterr().out


def test_a_failing_notebook_stops_the_build_and_leaves_the_previous_site(course, tmp_path):
    out = tmp_path / "site"
    site.build_site(course.notebooks, out, readme=course.readme, execute=False)
    previous = {path.name: path.read_bytes() for path in out.iterdir()}
    broken = write_notebook(tmp_path / "03_broken.ipynb",
                            new_markdown_cell("# Broken"), new_code_cell("x = 1"),
                            new_code_cell("raise ValueError('the data root is empty')"))
    with pytest.raises(site.SiteError) as raised:
        # first, so that the build must stop before it runs the others
        site.build_site([broken, *course.notebooks], out, readme=course.readme, execute=True,
                        preset="tiny", timeout=120)
    message = str(raised.value)
    assert "03_broken.ipynb" in message and "cell 3" in message
    assert "ValueError: the data root is empty" in message
    assert {path.name: path.read_bytes() for path in out.iterdir()} == previous
    assert sorted(path.name for path in tmp_path.iterdir()) == ["03_broken.ipynb", "site"]


def test_the_build_refuses_to_replace_a_folder_that_is_not_a_site(course, tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(site.SiteError, match="is not a site built by this command"):
        site.build_site(course.notebooks, tmp_path, readme=course.readme, execute=False)
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_the_real_readme_lists_the_ten_notebooks_in_order():
    title, header, rows = site.read_readme(REPOSITORY / "README.md")
    assert title == "Seeing motion and depth with CNNs"
    assert header[:2] == ["notebook", "what it teaches"] and len(header) == 4
    names = [row[0].strip("`") for row in rows]
    assert len(rows) == 10 and all(len(row) == 4 for row in rows)
    assert [name[:3] for name in names] == [f"{number:02d}_" for number in range(1, 11)]
    assert names == sorted(path.stem for path in (REPOSITORY / "notebooks").glob("*.ipynb"))
