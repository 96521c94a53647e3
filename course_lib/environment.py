"""Environment variables set for the length of a block, and put back as they were after it."""

from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = ["environment_set"]


@contextlib.contextmanager
def environment_set(**values: str) -> Iterator[None]:
    """Inside the block, ``os.environ[name] = value`` for each of ``values``; after it (also
    after an exception) each variable has its earlier value again, or is unset if it was."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
