"""Depth models x training losses, tested on held-out images: the tables of notebook 04.

A :class:`DepthComparison` holds one row per (model, training loss) run: its test metrics and
its training time. It prints them as the depth report's Table 1 (the runs trained with
smooth-L1, under the test metrics of :data:`REPORT_COLUMNS`), as models x training losses under
one metric, and as every run under the eight standard metrics, each through
:func:`course_lib.tables.format_table`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from course_lib.metrics.depth import METRIC_NAMES
from course_lib.tables import format_table

__all__ = ["REPORT_COLUMNS", "DepthComparison"]

REPORT_COLUMNS = [("abs_rel", "L1 (abs rel)", ".4f"), ("sq_rel", "L2 (sq rel)", ".4f"),
                  ("smooth_l1", "smooth-L1", ".4f")]
"""The columns of the report's Table 1: ``(row key, heading, format)``.

The report's names mapped to the course's metrics: its "absolute relative difference" (L_1) and
"mean squared relative difference" (L_2) are abs rel and sq rel, its smooth-L1 test loss is
:func:`course_lib.losses.depth.smooth_l1_per_image` with ``CODE_BETA`` = 1 (what
``part_A/train.py`` ran; its text states beta = 2, ``part_B/train.py`` ran 2). Its equations 1-2
write plain mean ``|e|`` and ``e^2``, but its numbers cannot be both of the same errors
(mean ``e^2 >= (mean |e|)^2``, while the baseline's L_2, 6.42, is below ``3.76^2``), so its
names decide."""


@dataclass
class DepthComparison:
    """Test-set results of depth runs, one row per (model, training loss).

    ``report_models``: the models of the report's Table 1, in its order; ``beta``: the
    smooth-L1 threshold (metres) of the runs trained with ``"smooth-L1"`` and of the test
    smooth-L1. A row holds ``model``, ``loss``, the test scores (:data:`METRIC_NAMES` and
    ``smooth_l1``) and ``seconds``, the training wall time.
    """

    report_models: tuple[str, ...]
    beta: float
    rows: list[dict] = field(default_factory=list)
    models: dict = field(default_factory=dict)  # (model, loss) -> trained nn.Module
    histories: dict = field(default_factory=dict)  # (model, loss) -> its training History
    wall_seconds: float = 0.0  # training (or reloading) and testing all runs, this session

    def add(self, model: str, loss: str, trained, history, scores: dict[str, float]) -> None:
        """One run: the ``trained`` network, its ``history`` (with ``seconds``, the training
        wall time, also when reloaded) and its test ``scores``."""
        self.rows.append({"model": model, "loss": loss, **scores, "seconds": history.seconds})
        self.models[(model, loss)] = trained
        self.histories[(model, loss)] = history

    def get(self, model: str, loss: str) -> dict:
        """The row of one run: ``metric -> value`` plus ``seconds`` (training wall time)."""
        for row in self.rows:
            if row["model"] == model and row["loss"] == loss:
                return row
        raise KeyError(f"no run of {model!r} with loss {loss!r} in this comparison")

    def best_loss(self, model: str, metric: str = "rmse") -> str:
        """The loss that gave ``model`` its best (lowest) ``metric``."""
        runs = [row for row in self.rows if row["model"] == model]
        return min(runs, key=lambda row: row[metric])["loss"]

    def report_table(self) -> str:
        """The layout of the report's Table 1 ("Results using various metrics"): one row per
        model of ``report_models`` trained with smooth-L1, its test scores in the columns of
        :data:`REPORT_COLUMNS`."""
        smooth_runs = {row["model"]: row for row in self.rows if row["loss"] == "smooth-L1"}
        rows = [smooth_runs[model] for model in self.report_models if model in smooth_runs]
        return format_table(rows, [("model", "model", ""), *REPORT_COLUMNS],
                            title=f"trained with smooth-L1 (beta = {self.beta:g}), tested on "
                                  f"held-out rooms")

    def loss_table(self, metric: str = "rmse") -> str:
        """Models x training losses, the report's first experiment (which it describes but does
        not tabulate): one row per model, one column per training loss, cells = test ``metric``
        (``-`` where that pair was not run)."""
        losses = list(dict.fromkeys(row["loss"] for row in self.rows))
        scores = {(row["model"], row["loss"]): row[metric] for row in self.rows}
        rows = [{"model": model, **{loss: scores.get((model, loss)) for loss in losses}}
                for model in dict.fromkeys(row["model"] for row in self.rows)]
        return format_table(rows, [("model", f"test {metric}", ""),
                                   *((loss, loss, ".4f") for loss in losses)])

    def metrics_table(self) -> str:
        """Every run with the eight standard metrics and its training time."""
        return format_table(self.rows, [("model", "model", ""), ("loss", "loss", ""),
                                        *((name, name, ".4f") for name in METRIC_NAMES),
                                        ("seconds", "train s", ".1f")])
