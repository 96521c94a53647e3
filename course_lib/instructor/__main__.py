"""``python -m course_lib.instructor``: the instructor's commands.

    generate            write notebooks/ from instructor/ (the student versions)
    generate --check    list the student notebooks that differ from their sources (exit 1)
    autograde FILE...   grade students' notebooks against instructor/ (exit 1 below full marks)
    site                execute every notebook and build the course's static site
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from course_lib.instructor import generate as generating
from course_lib.instructor.autograde import autograde, run_in_kernel, run_in_process


def _generate(args) -> int:
    if args.check:
        problems = generating.stale(args.source, args.out)
        print("\n".join(problems) if problems else
              f"every student notebook in {args.out} matches its source in {args.source}")
        return 1 if problems else 0
    for path in generating.generate(args.source, args.out):
        print(f"wrote {path}")
    return 0


def _autograde(args) -> int:
    run = run_in_process if args.in_process else (
        lambda cells: run_in_kernel(cells, timeout=args.timeout))
    reports = [autograde(path, source_dir=args.source, run=run) for path in args.notebooks]
    for report in reports:
        print(report.text(details=args.details))
    if args.json:
        Path(args.json).write_text(json.dumps(
            [{"notebook": r.notebook, "earned": r.earned, "points": r.points,
              "scores": {s.grade_id: s.earned for s in r.scores}} for r in reports], indent=1))
    return 0 if all(r.earned == r.points for r in reports) else 1


def parser() -> argparse.ArgumentParser:
    main = argparse.ArgumentParser(prog="python -m course_lib.instructor",
                                   description=__doc__.split("\n\n")[0])
    commands = main.add_subparsers(dest="command", required=True)
    make = commands.add_parser("generate", help="write the student notebooks from the sources")
    make.add_argument("--source", type=Path, default=generating.SOURCES)
    make.add_argument("--out", type=Path, default=generating.STUDENT_NOTEBOOKS)
    make.add_argument("--check", action="store_true", help="only report what differs")
    make.set_defaults(handle=_generate)
    grade = commands.add_parser("autograde", help="grade students' notebooks")
    grade.add_argument("notebooks", nargs="+", type=Path,
                       help="students' notebooks, named like the course's (01_cnn_basics.ipynb)")
    grade.add_argument("--source", type=Path, default=generating.SOURCES)
    grade.add_argument("--timeout", type=int, default=120, help="seconds per cell")
    grade.add_argument("--details", action="store_true", help="print each check's messages")
    grade.add_argument("--json", help="also write the scores to this JSON file")
    grade.add_argument("--in-process", action="store_true",
                       help="run the cells in this process, not in a kernel (trusted code only)")
    grade.set_defaults(handle=_autograde)
    from course_lib.instructor import site
    build = commands.add_parser("site", help="build the course's static site")
    site.add_arguments(build)
    build.set_defaults(handle=site.run)
    return main


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    return args.handle(args)


if __name__ == "__main__":
    sys.exit(main())
