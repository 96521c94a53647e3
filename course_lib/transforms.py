"""Paired augmentations: change the images and keep every label consistent with them.

**The transform protocol.** Every dataset of the course, synthetic or real, calls its
transform as ``transform(sample, rng)``: ``sample`` is the sample dict (the README's
"Conventions": flow, stereo, depth, scene-flow or speed keys) and ``rng`` is the sample's own
``np.random.Generator``, ``np.random.default_rng([seed, index])``, so an augmented sample is
a pure function of the dataset's seed and the index (the same in every run and every
DataLoader worker). A transform returns a new dict and does not modify its input. Your own
transform is any function with that signature::

    def add_noise(sample, rng):
        noise = torch.from_numpy(rng.normal(0, 0.02, sample["image"].shape))
        return {**sample, "image": (sample["image"] + noise.to(sample["image"])).clamp(0, 1)}

    IndoorScenes(100, transform=add_noise)

The transforms here work on any device and dtype: a float64 sample stays float64, a float16
flow on the GPU stays float16 on the GPU (resampling runs in at least float32 inside).

What each entry is decides how it changes:

=====================  ==========================================  ===========================
keys                   what they are                               under geometry
=====================  ==========================================  ===========================
``IMAGE_KEYS``         ``(3, H, W)`` float images                  resampled (bilinear)
``FLOW_KEYS``          ``(2, H, W)`` vectors in pixels             resampled, vectors mapped
``DISPARITY_KEYS``     ``(H, W)`` horizontal lengths in pixels     resampled, scaled by ``W'/W``
``DEPTH_KEYS``         ``(H, W)`` metres                           resampled as ``1 / depth``
``MASK_KEYS``          ``(H, W)`` bool                             nearest; see ``valid`` below
``LABEL_MAP_KEYS``     ``(H, W)`` integer labels (``obj_map``)     nearest, never blended
``CAMERA_KEYS``        dict of ``fx, fy, cx, cy`` (pixels), and    intrinsics follow the
                       e.g. ``baseline`` (metres)                  pixels (not under rotation)
``GLOBAL_KEYS``        one number per sample (speed, m/s)          unchanged
=====================  ==========================================  ===========================

Decisions:

* *Unknown keys.* Geometric transforms (flip, crop, resize, rotation) raise a ``ValueError``
  naming any key they do not know, because a label they silently passed through (a camera
  matrix, a list of points) would no longer match the pixels. Photometric transforms
  (grayscale, brightness, normalisation) touch only the images and pass every other entry
  through.
* *Validity.* A resampled label is valid only where every source pixel it blends is valid,
  and inside the source frame (rotation masks the corners instead of trusting the zeros it
  fills them with). ``valid`` keeps its meaning "this label is correct"; a transform does
  not re-test whether ``p + flow`` still lands inside the new frame (``backward_warp``'s
  ``in_frame`` tells that).
* *Stereo.* Mirroring a stereo pair turns the left view into a right view, so a flip would
  have to swap the images and needs the disparity of the right view, which the sample does
  not have; rotation tilts the epipolar lines away from the rows. ``hflip`` and ``rotate``
  therefore raise on stereo samples (``STEREO_KEYS``); crop and resize support them, and keep
  ``disparity * depth = fx * baseline`` true (both ``d`` and ``fx`` scale by ``W'/W``).
* *Camera.* Crop, resize and flip are pixel maps :math:`x' = s_x x + o_x`,
  :math:`y' = s_y y + o_y`, so the intrinsics become :math:`f_x' = |s_x| f_x`,
  :math:`c_x' = s_x c_x + o_x` (likewise ``y``). A rotation about the image centre has no
  such intrinsics, so ``rotate`` raises on samples with a camera.
* *Randomness.* Random transforms draw from the ``np.random.Generator`` passed as
  ``transform(sample, rng)`` (every dataset passes the sample's own generator); called
  without one (``transform(sample)``) they use their own generator, seeded by their ``seed``
  argument.
* *Reprs.* ``repr(transform)`` lists its parameters (``RandomCrop(size=(32, 32), seed=None)``),
  never a memory address, so that the checkpoint cache can tell two transforms apart.
* Normalisation maps the images out of ``[0, 1]``: apply it last.
"""

