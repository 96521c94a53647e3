"""Notebook 06's results table and the pipeline's frames per second, per stage.

Run as ``python benchmarks/speed.py`` (the active preset's sizes, ``COURSE_PRESET``, default
"class"; checkpoints are cached under ``COURSE_DATA`` like the notebook's, so a second run only
renders and evaluates). Prints: the block-split table (val MSE in (m/s)^2 and RMSE in mph) of
the mean prediction, every geometric estimator and every learned regressor; the raw-flow NVIDIA
net's val MSE under the random and the block split; and milliseconds per stage with the frames
per second of three pipelines at the working resolution (64 x 128 frames, the NVIDIA net on a
66 x 220 flow picture), batch size 1, with the current torch thread setting.
"""

from __future__ import annotations

import time

import torch

from course_lib import config
from course_lib.classical import dis, farneback
from course_lib.datasets import SpeedItems
from course_lib.experiments import speed as experiment
from course_lib.models import predict_speeds, speed_regressor_output
from course_lib.speed import (SPEED_ERROR_COLUMNS, geometric_rows, geometric_speed, speed_errors,
                              time_stages)
from course_lib.tables import format_table

STAGE_COLUMNS = [("pipeline", "pipeline", ""), ("stages", "ms per stage", ""), ("fps", "fps", ".0f")]


def main() -> None:
    config.seed_everything(0)
    settings = experiment.settings()  # the notebook's drive and schedule
    config.print_sizes(size=settings.size, num_frames=settings.num_frames, width=settings.width,
                       threads=torch.get_num_threads())
    started = time.perf_counter()
    _, data = experiment.drive_data(settings)
    print(f"rendered {len(data)} items with Farneback and DIS flow in "
          f"{time.perf_counter() - started:.0f} s")
    train_idx, val_idx = settings.block_split(len(data))
    depth_net, flow_nets, _, _ = experiment.train_helpers(data, val_idx, settings)
    flow_net = flow_nets["FlowNetC"]

    flows = {"true flow": data.flow, "DIS": data.dis, "FlowNetC": data.extra["flownet"]}
    depths = {"constant": None, "predicted": data.extra["predicted_depth"], "true": data.depth}
    geometric = geometric_rows(data, train_idx, flows, depths)
    mean_speed = torch.full((len(val_idx),), float(data.speed[train_idx].mean()))
    table = [{"model": "mean prediction", "depth": "-",
              **speed_errors(mean_speed, data.speed[val_idx])}]
    table += [{"model": f"geometric, {flow}", "depth": depth,
               **speed_errors(speeds[val_idx], data.speed[val_idx])}
              for (flow, depth), speeds in geometric.items()]
    models = experiment.train_regressors(data, train_idx, val_idx, settings, flow_net)
    learned, _ = experiment.learned_rows(models, data, val_idx)
    table += learned
    print(f"\nblock split ({settings.num_blocks} blocks, gap {settings.gap} items), "
          f"{len(train_idx)} train / "
          f"{len(val_idx)} val items\n" + format_table(table, SPEED_ERROR_COLUMNS))

    name = experiment.LEAK_MODEL
    leaky, (_, random_val) = experiment.train_leak_run(data, settings)
    random_mse = speed_errors(predict_speeds(leaky, name, SpeedItems(data, random_val)),
                              data.speed[random_val])["mse"]
    block_mse = next(row["mse"] for row in learned
                     if row["model"] == name and row["depth"] == "none")
    print(f"\n{name}: val MSE {random_mse:.3f} (m/s)^2 random split, {block_mse:.3f} block split")

    i = int(val_idx[0])
    frame1, frame2 = data.image1[i:i + 1], data.image2[i:i + 1]
    item = {key: value[None] for key, value in SpeedItems(data, [i])[0].items()}
    nvidia = models[(name, "none")]
    pipelines = {
        "geometric: DIS + UNet depth": {
            "flow (DIS)": lambda: dis(frame1[0], frame2[0]),
            "depth (UNet)": lambda: depth_net(frame1),
            "median of T": lambda: geometric_speed(data.dis[i:i + 1],
                                                   data.extra["predicted_depth"][i:i + 1],
                                                   data.camera, data.fps)},
        "geometric: FlowNetC + UNet depth": {
            "flow (FlowNetC)": lambda: flow_net(frame1, frame2),
            "depth (UNet)": lambda: depth_net(frame1),
            "median of T": lambda: geometric_speed(data.extra["flownet"][i:i + 1],
                                                   data.extra["predicted_depth"][i:i + 1],
                                                   data.camera, data.fps)},
        f"learned: {name}": {
            "flow (Farneback)": lambda: farneback(frame1[0], frame2[0]),
            "regressor": lambda: speed_regressor_output(nvidia, name, item)},
    }
    rows = []
    for pipeline, stages in pipelines.items():
        timing = time_stages(stages, repeats=config.choose(tiny=3, class_=30))
        rows.append({"pipeline": pipeline, "fps": timing["fps"], "stages": ", ".join(
            f"{stage} {1000 * seconds:.1f}" for stage, seconds in timing.items()
            if stage not in ("total", "fps"))})
    title = "ms per stage at 64 x 128 (NVIDIA input 66 x 220), batch 1:"
    print("\n" + format_table(rows, STAGE_COLUMNS, title=title))


if __name__ == "__main__":
    main()
