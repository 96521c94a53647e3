"""Interactive figures: a drawing function behind a few ipywidgets controls.

Every figure of the notebooks that a slider explores is a plain function of ``course_lib.viz``
that returns a matplotlib figure, ``explore_aperture(image, points, *, window_sigma=2.0)``.
:func:`explore` puts controls in front of it::

    from functools import partial
    from ipywidgets import FloatSlider
    explore(partial(explore_aperture, image, points), window_sigma=FloatSlider(2.0, min=0.5, max=8))

The first figure, drawn at the controls' values, is an ordinary output of the cell, so it is
there when a notebook is executed without a browser (nbconvert, the tests) and on a static page.
Moving a control in Jupyter redraws the figure and replaces it in place.
"""

from __future__ import annotations

import ipywidgets
import matplotlib.pyplot as plt
from IPython.display import display

__all__ = ["explore"]


def explore(draw, **controls) -> None:
    """Show ``controls`` above the figure ``draw(**values)``, redrawn whenever one changes.

    Args:
        draw: a function of keyword arguments that returns a matplotlib ``Figure``; fix its
            data with ``functools.partial``.
        controls: ``name=widget``, any ipywidgets control with a ``value`` (``IntSlider``,
            ``FloatSlider``, ``FloatLogSlider``, ``Dropdown``, ...); ``draw`` gets
            ``name=widget.value``. Sliders redraw when they are released
            (``continuous_update`` is set to False), because a figure takes a moment to draw.

    Displays an ``ipywidgets.VBox`` of the controls, then the figure (``display(...,
    display_id=True)``), and closes each figure once it is displayed, so that the inline
    backend does not show it a second time. Returns nothing: a returned box would be the
    cell's value and appear twice.
    """
    if not controls:
        raise ValueError("explore needs at least one control, e.g. sigma=FloatSlider(2.0)")
    for control in controls.values():
        if "continuous_update" in control.trait_names():
            control.continuous_update = False

    def values():
        return {name: control.value for name, control in controls.items()}

    display(ipywidgets.VBox(list(controls.values())))
    figure = draw(**values())
    handle = display(figure, display_id=True)
    plt.close(figure)

    def redraw(_change):
        figure = draw(**values())
        handle.update(figure)
        plt.close(figure)

    for control in controls.values():
        control.observe(redraw, names="value")