from __future__ import annotations

import inspect
import math
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from course_lib.conventions import LUMA_WEIGHTS, NVIDIA_INPUT_SIZE
from course_lib.geometry import backward_warp, pixel_grid

__all__ = ["IMAGE_KEYS", "FLOW_KEYS", "DISPARITY_KEYS", "DEPTH_KEYS", "MASK_KEYS", "CAMERA_KEYS",
           "GLOBAL_KEYS", "KNOWN_KEYS", "INTRINSICS", "STEREO_KEYS", "IMAGENET_MEAN",
           "IMAGENET_STD", "hflip", "crop", "resize", "rotate", "random_batch_crop",
           "random_batch_flip", "grayscale", "adjust_brightness",
           "normalize", "HorizontalFlip", "Grayscale", "Normalize", "Resize", "RandomCrop",
           "RandomRotation", "RandomBrightness", "RandomApply", "Compose", "depth_paper_recipe"]

IMAGE_KEYS = ("image", "image1", "image2", "left", "right", "left1", "right1", "left2", "right2")
FLOW_KEYS = ("flow",)
DISPARITY_KEYS = ("disparity", "disp1", "disp2")
DEPTH_KEYS = ("depth",)
MASK_KEYS = ("valid", "occlusion", "hood", "valid_flow", "valid_disp1", "valid_disp2")
VALIDITY_KEYS = ("valid", "valid_flow", "valid_disp1", "valid_disp2")  # "this label is correct"
LABEL_MAP_KEYS = ("obj_map",)
CAMERA_KEYS = ("camera",)
GLOBAL_KEYS = ("speed", "yaw_rate")  # yaw_rate: rad/s, positive = turning left
KNOWN_KEYS = (IMAGE_KEYS + FLOW_KEYS + DISPARITY_KEYS + DEPTH_KEYS + MASK_KEYS + LABEL_MAP_KEYS
              + CAMERA_KEYS + GLOBAL_KEYS)
INTRINSICS = ("fx", "fy", "cx", "cy")
STEREO_KEYS = DISPARITY_KEYS + ("left", "right", "left1", "right1", "left2", "right2")

# Per-channel statistics of ImageNet's training set, RGB, for images in [0, 1].
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# A blended label counts as valid when its valid source pixels carry this much of the weight.
_ALL_VALID = 1 - 1e-4


# ----------------------------------------------------------------------------- checks

def _frame_size(sample: dict, name: str) -> tuple[int, int]:
    """``(H, W)`` shared by all per-pixel entries of a sample about to change geometry."""
    unknown = sorted(set(sample) - set(KNOWN_KEYS))
    if unknown:
        raise ValueError(f"{name} does not know the keys {unknown} and cannot keep them "
                         f"consistent; it handles {', '.join(KNOWN_KEYS)}. Drop those keys "
                         f"before augmenting.")
    for key in CAMERA_KEYS:
        if key in sample and not (isinstance(sample[key], dict)
                                  and all(entry in sample[key] for entry in INTRINSICS)):
            raise ValueError(f"{name} expects {key!r} to be a dict with {', '.join(INTRINSICS)}, "
                             f"got {sample[key]!r}")
    pixels = {key: value for key, value in sample.items()
              if key not in GLOBAL_KEYS + CAMERA_KEYS}
    for key, value in pixels.items():
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{name} expects torch tensors, got {type(value).__name__} "
                            f"for {key!r}")
    sizes = {key: tuple(value.shape[-2:]) for key, value in pixels.items()}
    if len(set(sizes.values())) != 1:
        raise ValueError(f"{name} expects per-pixel entries of one size (H, W), got {sizes}")
    return next(iter(sizes.values()))


def _image_keys(sample: dict, name: str) -> list[str]:
    """The image entries of a sample, each checked to be ``(3, H, W)``."""
    keys = [key for key in IMAGE_KEYS if key in sample]
    if not keys:
        raise ValueError(f"{name} expects at least one image key ({', '.join(IMAGE_KEYS)}), "
                         f"got keys {sorted(sample)}")
    for key in keys:
        image = sample[key]
        if not (isinstance(image, torch.Tensor) and image.dim() == 3 and image.shape[0] == 3):
            got = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"{name} expects {key!r} to be a tensor (3, H, W), got {got}")
    return keys


