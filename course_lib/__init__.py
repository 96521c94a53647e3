"""course_lib: the library of the course "Seeing motion and depth with CNNs".

Import what you need from its subpackages, e.g.::

    from course_lib import config, train
    from course_lib.datasets import FlyingShapes
    from course_lib.models import FlowNetS
    from course_lib.metrics import epe, evaluate_flow

Nothing is imported until it is used (module ``__getattr__``, PEP 562), so that
``import course_lib`` stays fast, and ``course_lib.datasets`` (any submodule) works after
``import course_lib``.
"""

import importlib
import importlib.util

__version__ = "0.1.0"

__all__ = ["checks", "classical", "config", "datasets", "detection", "experiments", "geometry",
           "io", "losses", "metrics", "models", "planning", "speed", "synthetic", "tables",
           "train", "transforms", "viz"]
"""The parts that a notebook or an assignment uses. The plumbing under them (``conventions``,
``fingerprint``, ``checkpoints``, ``distributed``, ``estimates``) is reached the same way,
``course_lib.fingerprint``, but is not part of the face."""


def __getattr__(name: str):
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
