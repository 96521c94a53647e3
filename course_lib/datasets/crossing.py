"""Frames of the crossing (:mod:`course_lib.synthetic.crossing`) with the cars' boxes, to train
notebook 10's detector on the world it will drive in.

The cars' boxes come from the renderer's object index (``Render.obj``): the box of car ``k``
is the smallest rectangle around its visible pixels, so occluded parts and the parts outside
the frame are not in it, as in KITTI's 2D boxes.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from course_lib.datasets.procedural import ProceduralDataset, check_count
from course_lib.synthetic.crossing import GOAL_Y, Crossing, crossing_textures
from course_lib.synthetic.world import Render, render

__all__ = ["CrossingFrames", "car_boxes", "FRAMES_PER_CROSSING", "MIN_BOX_PIXELS"]

FRAMES_PER_CROSSING = 4  # consecutive items share one crossing (a layout costs a few renders)
MIN_BOX_PIXELS = 40  # a car with fewer visible pixels is not labelled (nor expected to be found)
TRAINING_SEEDS = 10**6  # crossing seeds of the frames start here: episodes use seeds below it


def car_boxes(view: Render, min_pixels: int = MIN_BOX_PIXELS) -> tuple[torch.Tensor, torch.Tensor]:
    """``(boxes (N, 4) float32 xyxy pixels, car (N,) int64)``: the box of every car (object
    ``k >= 1``) with at least ``min_pixels`` visible pixels in ``view``, and its index ``k - 1``.

    A box covers whole pixels: ``x1 = max column + 1``, so a one-pixel car is 1 px wide."""
    boxes, cars = [], []
    for k in torch.unique(view.obj).tolist():
        mask = view.obj == k
        if k < 1 or int(mask.sum()) < min_pixels:
            continue
        rows, cols = torch.nonzero(mask, as_tuple=True)
        boxes.append([cols.min(), rows.min(), cols.max() + 1, rows.max() + 1])
        cars.append(k - 1)
    return (torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            torch.tensor(cars, dtype=torch.int64))


class CrossingFrames(ProceduralDataset):
    """``num_samples`` left-camera frames of crossings, with the cars' boxes (the detection
    sample dict: ``image``, ``boxes``, ``labels``, all labels 1 = :attr:`classes` ``[0]``).

    Items ``4 c`` to ``4 c + 3`` show crossing ``TRAINING_SEEDS + c`` (seeds of their own, so no
    frame shows an episode that the notebook drives) at random times 0-8 s, from a robot
    position 4-22 m before a car it looks at, so that most frames hold a car; a frame in
    which no car shows is drawn again (up to 8 times). All crossings share the texture pool of
    the dataset's ``seed``.
    """

    classes = ("car",)

    def __init__(self, num_samples: int, size: tuple[int, int] = (128, 192), seed: int = 0, *,
                 transform=None):
        super().__init__(num_samples, size, seed, transform)
        self._atlas = crossing_textures(self.seed, self.size)

    @lru_cache(maxsize=2)
    def _crossing(self, number: int) -> Crossing:
        return Crossing(TRAINING_SEEDS + check_count("CrossingFrames", "crossing", number),
                        self.size, self._atlas)

    def __getitem__(self, index) -> dict:
        rng = self._rng(index)
        crossing = self._crossing(self._position(index) // FRAMES_PER_CROSSING)
        for _ in range(8):
            t = rng.uniform(0.0, 8.0)
            car = crossing.cars.centres(t)[rng.integers(len(crossing.cars.y))]
            position = (np.clip(car[0] + rng.uniform(-6, 6), -8, 8),
                        np.clip(car[1] - rng.uniform(4, 22), 0, GOAL_Y))
            view = render(crossing.scene(t), crossing.view(position))
            boxes, _ = car_boxes(view)
            if len(boxes):
                break
        sample = {"image": view.image, "boxes": boxes,
                  "labels": torch.ones(len(boxes), dtype=torch.int64)}
        return self._finish(sample, rng)