def _reject_stereo(sample: dict, name: str, reason: str) -> None:
    present = [key for key in STEREO_KEYS if key in sample]
    if present:
        raise ValueError(f"{name} does not support stereo samples (keys {present}): {reason}")


def _working_dtype(value: torch.Tensor) -> torch.dtype:
    """Resampling runs in float64 for float64 data, else in float32 (float16 is cast back)."""
    return torch.float64 if value.dtype == torch.float64 else torch.float32


def _label_scale(key: str, scale_x: float, scale_y: float,
                 like: torch.Tensor) -> torch.Tensor | float:
    """How a label's values change when the image is stretched by ``(scale_x, scale_y)``."""
    if key in FLOW_KEYS:
        return like.new_tensor([scale_x, scale_y]).view(2, 1, 1)
    if key in DISPARITY_KEYS:
        return scale_x
    return 1.0  # depth is a length in the world, not in the image


def _moved_camera(camera: dict, scale: tuple[float, float], offset: tuple[float, float]) -> dict:
    """Intrinsics after the pixel map :math:`x' = s_x x + o_x`, :math:`y' = s_y y + o_y`.

    :math:`f' = |s| f` and :math:`c' = s\\,c + o`: a mirror (``s = -1``) keeps the focal length
    positive, as the same camera seeing the mirrored world. Other entries (the baseline) stay.
    """
    (scale_x, scale_y), (offset_x, offset_y) = scale, offset
    return {**camera, "fx": camera["fx"] * abs(scale_x), "fy": camera["fy"] * abs(scale_y),
            "cx": camera["cx"] * scale_x + offset_x, "cy": camera["cy"] * scale_y + offset_y}


def _resample_label(key: str, label: torch.Tensor,
                    resample: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
    """A label through a bilinear ``resample``, its unknown values (inf, NaN) first zeroed.

    Depth is resampled as inverse depth :math:`1/z`, which is affine in the pixel coordinates
    on a plane (perspective-correct interpolation), so it stays exact on planar surfaces and
    keeps :math:`d\\,z = f_x b` with the resampled disparity; ``0`` marks no depth. Values at
    invalid pixels are otherwise kept: an occluded pixel's flow is still the true motion.
    """
    def finite(value):
        return torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)

    if key in DEPTH_KEYS:
        inverse = resample(finite(1 / label))
        return torch.where(inverse > 0, 1 / inverse, inverse.new_zeros(()))
    return resample(finite(label))


# ----------------------------------------------------------------------------- geometry

def hflip(sample: dict) -> dict:
    """Mirror left-right: :math:`x' = W - 1 - x`, so the flow becomes :math:`(-u, v)` and a
    turn to the left becomes one to the right (``yaw_rate`` changes sign).

    Supports flow, depth and speed samples (and their extras); raises on stereo samples.
    """
    _, width = _frame_size(sample, "hflip")
    _reject_stereo(sample, "hflip", "mirroring turns the left view into a right view, and "
                      "the disparity of the right view is not in the sample")
    out = {}
    for key, value in sample.items():
        if key == "yaw_rate":
            out[key] = -value
        elif key in GLOBAL_KEYS:
            out[key] = value
        elif key in CAMERA_KEYS:
            out[key] = _moved_camera(value, (-1.0, 1.0), (width - 1.0, 0.0))
        elif key in FLOW_KEYS:
            out[key] = value.flip(-1) * value.new_tensor([-1.0, 1.0]).view(2, 1, 1)
        else:
            out[key] = value.flip(-1)
    return out


def crop(sample: dict, top: int, left: int, height: int, width: int) -> dict:
    """Cut the window ``[top, top + height) x [left, left + width)``; label values unchanged."""
    frame_h, frame_w = _frame_size(sample, "crop")
    if not (height > 0 and width > 0 and 0 <= top <= frame_h - height
            and 0 <= left <= frame_w - width):
        raise ValueError(f"crop expects a window inside the {frame_h}x{frame_w} frame, got "
                         f"top={top}, left={left}, height={height}, width={width}")
    window = (..., slice(top, top + height), slice(left, left + width))
    out = {}
    for key, value in sample.items():
        if key in GLOBAL_KEYS:
            out[key] = value
        elif key in CAMERA_KEYS:
            out[key] = _moved_camera(value, (1.0, 1.0), (-float(left), -float(top)))
        else:
            out[key] = value[window]
    return out


