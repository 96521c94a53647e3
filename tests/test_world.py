"""The ray-cast world against closed forms, scipy, and its own physical consistency."""

import numpy as np
import torch
from scipy import ndimage

from course_lib.geometry import PinholeCamera, backward_warp, pixel_grid
from course_lib.synthetic.world import (Faces, Motion, Scene, TextureAtlas, View, box, look_at,
                                        rectangle, render, rotation, transfer, visible)

SIZE = (24, 32)


def random_textures(count=2, side=16, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.random((side, side, 3), dtype=np.float32) for _ in range(count)]


def flat_atlas(count=2, side=16, seed=0):
    return TextureAtlas(random_textures(count, side, seed))


def horizontal_view(eye, size=SIZE, fov=60.0):
    R, centre = look_at(eye, (eye[0], eye[1] + 10.0, eye[2]))
    return View(PinholeCamera.from_fov(size, fov), R, centre, size)


def test_depth_of_a_fronto_parallel_plane_is_its_distance():
    wall = rectangle((0, 7.5, 1.0), (1, 0, 0), (0, 0, 1), (50, 50), 0, (1, 1))
    seen = render(Scene(wall, flat_atlas()), horizontal_view((0.3, 0.0, 1.0)))
    assert torch.allclose(seen.depth, torch.full(SIZE, 7.5, dtype=torch.float64), rtol=1e-6)


def test_depth_of_the_floor_is_the_closed_form():
    # A camera at height h looking horizontally sees the floor in row y > c_y along the ray
    # (x, (y - c_y) / f_y, 1) (camera y is down); it drops by h at depth Z = h f_y / (y - c_y).
    h = 1.6
    floor = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), (200, 200), 0, (2, 2), two_sided=False)
    view = horizontal_view((0.0, 0.0, h))
    seen = render(Scene(floor, flat_atlas()), view)
    y = pixel_grid(*SIZE, dtype=torch.float64)[1]
    below = y > view.camera.cy
    expected = h * view.camera.fy / (y - view.camera.cy)
    near = below & (expected < 150)
    assert torch.allclose(seen.depth[near], expected[near], rtol=1e-5)
    assert torch.isinf(seen.depth[~below]).all()


def test_camera_inside_a_box_sees_the_walls_at_the_closed_form_distance():
    # From the centre of an axis-aligned cube of half size h, the ray s (d_x, d_y, d_z) leaves
    # the cube at s = min_k h / |d_k|; with d_z = 1 in camera axes this s is the depth.
    h = 2.0
    room = box((0, 0, 0), torch.eye(3), (h, h, h), 0, (1, 1), inward=True)
    view = horizontal_view((0.0, 0.0, 0.0), fov=100.0)
    seen = render(Scene(room, flat_atlas()), view)
    camera = view.camera
    x, y = pixel_grid(*SIZE, dtype=torch.float64)
    dx, dy = ((x - camera.cx) / camera.fx).abs(), ((y - camera.cy) / camera.fy).abs()
    expected = h / torch.maximum(torch.maximum(dx, dy), torch.ones_like(dx))
    assert torch.allclose(seen.depth, expected, rtol=1e-5)
    # one-sided faces are invisible from behind: from outside, the near wall lets us see
    # the inside of the far wall, 5 + h metres away
    outside = render(Scene(room, flat_atlas()), horizontal_view((0.0, -5.0, 0.0)))
    centre = outside.depth[SIZE[0] // 2 - 2:SIZE[0] // 2 + 2, SIZE[1] // 2 - 2:SIZE[1] // 2 + 2]
    assert torch.allclose(centre, torch.full_like(centre, 5.0 + h), rtol=1e-5)


def test_bilinear_texture_sampling_matches_scipy_with_wrap_around():
    textures = random_textures(count=3, side=16, seed=3)
    atlas, texture = TextureAtlas(textures), textures[2]
    rng = np.random.default_rng(4)
    s, t = rng.uniform(-40, 40, 200), rng.uniform(-40, 40, 200)
    colour = atlas.sample(torch.full((200,), 2), torch.from_numpy(s).float(),
                          torch.from_numpy(t).float(), torch.ones(200))
    # texel centres sit at half-integers of the texture coordinates
    expected = np.stack([ndimage.map_coordinates(texture[..., c].astype(np.float64),
                                                 [t - 0.5, s - 0.5], order=1, mode="grid-wrap")
                         for c in range(3)], axis=1)
    assert np.allclose(colour.numpy(), expected, atol=1e-4)


def test_mipmap_level_one_is_the_mean_of_two_by_two_texels():
    texture = random_textures(count=1, side=16, seed=5)[0]
    atlas = TextureAtlas([texture])
    i, j = np.meshgrid(np.arange(8), np.arange(8), indexing="xy")
    s, t = torch.from_numpy(2.0 * i.ravel() + 1), torch.from_numpy(2.0 * j.ravel() + 1)
    colour = atlas.sample(torch.zeros(64, dtype=torch.long), s.float(), t.float(),
                          torch.full((64,), 2.0))
    blocks = texture.astype(np.float64).reshape(8, 2, 8, 2, 3).mean(axis=(1, 3)).reshape(64, 3)
    assert np.allclose(colour.numpy(), blocks, atol=1e-5)


def test_texture_moves_with_its_surface_so_flow_warps_frame2_onto_frame1():
    # A textured box turns and slides in front of a wall while the camera moves: rendering
    # frame 2 from scratch and warping it back by the transferred flow reproduces frame 1.
    rng = np.random.default_rng(6)
    atlas = TextureAtlas([ndimage.gaussian_filter(rng.random((32, 32, 3)), (1.0, 1.0, 0))
                          .astype(np.float32) for _ in range(2)])
    size = (48, 64)
    wall = rectangle((0, 9, 0), (1, 0, 0), (0, 0, 1), (30, 30), 0, (2, 2), obj=0)
    cube = box((0.3, 4, 0.2), rotation((1, 2, 3), 0.4), (0.8, 0.8, 0.8), 1, (1, 1), obj=1)
    scene1 = Scene(Faces.concat([wall, cube]), atlas)
    motion = Motion(torch.stack([torch.eye(3, dtype=torch.float64), rotation((0, 0, 1), 0.08)]),
                    torch.tensor([[0.0, 0.0, 0.0], [0.25, -0.2, 0.1]], dtype=torch.float64))
    view1 = horizontal_view((0.0, 0.0, 0.0), size)
    step = torch.tensor([0.1, 0.3, 0.05], dtype=torch.float64)
    view2 = View(view1.camera, view1.rotation @ rotation((0, 1, 0), 0.03), view1.centre + step, size)
    frame1, frame2 = render(scene1, view1), render(scene1.moved(motion), view2)
    flow, depth2 = transfer(frame1, view2, motion)
    valid = visible(flow, depth2, frame2)
    warped, _ = backward_warp(frame2.image, flow.float())
    error = (warped - frame1.image).abs().mean(0)
    assert valid.float().mean() > 0.7 and (~valid).any()  # the cube hides part of the wall
    assert error[valid].mean() < 0.01
    assert (frame2.image - frame1.image).abs().mean(0)[valid].mean() > 5 * error[valid].mean()
