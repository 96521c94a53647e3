"""Plausible wrong answers to every exercise: each defines ``answer`` and must fail its check.

They are the mistakes students make (an off-by-one, a transposed axis, a wrong sign, the
border or the holes forgotten), so a check that accepts one of them is too weak to grade. Where
the notebook imports the library's function, a mistake is written as that function called the
wrong way (``horn_schunck_step`` with ``sqrt(alpha)``), so it states only what is wrong.
"""

WRONG_ANSWERS = {
    "max pooling": {
        "average instead of max": """
def answer(feature):
    h, w = feature.shape
    return feature.reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))""",
        "the blocks taken along the wrong axes": """
def answer(feature):
    h, w = feature.shape
    return feature.reshape(2, h // 2, 2, w // 2).max(axis=(0, 2))""",
    },
    "output size": {
        "the + 1 forgotten": """
def answer(n, k, s, p):
    return (n + 2 * p - k) // s""",
        "padding on one side only": """
def answer(n, k, s, p):
    return (n + p - k) // s + 1""",
        "rounded up instead of down": """
def answer(n, k, s, p):
    return math.ceil((n + 2 * p - k) / s) + 1""",
    },
    "VGG receptive field": {
        "the jumps ignored (every layer adds k - 1)": """
def answer():
    return 1 + 2 + 2 + 1 + 2 + 2 + 1 + 2""",
        "the last convolution forgotten": """
def answer():
    return 16""",
    },
    "Horn-Schunck step": {
        "zeros outside the image instead of the border": """
def answer(flow, flow0, ix, iy, it, alpha):
    padded = np.pad(flow, ((0, 0), (1, 1), (1, 1)))
    h, w = flow.shape[1:]
    n = lambda dy, dx: padded[:, 1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
    u_bar, v_bar = (n(-1, 0) + n(1, 0) + n(0, -1) + n(0, 1)) / 6 + (
        n(-1, -1) + n(-1, 1) + n(1, -1) + n(1, 1)) / 12
    scale = (ix * (u_bar - flow0[0]) + iy * (v_bar - flow0[1]) + it) / (alpha ** 2 + ix ** 2 + iy ** 2)
    return np.stack([u_bar - ix * scale, v_bar - iy * scale])""",
        "alpha instead of alpha squared": """
def answer(flow, flow0, ix, iy, it, alpha):
    return horn_schunck_step(flow, flow0, ix, iy, it, alpha ** 0.5)  # alpha where alpha^2 belongs""",
        "linearised around zero instead of flow0": """
def answer(flow, flow0, ix, iy, it, alpha):
    return horn_schunck_step(flow, np.zeros_like(flow0), ix, iy, it, alpha)""",
    },
    "Lucas-Kanade window": {
        "the sign of I_t forgotten": """
def answer(ix, iy, it):
    a = np.stack([ix, iy], axis=1)
    return np.linalg.solve(a.T @ a, a.T @ it)""",
        "(v, u) instead of (u, v)": """
def answer(ix, iy, it):
    a = np.stack([iy, ix], axis=1)
    return np.linalg.solve(a.T @ a, -a.T @ it)""",
    },
    "endpoint error": {
        "the mean over every pixel": """
def answer(pred, target, valid):
    return (pred - target).norm(dim=0).mean().item()""",
        "the squared distance": """
def answer(pred, target, valid):
    return ((pred - target) ** 2).sum(dim=0)[valid].mean().item()""",
        "|du| + |dv| instead of the length": """
def answer(pred, target, valid):
    return (pred - target).abs().sum(dim=0)[valid].mean().item()""",
    },
    "correlation": {
        "the sum over the channels instead of the mean": """
def answer(f1, f2, max_displacement, stride):
    return f1.shape[1] * correlation(f1, f2, max_displacement, stride)""",
        "frame 2 shifted the other way": """
def answer(f1, f2, max_displacement, stride):
    d, (h, w) = max_displacement, f1.shape[-2:]
    p = F.pad(f2, (d, d, d, d))
    s = range(-d, d + 1, stride)
    return torch.stack([(f1 * p[:, :, d - y:d - y + h, d - x:d - x + w]).mean(1) for y in s for x in s], 1)""",
        "the displacements in x-major order": """
def answer(f1, f2, max_displacement, stride):
    d, (h, w) = max_displacement, f1.shape[-2:]
    p = F.pad(f2, (d, d, d, d))
    s = range(-d, d + 1, stride)
    return torch.stack([(f1 * p[:, :, d + y:d + y + h, d + x:d + x + w]).mean(1) for x in s for y in s], 1)""",
    },
    "brightness error": {
        "the L1 distance": """
def answer(image1, warped2):
    return (image1 - warped2).abs().sum(dim=1, keepdim=True)""",
        "the squared distance": """
def answer(image1, warped2):
    return ((image1 - warped2) ** 2).sum(dim=1, keepdim=True)""",
        "the channel dimension dropped": """
def answer(image1, warped2):
    return (image1 - warped2).norm(dim=1)""",
    },
    "warm-up + cosine": {
        "t instead of t + 1 in the warm-up": """
def answer(steps, warmup_steps, total_steps):
    return np.minimum(1.0, steps / warmup_steps) * 0.5 * (1 + np.cos(np.pi * steps / total_steps))""",
        "the cosine starting after the warm-up": """
def answer(steps, warmup_steps, total_steps):
    after = np.clip(steps - warmup_steps, 0, None) / (total_steps - warmup_steps)
    return np.minimum(1.0, (steps + 1) / warmup_steps) * 0.5 * (1 + np.cos(np.pi * after))""",
    },
    "abs rel": {
        "divided by the prediction": """
def answer(pred, target, valid):
    return ((pred - target).abs() / pred)[valid].mean()""",
        "the holes included": """
def answer(pred, target, valid):
    return ((pred - target).abs() / target).mean()""",
    },
    "scale-invariant loss": {
        "lambda = 1 (blind to scale) instead of 0.5": """
def answer(pred, target, valid, lam=0.5):
    g = (torch.log(pred) - torch.log(target))[valid]
    return (g ** 2).mean() - g.mean() ** 2""",
        "the mean of g not squared": """
def answer(pred, target, valid, lam=0.5):
    g = (torch.log(pred) - torch.log(target))[valid]
    return (g ** 2).mean() - lam * g.mean()""",
        "log10 instead of the natural log": """
def answer(pred, target, valid, lam=0.5):
    g = (torch.log10(pred) - torch.log10(target))[valid]
    return (g ** 2).mean() - lam * g.mean() ** 2""",
    },
    "smooth-L1": {
        "the quadratic part not divided by beta": """
def answer(pred, target, valid, beta):
    e = (pred - target)[valid].abs()
    return torch.where(e < beta, 0.5 * e ** 2, e - 0.5 * beta).mean()""",
        "beta ignored (always beta = 1)": """
def answer(pred, target, valid, beta):
    return torch.nn.functional.smooth_l1_loss(pred[valid], target[valid])""",
    },
    "SAD cost volume": {
        "zero cost outside the image instead of inf": """
def answer(grey_left, grey_right, max_disparity, block_size):
    volume = stereo_cost_volume(grey_left, grey_right, max_disparity, block_size=block_size)
    return np.where(np.isinf(volume), 0, volume)""",
        "the match searched at x + d": """
def answer(grey_left, grey_right, max_disparity, block_size):
    h, w = grey_left.shape
    r = block_size // 2
    volume = np.full((max_disparity + 1, h, w), np.inf, dtype=np.float32)
    for d in range(max_disparity + 1):
        for y in range(r, h - r):
            for x in range(r, w - r - d):
                volume[d, y, x] = np.abs(grey_left[y - r:y + r + 1, x - r:x + r + 1]
                                         - grey_right[y - r:y + r + 1, x + d - r:x + d + r + 1]).sum()
    return volume""",
        "squared differences (SSD)": """
def answer(grey_left, grey_right, max_disparity, block_size):
    h, w = grey_left.shape
    r = block_size // 2
    volume = np.full((max_disparity + 1, h, w), np.inf, dtype=np.float32)
    for d in range(max_disparity + 1):
        for y in range(r, h - r):
            for x in range(r + d, w - r):
                volume[d, y, x] = ((grey_left[y - r:y + r + 1, x - r:x + r + 1]
                                    - grey_right[y - r:y + r + 1, x - d - r:x - d + r + 1]) ** 2).sum()
    return volume""",
    },
    "motorcycle depth": {
        "the principal points' offset forgotten": """
def answer(disparity, valid, focal_px, baseline_m, doffs_px):
    depth = focal_px * baseline_m / disparity
    return torch.where(valid, depth, torch.full_like(depth, float("inf")))""",
        "0 instead of inf where unknown": """
def answer(disparity, valid, focal_px, baseline_m, doffs_px):
    depth = focal_px * baseline_m / (disparity + doffs_px)
    return torch.where(valid, depth, torch.zeros_like(depth))""",
        "millimetres instead of metres": """
def answer(disparity, valid, focal_px, baseline_m, doffs_px):
    depth = 1000 * focal_px * baseline_m / (disparity + doffs_px)
    return torch.where(valid, depth, torch.full_like(depth, float("inf")))""",
    },
    "bad-2 with holes": {
        "the holes left out": """
def answer(error, valid, has_estimate, threshold=2.0):
    return (error > threshold)[valid & has_estimate].float().mean().item()""",
        "the holes counted as good": """
def answer(error, valid, has_estimate, threshold=2.0):
    return ((error > threshold) & has_estimate)[valid].float().mean().item()""",
        "an error of exactly 2 px counted as bad": """
def answer(error, valid, has_estimate, threshold=2.0):
    return ((error >= threshold) | ~has_estimate)[valid].float().mean().item()""",
    },
    "forward motion T": {
        "the small-motion approximation T = Z w / r": """
def answer(r, flow_r, Z):
    return Z * flow_r / r""",
        "r and Z swapped": """
def answer(r, flow_r, Z):
    return r * flow_r / (Z + flow_r)""",
    },
    "seconds to training": {
        "only the previous training item": """
def answer(train_idx, val_idx, fps):
    train = np.asarray(train_idx)
    out = []
    for v in val_idx:
        before = train[train < v]
        out.append(v - before.max() if len(before) else np.abs(train - v).min())
    return np.array(out) / fps""",
        "frames instead of seconds": """
def answer(train_idx, val_idx, fps):
    return np.abs(np.asarray(val_idx)[:, None] - np.asarray(train_idx)[None]).min(axis=1).astype(float)""",
    },
    "scene_motion": {
        "P2 back-projected at (x, y) instead of (x + u, y + v)": """
def answer(flow, disp1, disp2, fx, fy, cx, cy, baseline):
    h, w = disp1.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    p = lambda px, py, d: torch.stack([fx * baseline / d * (px - cx) / fx, fx * baseline / d * (py - cy) / fy,
                                       fx * baseline / d])
    return p(x, y, disp2) - p(x, y, disp1)""",
        "disp1 used at both times": """
def answer(flow, disp1, disp2, fx, fy, cx, cy, baseline):
    h, w = disp1.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    p = lambda px, py, d: torch.stack([fx * baseline / d * (px - cx) / fx, fx * baseline / d * (py - cy) / fy,
                                       fx * baseline / d])
    return p(x + flow[0], y + flow[1], disp1) - p(x, y, disp1)""",
        "fx and fy swapped": """
def answer(flow, disp1, disp2, fx, fy, cx, cy, baseline):
    h, w = disp1.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    p = lambda px, py, d: torch.stack([fx * baseline / d * (px - cx) / fy, fx * baseline / d * (py - cy) / fx,
                                       fx * baseline / d])
    return p(x + flow[0], y + flow[1], disp2) - p(x, y, disp1)""",
    },
    "sf_outlier_rate": {
        "AND of the maps instead of OR": """
def answer(pred, target):
    o = lambda e, t: (e > 3) & (e > 0.05 * t)
    bad = (o((pred["disp1"] - target["disp1"]).abs(), target["disp1"].abs())
           & o((pred["disp2"] - target["disp2"]).abs(), target["disp2"].abs())
           & o((pred["flow"] - target["flow"]).norm(dim=0), target["flow"].norm(dim=0)))
    return bad[target["valid"]].float().mean().item()""",
        "3 px alone (the 5 % forgotten)": """
def answer(pred, target):
    bad = (((pred["disp1"] - target["disp1"]).abs() > 3) | ((pred["disp2"] - target["disp2"]).abs() > 3)
           | ((pred["flow"] - target["flow"]).norm(dim=0) > 3))
    return bad[target["valid"]].float().mean().item()""",
        "averaged over every pixel, not the valid ones": """
def answer(pred, target):
    o = lambda e, t: (e > 3) & (e > 0.05 * t)
    bad = (o((pred["disp1"] - target["disp1"]).abs(), target["disp1"].abs())
           | o((pred["disp2"] - target["disp2"]).abs(), target["disp2"].abs())
           | o((pred["flow"] - target["flow"]).norm(dim=0), target["flow"].norm(dim=0)))
    return bad.float().mean().item()""",
    },
    "disparity_at_reference": {
        "sampled at (x - u, y - v)": """
def answer(disp_t2, flow):
    h, w = disp_t2.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    grid = torch.stack([2 * (x - flow[0]) / (w - 1) - 1, 2 * (y - flow[1]) / (h - 1) - 1], dim=-1)
    return F.grid_sample(disp_t2[None, None], grid[None], align_corners=True)[0, 0]""",
        "the border repeated outside the frame": """
def answer(disp_t2, flow):
    h, w = disp_t2.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    grid = torch.stack([2 * (x + flow[0]) / (w - 1) - 1, 2 * (y + flow[1]) / (h - 1) - 1], dim=-1)
    return F.grid_sample(disp_t2[None, None], grid[None], align_corners=True, padding_mode="border")[0, 0]""",
        "the nearest pixel instead of bilinear": """
def answer(disp_t2, flow):
    h, w = disp_t2.shape
    y, x = torch.meshgrid(torch.arange(h, dtype=flow.dtype), torch.arange(w, dtype=flow.dtype), indexing="ij")
    grid = torch.stack([2 * (x + flow[0]) / (w - 1) - 1, 2 * (y + flow[1]) / (h - 1) - 1], dim=-1)
    return F.grid_sample(disp_t2[None, None], grid[None], mode="nearest", align_corners=True)[0, 0]""",
    },
    "octile heuristic": {
        "the Euclidean distance": """
def answer(d_rows, d_cols):
    return np.hypot(d_rows, d_cols)""",
        "1.4 for a diagonal step": """
def answer(d_rows, d_cols):
    dr, dc = np.abs(d_rows), np.abs(d_cols)
    return np.maximum(dr, dc) + 0.4 * np.minimum(dr, dc)""",
        "the signed offsets (no absolute value)": """
def answer(d_rows, d_cols):
    return np.maximum(d_rows, d_cols) + (np.sqrt(2) - 1) * np.minimum(d_rows, d_cols)""",
    },
    "ground point to pixel": {
        "R instead of R transposed": """
def answer(x, z, rotation, height, K):
    u, v, w = K @ (rotation @ np.array([x, height, z]))
    return np.array([u / w, v / w])""",
        "the floor above the camera (y = -h)": """
def answer(x, z, rotation, height, K):
    u, v, w = K @ (rotation.T @ np.array([x, -height, z]))
    return np.array([u / w, v / w])""",
        "no division by the depth": """
def answer(x, z, rotation, height, K):
    return (K @ (rotation.T @ np.array([x, height, z])))[:2]""",
    },
    "inconsistent moves": {
        "diagonals that cut corners counted": """
def answer(h_map, grid):
    rows, cols = grid.shape
    count = 0
    for r, c in zip(*np.nonzero(~grid)):
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                r2, c2 = r + dr, c + dc
                if (dr, dc) != (0, 0) and 0 <= r2 < rows and 0 <= c2 < cols and not grid[r2, c2]:
                    count += int(h_map[r, c] > math.hypot(dr, dc) + h_map[r2, c2] + 1e-9)
    return count""",
        "only the four straight moves": """
def answer(h_map, grid):
    rows, cols = grid.shape
    count = 0
    for r, c in zip(*np.nonzero(~grid)):
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            r2, c2 = r + dr, c + dc
            if 0 <= r2 < rows and 0 <= c2 < cols and not grid[r2, c2]:
                count += int(h_map[r, c] > 1 + h_map[r2, c2] + 1e-9)
    return count""",
        "h(n) >= c + h(m) (equality counted)": """
def answer(h_map, grid):
    rows, cols = grid.shape
    count = 0
    for r, c in zip(*np.nonzero(~grid)):
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                r2, c2 = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= r2 < rows and 0 <= c2 < cols) or grid[r2, c2]:
                    continue
                if dr and dc and (grid[r, c2] or grid[r2, c]):
                    continue
                count += int(h_map[r, c] >= math.hypot(dr, dc) + h_map[r2, c2] - 1e-9)
    return count""",
    },
    "my_box_iou": {
        "pixel-inclusive areas (the + 1 convention)": """
def answer(boxes1, boxes2):
    area = lambda b: (b[:, 2] - b[:, 0] + 1) * (b[:, 3] - b[:, 1] + 1)
    lt = torch.maximum(boxes1[:, None, :2], boxes2[None, :, :2])
    rb = torch.minimum(boxes1[:, None, 2:], boxes2[None, :, 2:])
    inter = (rb - lt + 1).clamp(min=0).prod(-1)
    return inter / (area(boxes1)[:, None] + area(boxes2)[None] - inter)""",
        "the intersection counted twice in the union": """
def answer(boxes1, boxes2):
    area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    lt = torch.maximum(boxes1[:, None, :2], boxes2[None, :, :2])
    rb = torch.minimum(boxes1[:, None, 2:], boxes2[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    return inter / (area(boxes1)[:, None] + area(boxes2)[None])""",
        "negative overlaps not clamped": """
def answer(boxes1, boxes2):
    area = lambda b: (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    lt = torch.maximum(boxes1[:, None, :2], boxes2[None, :, :2])
    rb = torch.minimum(boxes1[:, None, 2:], boxes2[None, :, 2:])
    inter = (rb - lt).prod(-1)
    return inter / (area(boxes1)[:, None] + area(boxes2)[None] - inter)""",
    },
    "my_nms": {
        "the boxes visited in index order, not by score": """
def answer(boxes, scores, threshold):
    keep = []
    for i in range(len(scores)):
        if all(box_iou(boxes[i:i + 1], boxes[j:j + 1]).item() <= threshold for j in keep):
            keep.append(i)
    return torch.tensor(sorted(keep, key=lambda i: -float(scores[i])), dtype=torch.int64)""",
        "the kept indices returned in index order": """
def answer(boxes, scores, threshold):
    return nms(boxes, scores, threshold).sort().values""",
        "ties broken by the higher index": """
def answer(boxes, scores, threshold):
    keep = []
    for i in sorted(range(len(scores)), key=lambda i: (-float(scores[i]), -i)):
        if all(box_iou(boxes[i:i + 1], boxes[j:j + 1]).item() <= threshold for j in keep):
            keep.append(i)
    return torch.tensor(keep, dtype=torch.int64)""",
    },
    "track velocity": {
        "the last two centres only": """
def answer(times, centres):
    return (centres[-1] - centres[-2]) / (times[-1] - times[-2])""",
        "the first and last centres only": """
def answer(times, centres):
    return (centres[-1] - centres[0]) / (times[-1] - times[0])""",
        "the mean of the difference quotients": """
def answer(times, centres):
    return (np.diff(centres, axis=0) / np.diff(times)[:, None]).mean(axis=0)""",
    },
    "swept rectangles": {
        "the horizon itself left out": """
def answer(centre, velocity, half, horizon, step):
    taus = np.arange(0.0, horizon, step)
    moved = centre + velocity * taus[:, None]
    return np.concatenate([moved - half, moved + half], axis=1)""",
        "the half size taken as the full size": """
def answer(centre, velocity, half, horizon, step):
    taus = np.arange(0.0, horizon + 1e-9, step)
    moved = centre + velocity * taus[:, None]
    return np.concatenate([moved - half / 2, moved + half / 2], axis=1)""",
    },
}