def _interpolate(value: torch.Tensor, size: tuple[int, int], mode: str,
                 antialias: bool = False) -> torch.Tensor:
    """``F.interpolate`` of one ``(C, H, W)`` or ``(H, W)`` tensor, pixel centres aligned.

    Runs in :func:`_working_dtype` and returns the input's dtype.
    """
    batch = value[None] if value.dim() == 3 else value[None, None]
    align = False if mode == "bilinear" else None
    resized = F.interpolate(batch.to(_working_dtype(value)), size=size, mode=mode,
                            align_corners=align, antialias=antialias).to(value.dtype)
    return resized[0] if value.dim() == 3 else resized[0, 0]


def resize(sample: dict, size: tuple[int, int]) -> dict:
    """Resample to ``size = (H', W')``; labels measured in pixels scale with the image.

    Pixel centres map as :math:`x' = (x + \\tfrac12) W'/W - \\tfrac12` (and likewise ``y``),
    so a displacement scales by the same factor: :math:`u' = u\\,W'/W`, :math:`v' = v\\,H'/H`,
    disparity :math:`d' = d\\,W'/W`; depth (metres) keeps its scale (resampled as inverse
    depth); the camera's ``fx, cx`` follow the same map. Images are bilinear with antialiasing,
    labels bilinear, masks nearest; ``valid`` also requires every source pixel that a label
    blends to be valid.
    """
    frame_h, frame_w = _frame_size(sample, "resize")
    size = (int(size[0]), int(size[1]))
    if min(size) < 1:
        raise ValueError(f"resize expects size = (H, W) with positive entries, got {size}")
    scale_x, scale_y = size[1] / frame_w, size[0] / frame_h
    out = {}
    for key, value in sample.items():
        if key in GLOBAL_KEYS:
            out[key] = value
        elif key in CAMERA_KEYS:
            out[key] = _moved_camera(value, (scale_x, scale_y),
                                     ((scale_x - 1) / 2, (scale_y - 1) / 2))
        elif key in IMAGE_KEYS:
            out[key] = _interpolate(value, size, "bilinear", antialias=True)
        elif key in MASK_KEYS:
            out[key] = _interpolate(value.float(), size, "nearest-exact") > 0.5
            if key in VALIDITY_KEYS:  # and every source pixel a bilinear label blends is valid
                out[key] &= _interpolate(value.float(), size, "bilinear") > _ALL_VALID
        elif key in LABEL_MAP_KEYS:
            out[key] = _interpolate(value.double(), size, "nearest-exact").to(value.dtype)
        else:
            label = _resample_label(key, value, lambda x: _interpolate(x, size, "bilinear"))
            out[key] = label * _label_scale(key, scale_x, scale_y, label)
    return out


