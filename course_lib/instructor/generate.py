"""Make the student notebooks (``notebooks/``) from the instructor sources (``instructor/``).

``python -m course_lib.instructor generate`` writes them; ``--check`` only reports the ones
that differ from what it would write (the tests run this check, so a student notebook edited by
hand, or a source edited without generating, fails CI).
"""

from __future__ import annotations

from pathlib import Path

from course_lib.instructor.notebooks import (notebook_json, read_notebook, student_version,
                                             write_notebook)

__all__ = ["REPOSITORY", "SOURCES", "STUDENT_NOTEBOOKS", "sources", "generate", "stale"]

REPOSITORY = Path(__file__).resolve().parents[2]
SOURCES, STUDENT_NOTEBOOKS = REPOSITORY / "instructor", REPOSITORY / "notebooks"


def sources(source_dir=SOURCES) -> list[Path]:
    """The instructor notebooks, in teaching order; an error if there are none."""
    found = sorted(Path(source_dir).glob("*.ipynb"))
    if not found:
        raise FileNotFoundError(f"no instructor notebooks (*.ipynb) in {source_dir}")
    return found


def generate(source_dir=SOURCES, out_dir=STUDENT_NOTEBOOKS) -> list[Path]:
    """Write the student version of every source into ``out_dir``; return the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for source in sources(source_dir):
        target = out_dir / source.name
        write_notebook(target, student_version(read_notebook(source), source.name))
        written.append(target)
    return written


def stale(source_dir=SOURCES, out_dir=STUDENT_NOTEBOOKS) -> list[str]:
    """The student notebooks that are missing or differ from their generated version, and
    the notebooks in ``out_dir`` that have no source."""
    out_dir, problems = Path(out_dir), []
    names = set()
    for source in sources(source_dir):
        names.add(source.name)
        target = out_dir / source.name
        expected = notebook_json(student_version(read_notebook(source), source.name))
        if not target.exists():
            problems.append(f"{target}: missing (generate it from {source})")
        elif target.read_text(encoding="utf-8") != expected:
            problems.append(f"{target}: differs from the version generated from {source}")
    problems += [f"{extra}: has no instructor source in {source_dir}"
                 for extra in sorted(out_dir.glob("*.ipynb")) if extra.name not in names]
    return problems
