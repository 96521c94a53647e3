"""For instructors: the student notebooks made from the solution sources, autograding, the site.

``python -m course_lib.instructor --help`` lists the commands; the modules are
``notebooks`` (nbgrader's markers and metadata), ``generate`` (``instructor/`` ->
``notebooks/``), ``autograde``, ``site`` (build the website) and ``site_check``.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "notebooks": ["NotebookSourceError", "student_version", "read_notebook", "write_notebook"],
    "generate": ["stale"],
    "autograde": ["autograde", "Report", "run_in_kernel", "run_in_process"],
    "site": ["build_site", "SiteError"],
    "site_check": ["check_site"],
})