def rotate(sample: dict, angle_deg: float) -> dict:
    """Rotate about the image centre ``c`` by ``angle_deg``, counter-clockwise as displayed.

    Output pixel :math:`p'` shows the input at :math:`p = c + R^\\top (p' - c)` with
    :math:`R = \\begin{pmatrix}\\cos\\theta & \\sin\\theta\\\\ -\\sin\\theta & \\cos\\theta
    \\end{pmatrix}` (``y`` points down; OpenCV's ``getRotationMatrix2D`` convention). A flow
    vector turns with the image, :math:`f'(p') = R\\,f(p)`; depth keeps its values. Pixels
    whose source lies outside the frame (the corners) become invalid, as do labels that blend
    an invalid source pixel; the images there are black. A sample without ``valid`` (speed)
    has no mask to mark the corners in. Raises on stereo samples (rotation tilts the
    epipolar lines).
    """
    height, width = _frame_size(sample, "rotate")
    _reject_stereo(sample, "rotate", "a rotated pair no longer has horizontal epipolar "
                      "lines, so its disparity is not a horizontal shift")
    if any(key in sample for key in CAMERA_KEYS):
        raise ValueError("rotate cannot keep 'camera' consistent: an image rotated about its "
                         "centre has no pinhole intrinsics fx, fy, cx, cy; drop the camera first")
    theta = math.radians(angle_deg)
    cos, sin = math.cos(theta), math.sin(theta)
    pixels = [value for key, value in sample.items() if key not in GLOBAL_KEYS]
    device = pixels[0].device
    dtype = torch.float64 if any(value.dtype == torch.float64 for value in pixels) else torch.float32
    grid = pixel_grid(height, width, device, dtype)
    offset = grid - grid.new_tensor([(width - 1) / 2, (height - 1) / 2]).view(2, 1, 1)
    displacement = torch.stack([cos * offset[0] - sin * offset[1],
                                sin * offset[0] + cos * offset[1]]) - offset

    def warp(value: torch.Tensor) -> torch.Tensor:  # in the working dtype, back to value's
        planes = (value if value.dim() == 3 else value[None]).to(dtype)
        return backward_warp(planes, displacement)[0].to(value.dtype)

    out = {}
    for key, value in sample.items():
        if key in GLOBAL_KEYS:
            out[key] = value
        elif key in IMAGE_KEYS:
            out[key] = warp(value)
        elif key in VALIDITY_KEYS:  # every blended source pixel valid, and inside the frame
            blended, in_frame = backward_warp(value[None].to(dtype), displacement)
            out[key] = (blended[0] > _ALL_VALID) & in_frame
        elif key in MASK_KEYS:
            out[key] = warp(value.to(dtype))[0] > 0.5  # the majority of the blended pixels
        elif key in LABEL_MAP_KEYS:  # nearest: sampling at whole pixels blends nothing
            nearest = backward_warp(value[None].double(), displacement.round())[0]
            out[key] = nearest[0].to(value.dtype)
        else:
            out[key] = _resample_label(key, value, lambda x: warp(x).squeeze(0))
    for key in FLOW_KEYS:
        if key in out:
            u, v = out[key]
            out[key] = torch.stack([cos * u + sin * v, -sin * u + cos * v])
    return out


# ----------------------------------------------------------------------------- batches in a loss
# A loss given to ``course_lib.train.fit`` may augment the collated batch ``(B, ..., H, W)``
# itself. Its random numbers then come from torch's global generator, which ``fit`` seeds and
# saves with every checkpoint, so a resumed run draws what an uninterrupted one draws.

def random_batch_crop(batch: dict, size: tuple[int, int]) -> dict:
    """:func:`crop` of one random window ``size = (h, w)`` of every entry of a batch:
    ``top`` uniform in ``0 ... H - h``, then ``left`` in ``0 ... W - w`` (torch's generator)."""
    height, width = _frame_size(batch, "random_batch_crop")
    top = int(torch.randint(0, height - size[0] + 1, ()))
    left = int(torch.randint(0, width - size[1] + 1, ()))
    return crop(batch, top, left, size[0], size[1])


def random_batch_flip(batch: dict) -> dict:
    """:func:`hflip` of a whole batch with probability 1/2 (one ``torch.rand`` draw: the batch
    is mirrored when it is at least 0.5). Like :func:`hflip` it raises on stereo samples,
    whether or not this draw mirrors: pass the left frames of a scene-flow batch as a flow
    sample (``image1``, ``image2``, ``flow``)."""
    _frame_size(batch, "random_batch_flip")
    _reject_stereo(batch, "random_batch_flip", "mirroring turns the left view into a right "
                   "view; pass the frames of one camera as image1, image2")
    if bool(torch.rand(()) < 0.5):
        return batch
    return hflip(batch)


# ----------------------------------------------------------------------------- photometry

def grayscale(sample: dict) -> dict:
    """Replace every image by its luma :math:`Y = 0.299 R + 0.587 G + 0.114 B` (BT.601) in
    all three channels; the same for every frame."""
    out = dict(sample)
    for key in _image_keys(sample, "grayscale"):
        weights = sample[key].new_tensor(LUMA_WEIGHTS).view(3, 1, 1)
        out[key] = (weights * sample[key]).sum(0, keepdim=True).repeat(3, 1, 1)
    return out


