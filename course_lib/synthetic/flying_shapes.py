"""Flying shapes: textured 2D layers with their own affine motions, for optical flow.

The recipe of Flying Chairs (Dosovitskiy et al., "FlowNet: Learning Optical Flow with
Convolutional Networks", ICCV 2015, Sec. 4.2): a textured background with its own affine
motion and several textured objects in front of it, each with its own affine motion
(translation, rotation, scaling), stacked in depth order. We use ellipses, star-shaped
polygons and blocky chair silhouettes as objects: anything with a sharp boundary.

Every layer ``L`` lives in its own texture coordinates ``q`` and is placed in frame ``t`` by
an affine map ``A_{t,L}`` (a ``2 x 3`` matrix, ``p = A_{t,L} [q; 1]``). Rendering is *inverse
mapping*: pixel ``p`` of frame ``t`` shows the texture at ``q = A_{t,L}^{-1}(p)`` of the top-most
layer whose mask covers that ``q``. The ground-truth flow is therefore exact: for a pixel ``p``
of frame 1 whose top-most layer is ``L``,

.. math:: f(p) = A_{2,L}\\left(A_{1,L}^{-1}(p)\\right) - p .

The point is *occluded* when another layer is top-most at its position ``p + f(p)`` in frame 2,
and *valid* when it is not occluded and ``p + f(p)`` lies inside frame 2.

Masks are looked up with nearest-neighbour rounding in texture coordinates, both to draw the
frames and to decide occlusion, so the picture and the labels agree pixel for pixel. Textures
are sampled bilinearly; outside its texture a layer repeats the texture's border pixels, so
every layer is defined on the whole plane.

Arrays here are numpy in the natural layout (images ``(H, W, 3)`` float32 in ``[0, 1]``, flow
``(H, W, 2)`` float32 in pixels, masks ``(H, W)`` bool); the torch ``Dataset`` is
``course_lib.datasets.flying_shapes.FlyingShapes``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from course_lib.synthetic.textures import random_texture

__all__ = ["SHAPE_KINDS", "Layer", "FlyingShapesOptions", "similarity", "top_layer",
           "render_layers", "shape_mask", "random_layers", "generate"]

SHAPE_KINDS = ("ellipse", "polygon", "chair")


@dataclass(frozen=True)
class Layer:
    """One textured layer of a scene.

    Attributes:
        texture: ``(h, w, 3)`` float32 RGB in ``[0, 1]``, indexed by texture coordinates ``q``.
        mask: ``(h, w)`` bool, where the layer exists; ``None`` covers the whole plane
            (the background).
        affine1: ``(2, 3)`` map from texture coordinates to frame-1 pixels.
        affine2: ``(2, 3)`` map from texture coordinates to frame-2 pixels.
    """

    texture: np.ndarray
    mask: np.ndarray | None
    affine1: np.ndarray
    affine2: np.ndarray


@dataclass(frozen=True)
class FlyingShapesOptions:
    """How a random flying-shapes scene is drawn (all motions are between frame 1 and frame 2).

    Attributes:
        max_translation: pixels; each component of an object's translation is uniform in
            ``[-max_translation, max_translation]`` (the background's in half that range).
            A large value gives "large displacements".
        max_rotation: degrees; an object rotates about its centre by a uniform angle in
            ``[-max_rotation, max_rotation]`` (the background by half of it).
        max_scale_change: an object is scaled about its centre by a factor uniform in
            ``[1 - max_scale_change, 1 + max_scale_change]`` (the background by half of it).
        num_shapes: ``(low, high)``, inclusive range of the number of objects.
        photo_probability: chance that a texture is a crop of a real photo, else procedural.
        brightness_change: gain on frame 2, ``image2 <- clip((1 + g) image2, 0, 1)``; shows the
            failure of brightness constancy. ``0`` leaves frame 2 alone.
        noise_std: standard deviation of the Gaussian noise added to both frames (then clipped).
    """

    max_translation: float = 8.0
    max_rotation: float = 10.0
    max_scale_change: float = 0.1
    num_shapes: tuple[int, int] = (3, 6)
    photo_probability: float = 0.6
    brightness_change: float = 0.0
    noise_std: float = 0.0

    def __post_init__(self):
        low, high = self.num_shapes
        reals = (self.max_translation, self.max_rotation, self.max_scale_change,
                 self.photo_probability, self.brightness_change, self.noise_std)
        checks = [
            (all(np.isfinite(value) for value in reals), "finite numbers (no NaN or inf)"),
            (self.max_translation >= 0, "max_translation >= 0"),
            (0 <= self.max_rotation <= 180, "0 <= max_rotation <= 180 (degrees)"),
            (0 <= self.max_scale_change < 1, "0 <= max_scale_change < 1"),
            (0 <= low <= high, "num_shapes = (low, high) with 0 <= low <= high"),
            (0 <= self.photo_probability <= 1, "0 <= photo_probability <= 1"),
            (self.brightness_change > -1, "brightness_change > -1 (a gain 1 + g > 0)"),
            (self.noise_std >= 0, "noise_std >= 0"),
        ]
        for ok, expected in checks:
            if not ok:
                raise ValueError(f"FlyingShapesOptions expects {expected}, got {self}")


def _homogeneous(affine: np.ndarray) -> np.ndarray:
    """``(2, 3)`` affine map -> ``(3, 3)`` matrix, so that maps compose by ``@``."""
    return np.vstack([affine, [0.0, 0.0, 1.0]])


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The ``(2, 3)`` map ``p -> outer(inner(p))``."""
    return (_homogeneous(outer) @ _homogeneous(inner))[:2]


def similarity(center, angle_deg: float, scale: float, translation=(0.0, 0.0)) -> np.ndarray:
    """``(2, 3)`` map ``p -> c + t + s R(angle) (p - c)``: rotate and scale about ``c``, then shift.

    ``R`` rotates counter-clockwise *as displayed* (image ``y`` points down), the convention of
    ``cv2.getRotationMatrix2D``.
    """
    theta = np.deg2rad(angle_deg)
    cos, sin = scale * np.cos(theta), scale * np.sin(theta)
    linear = np.array([[cos, sin], [-sin, cos]])
    center = np.asarray(center, np.float64)
    offset = center + np.asarray(translation, np.float64) - linear @ center
    return np.hstack([linear, offset[:, None]])


def _apply(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a ``(2, 3)`` map to float32 points ``(H, W, 2)`` given as ``(x, y)``."""
    return cv2.transform(points, affine)


def _covers(layer: Layer, affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether ``layer`` placed by ``affine`` covers the pixel points ``(H, W, 2)`` (nearest)."""
    if layer.mask is None:
        return np.ones(points.shape[:2], bool)
    texture_points = _apply(cv2.invertAffineTransform(affine), points)
    hit = cv2.remap(layer.mask.view(np.uint8), texture_points, None, cv2.INTER_NEAREST,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return hit.view(bool)


def top_layer(layers: list[Layer], points: np.ndarray, frame: int) -> np.ndarray:
    """Index of the top-most layer at the pixel points ``(H, W, 2)`` of ``frame`` (1 or 2).

    Layers are listed back to front; a later layer hides an earlier one. Points not covered
    by any layer get ``-1``.
    """
    label = np.full(points.shape[:2], -1, np.intp)
    for index, layer in enumerate(layers):
        label[_covers(layer, layer.affine1 if frame == 1 else layer.affine2, points)] = index
    return label


def _draw(layers: list[Layer], label: np.ndarray, frame: int) -> np.ndarray:
    """Frame ``(H, W, 3)``: each pixel shows the texture of its top-most layer (bilinear)."""
    image = np.zeros((*label.shape, 3), np.float32)
    for index, layer in enumerate(layers):
        where = (label == index).view(np.uint8)
        left, top, width, height = cv2.boundingRect(where)
        if width == 0:
            continue
        # Warp only the layer's bounding box: shift the frame so that the box starts at (0, 0).
        affine = (layer.affine1 if frame == 1 else layer.affine2) - [[0, 0, left], [0, 0, top]]
        patch = cv2.warpAffine(layer.texture, affine, (width, height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
        box = (slice(top, top + height), slice(left, left + width))
        cv2.copyTo(patch, where[box], image[box])
    return image


def render_layers(layers: list[Layer], size: tuple[int, int]) -> dict[str, np.ndarray]:
    """Draw both frames of a layered scene and its exact flow, occlusion and validity.

    Args:
        layers: back to front; the first must cover the plane (``mask=None``).
        size: ``(H, W)`` of the frames.

    Returns:
        ``image1, image2`` ``(H, W, 3)`` float32; ``flow`` ``(H, W, 2)`` float32 in pixels with
        :math:`f(p) = A_{2,L}(A_{1,L}^{-1}(p)) - p` for the top-most layer ``L`` at ``p``;
        ``occlusion`` ``(H, W)`` bool, True where another layer is top-most at ``p + f(p)`` in
        frame 2 (tested also when that point is outside the frame); ``valid`` ``(H, W)`` bool,
        not occluded and ``p + f(p)`` inside frame 2 (``0 <= x <= W-1``, ``0 <= y <= H-1``).
    """
    if not layers or layers[0].mask is not None:
        raise ValueError("render_layers expects layers back to front, the first a background "
                         "with mask=None that covers the whole plane")
    height, width = size
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    grid = np.stack([x, y], axis=-1)  # (H, W, 2) pixel centres (x, y)

    label1 = top_layer(layers, grid, frame=1)
    flow = np.zeros_like(grid)
    for index, layer in enumerate(layers):
        motion = _compose(layer.affine2, cv2.invertAffineTransform(layer.affine1))
        # f(p) = M p - p = (M - [I | 0]) p: no cancellation, a translation gives exactly t.
        displacement = motion - np.eye(2, 3)
        cv2.copyTo(_apply(displacement, grid), (label1 == index).view(np.uint8), flow)

    target = grid + flow
    occlusion = top_layer(layers, target, frame=2) != label1
    tx, ty = target[..., 0], target[..., 1]
    in_frame = (tx >= 0) & (tx <= width - 1) & (ty >= 0) & (ty <= height - 1)
    return {
        "image1": _draw(layers, label1, frame=1),
        "image2": _draw(layers, top_layer(layers, grid, frame=2), frame=2),
        "flow": flow,
        "occlusion": occlusion,
        "valid": ~occlusion & in_frame,
    }


def shape_mask(rng: np.random.Generator, side: int, kind: str) -> np.ndarray:
    """A random ``(side, side)`` bool silhouette: ``"ellipse"``, ``"polygon"`` or ``"chair"``."""
    canvas = np.zeros((side, side), np.uint8)
    half = side / 2
    if kind == "ellipse":
        axes = (int(half * rng.uniform(0.5, 0.95)), int(half * rng.uniform(0.3, 0.95)))
        cv2.ellipse(canvas, (int(half), int(half)), axes, rng.uniform(0, 180), 0, 360, 1, -1)
    elif kind == "polygon":  # star-shaped about the centre, possibly non-convex
        corners = rng.integers(3, 9)
        angles = np.sort(rng.uniform(0, 2 * np.pi, corners))
        radii = half * rng.uniform(0.45, 0.95, corners)
        points = np.stack([half + radii * np.cos(angles), half + radii * np.sin(angles)], -1)
        cv2.fillPoly(canvas, [np.round(points).astype(np.int32)], 1)
    elif kind == "chair":  # seat, backrest and two legs, in fractions of the side
        seat_y, seat_h = rng.uniform(0.45, 0.6), rng.uniform(0.08, 0.15)
        back_w, leg_w = rng.uniform(0.08, 0.18), rng.uniform(0.05, 0.1)
        boxes = [(0.1, seat_y, 0.9, seat_y + seat_h),                  # seat
                 (0.1, rng.uniform(0.05, 0.2), 0.1 + back_w, seat_y),  # backrest
                 (0.1, seat_y, 0.1 + leg_w, 0.95),                     # back leg
                 (0.9 - leg_w, seat_y, 0.9, 0.95)]                     # front leg
        for x0, y0, x1, y1 in boxes:
            cv2.rectangle(canvas, (int(x0 * side), int(y0 * side)),
                          (int(x1 * side), int(y1 * side)), 1, -1)
    else:
        raise ValueError(f"unknown shape kind {kind!r}; expected one of {SHAPE_KINDS}")
    return canvas.astype(bool)


def _random_motion(rng: np.random.Generator, center, options: FlyingShapesOptions,
                   fraction: float = 1.0) -> np.ndarray:
    """``(2, 3)`` frame-1 -> frame-2 map about ``center``; the ranges are scaled by ``fraction``."""
    shift = fraction * options.max_translation
    return similarity(center,
                      rng.uniform(-1, 1) * fraction * options.max_rotation,
                      1 + rng.uniform(-1, 1) * fraction * options.max_scale_change,
                      rng.uniform(-shift, shift, 2))


def random_layers(rng: np.random.Generator, size: tuple[int, int],
                  options: FlyingShapesOptions) -> list[Layer]:
    """A random scene: a moving background and ``num_shapes`` moving objects, back to front."""
    height, width = size
    frame_center = ((width - 1) / 2, (height - 1) / 2)
    # The background texture gets a margin so that frame 2 rarely needs its replicated border.
    margin = int(np.ceil(options.max_translation / 2 + 0.5 * np.hypot(height, width)
                         * (np.deg2rad(options.max_rotation / 2) + options.max_scale_change / 2)))
    background = random_texture(rng, (height + 2 * margin, width + 2 * margin),
                                options.photo_probability)
    place = np.array([[1.0, 0.0, -margin], [0.0, 1.0, -margin]])
    motion = _random_motion(rng, frame_center, options, fraction=0.5)
    layers = [Layer(background, None, place, _compose(motion, place))]

    low, high = options.num_shapes
    for _ in range(rng.integers(low, high + 1)):
        side = int(rng.uniform(0.25, 0.6) * min(height, width)) + 4
        mask = shape_mask(rng, side, SHAPE_KINDS[rng.integers(len(SHAPE_KINDS))])
        texture = random_texture(rng, (side, side), options.photo_probability)
        center = (rng.uniform(0, width - 1), rng.uniform(0, height - 1))
        place = similarity(((side - 1) / 2, (side - 1) / 2), rng.uniform(0, 360), 1.0,
                           np.subtract(center, ((side - 1) / 2, (side - 1) / 2)))
        motion = _random_motion(rng, center, options)
        layers.append(Layer(texture, mask, place, _compose(motion, place)))
    return layers


def generate(rng: np.random.Generator, size: tuple[int, int],
             options: FlyingShapesOptions = FlyingShapesOptions()) -> dict[str, np.ndarray]:
    """One random sample: :func:`render_layers` of :func:`random_layers`, then brightness and noise.

    The scene is drawn before any photometric change, so ``brightness_change`` and
    ``noise_std`` alter the pixels only, never the geometry or the labels.
    """
    sample = render_layers(random_layers(rng, size, options), size)
    if options.brightness_change != 0:
        sample["image2"] = np.clip(sample["image2"] * (1 + options.brightness_change), 0, 1)
    if options.noise_std > 0:
        for key in ("image1", "image2"):
            noise = rng.normal(0.0, options.noise_std, sample[key].shape).astype(np.float32)
            sample[key] = np.clip(sample[key] + noise, 0, 1)
    return sample
