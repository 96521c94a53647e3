"""Training curves: loss and every validation metric over epochs, of one run or several."""

from __future__ import annotations

import matplotlib.pyplot as plt

__all__ = ["plot_history", "plot_histories"]


def plot_history(history, title: str | None = None, log_loss: bool = False):
    """Plot a :class:`course_lib.train.History`: losses on the left, each metric beside them.

    The best epoch (the weights the model keeps) is marked with a dashed line.
    Returns the matplotlib figure.
    """
    epochs = history["epoch"]
    metric_names = [k for k in history.keys() if k.startswith("val_") and k != "val_loss"]
    fig, axes = plt.subplots(1, 1 + len(metric_names), figsize=(4.5 * (1 + len(metric_names)), 3.4),
                             squeeze=False)
    loss_axis = axes[0, 0]
    loss_axis.plot(epochs, history["train_loss"], "o-", label="train")
    loss_axis.plot(epochs, history["val_loss"], "s-", label="validation")
    loss_axis.set(xlabel="epoch", ylabel="loss", title="loss")
    if log_loss:
        loss_axis.set_yscale("log")
    for axis, name in zip(axes[0, 1:], metric_names):
        axis.plot(epochs, history[name], "s-", color="tab:green")
        axis.set(xlabel="epoch", ylabel=name[4:], title=f"validation {name[4:]}")
    for axis in axes[0]:
        if history.best_epoch is not None:
            axis.axvline(history.best_epoch, color="grey", linestyle="--", linewidth=1,
                         label="best epoch")
        axis.grid(alpha=0.3)
    loss_axis.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_histories(histories: dict, column: str = "val_loss", ax=None, title: str | None = None,
                   log: bool = False):
    """One column (default the validation loss) of several runs over their epochs, on one axis:
    ``histories`` maps a label to a :class:`course_lib.train.History`; each run's best epoch
    (the weights it keeps) is a dot. Returns the axis."""
    if ax is None:
        ax = plt.subplots(figsize=(5.5, 3.6))[1]
    for label, history in histories.items():
        line, = ax.plot(history["epoch"], history[column], label=label)
        if history.best_epoch is not None:
            ax.plot(history.best_epoch, history[column][history.best_epoch - 1], "o",
                    color=line.get_color())
    ax.set(xlabel="epoch", ylabel=column.replace("_", " "), title=title or column)
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return ax