def adjust_brightness(sample: dict, factor: float) -> dict:
    """Multiply every image by the same ``factor`` and clip to ``[0, 1]``.

    One factor for all frames keeps brightness constancy between them, so the labels stay
    the ones the images show.
    """
    if factor < 0:
        raise ValueError(f"adjust_brightness expects factor >= 0, got {factor}")
    out = dict(sample)
    for key in _image_keys(sample, "adjust_brightness"):
        out[key] = (sample[key] * factor).clamp(0, 1)
    return out


def normalize(sample: dict, mean: Sequence[float] = IMAGENET_MEAN,
              std: Sequence[float] = IMAGENET_STD) -> dict:
    """Per channel :math:`x' = (x - \\mu_c) / \\sigma_c`, by default with ImageNet's statistics
    (what ImageNet-pretrained encoders expect)."""
    out = dict(sample)
    for key in _image_keys(sample, "normalize"):
        image = sample[key]
        mean_t, std_t = image.new_tensor(mean).view(3, 1, 1), image.new_tensor(std).view(3, 1, 1)
        out[key] = (image - mean_t) / std_t
    return out


# ----------------------------------------------------------------------------- callables

class _Transform:
    """Gives a transform class a deterministic ``repr``: its name and constructor parameters
    (each stored under the parameter's name), never a memory address."""

    def __repr__(self) -> str:
        parameters = list(inspect.signature(type(self).__init__).parameters.values())[1:]
        names = [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        listed = ", ".join(f"{name}={_parameter_repr(getattr(self, name))}" for name in names)
        return f"{type(self).__name__}({listed})"


def _parameter_repr(value) -> str:
    """``repr`` of a parameter, with a plain function shown by its name (``jitter``), not by
    ``<function jitter at 0x...>``."""
    if inspect.isfunction(value) or inspect.isbuiltin(value):
        return value.__qualname__
    if isinstance(value, list):
        return "[" + ", ".join(_parameter_repr(item) for item in value) + "]"
    return repr(value)


class _Random(_Transform):
    """Holds the generator a random transform uses when ``__call__`` is given none."""

    def __init__(self, seed: int | None):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def _generator(self, rng: np.random.Generator | None) -> np.random.Generator:
        return self.rng if rng is None else rng


class HorizontalFlip(_Transform):
    """:func:`hflip` as a transform (wrap in :class:`RandomApply` for a probability)."""

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        return hflip(sample)


class Grayscale(_Transform):
    """:func:`grayscale` as a transform."""

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        return grayscale(sample)


class Normalize(_Transform):
    """:func:`normalize` as a transform (ImageNet mean and std by default)."""

    def __init__(self, mean: Sequence[float] = IMAGENET_MEAN,
                 std: Sequence[float] = IMAGENET_STD):
        self.mean, self.std = tuple(mean), tuple(std)

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        return normalize(sample, self.mean, self.std)


class Resize(_Transform):
    """:func:`resize` to a fixed ``size = (H', W')``."""

    def __init__(self, size: tuple[int, int]):
        self.size = tuple(size)

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        return resize(sample, self.size)


class RandomCrop(_Random):
    """:func:`crop` of ``size = (h, w)`` at a uniformly random position."""

    def __init__(self, size: tuple[int, int], seed: int | None = None):
        super().__init__(seed)
        self.size = size

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        rng = self._generator(rng)
        (frame_h, frame_w), (height, width) = _frame_size(sample, "RandomCrop"), self.size
        if height > frame_h or width > frame_w:
            raise ValueError(f"RandomCrop of {height}x{width} does not fit the "
                             f"{frame_h}x{frame_w} frame")
        top, left = rng.integers(frame_h - height + 1), rng.integers(frame_w - width + 1)
        return crop(sample, int(top), int(left), height, width)


class RandomRotation(_Random):
    """:func:`rotate` by an angle uniform in ``[-max_degrees, max_degrees]``."""

    def __init__(self, max_degrees: float, seed: int | None = None):
        super().__init__(seed)
        self.max_degrees = max_degrees

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        angle = self._generator(rng).uniform(-self.max_degrees, self.max_degrees)
        return rotate(sample, float(angle))


class RandomBrightness(_Random):
    """:func:`adjust_brightness` by one factor uniform in ``[1 - max_change, 1 + max_change]``."""

    def __init__(self, max_change: float, seed: int | None = None):
        super().__init__(seed)
        if not 0 <= max_change <= 1:
            raise ValueError(f"RandomBrightness expects 0 <= max_change <= 1, got {max_change}")
        self.max_change = max_change

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        factor = self._generator(rng).uniform(1 - self.max_change, 1 + self.max_change)
        return adjust_brightness(sample, float(factor))


class RandomApply(_Random):
    """Apply ``transform`` with probability ``p``, else return the sample unchanged."""

    def __init__(self, transform: Callable, p: float, seed: int | None = None):
        super().__init__(seed)
        if not 0 <= p <= 1:
            raise ValueError(f"RandomApply expects 0 <= p <= 1, got {p}")
        self.transform, self.p = transform, p

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        rng = self._generator(rng)
        return self.transform(sample, rng) if rng.random() < self.p else sample


class Compose(_Random):
    """Apply ``transforms`` in order, all drawing from one generator."""

    def __init__(self, transforms: Sequence[Callable], seed: int | None = None):
        super().__init__(seed)
        self.transforms = list(transforms)

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        rng = self._generator(rng)
        for transform in self.transforms:
            sample = transform(sample, rng)
        return sample


def depth_paper_recipe(seed: int | None = None) -> Compose:
    """The augmentation of the course's depth-estimation paper (as listed in issue 3).

    Rotation by a uniform angle in :math:`\\pm 5^\\circ` with probability 0.5, horizontal flip
    with probability 0.6, grayscale with probability 0.2, then ImageNet normalisation.
    """
    return Compose([RandomApply(RandomRotation(5.0), p=0.5),
                    RandomApply(HorizontalFlip(), p=0.6),
                    RandomApply(Grayscale(), p=0.2),
                    Normalize()], seed=seed)


# ----------------------------------------------------------------------------- speed paper
# The preprocessing of the dashcam speed paper (Northeastern, 2020, comma.ai speed challenge):
# cut the rows of the hood and of the sky, resize to the NVIDIA net's 66 x 220, and brighten or
# darken both frames by one random factor.


class CropRows:
    """Keep the rows ``[top, bottom)`` of every per-pixel entry (cut the sky and the hood).

    A negative ``bottom`` counts from the last row, as in Python slicing.
    """

    def __init__(self, top: int, bottom: int):
        self.top, self.bottom = int(top), int(bottom)

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        height, width = _frame_size(sample, "CropRows")
        bottom = self.bottom if self.bottom > 0 else height + self.bottom
        return crop(sample, self.top, 0, bottom - self.top, width)


class BrightnessRange(_Random):
    """:func:`adjust_brightness` of all frames by one factor uniform in ``[low, high]``.

    The speed paper draws ``0.2 + U(0, 1)`` (so ``[0.2, 1.2]``) and multiplies the HSV value of
    both frames by it; scaling V with H and S fixed scales R, G and B alike, which is this.
    """

    def __init__(self, low: float = 0.2, high: float = 1.2, seed: int | None = None):
        super().__init__(seed)
        if not 0 <= low <= high:
            raise ValueError(f"BrightnessRange expects 0 <= low <= high, got {low}, {high}")
        self.low, self.high = low, high

    def __call__(self, sample: dict, rng: np.random.Generator | None = None) -> dict:
        factor = self._generator(rng).uniform(self.low, self.high)
        return adjust_brightness(sample, float(factor))


def speed_paper_recipe(top: int, bottom: int, size: tuple[int, int] = NVIDIA_INPUT_SIZE,
                       augment: bool = True, seed: int | None = None) -> Compose:
    """Crop the rows ``[top, bottom)``, resize to ``size`` and (``augment``) brighten both
    frames by one factor in ``[0.2, 1.2]``: the speed paper's preprocessing."""
    steps = [CropRows(top, bottom), Resize(size)]
    return Compose(steps + ([BrightnessRange()] if augment else []), seed=seed)
