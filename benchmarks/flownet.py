"""FlowNetS / FlowNetC / FlowNet2-CSS: inference speed, and EPE after the class-preset training.

Run as ``python benchmarks/flownet.py [--device cpu|cuda] [--skip-epe]``.

1. Frames per second (batch 1, ``torch.no_grad``, eval mode) at the papers' 384x512 and at
   the class size 128x128, for the papers' nets (``width=1``, correlation ``D=20, s=2``) and for
   the narrow class nets of notebook 03 (``width=0.25``, ``D=4, s=1``).
2. EPE on notebook 03's held-out FlyingShapes set (the class preset's: 100 pairs, seed 3,
   128x128) of the nets that the notebook trained in the class preset, read from the checkpoint
   cache under ``COURSE_DATA`` (run the notebook, or ``python -m course_lib.experiments 03``, once
   first), next to Farneback and DIS. The configuration is the notebook's own
   (``course_lib.experiments.flow``), so the cache entries found are exactly the notebook's.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

os.environ["COURSE_PRESET"] = "class"  # the notebook's class preset, before course_lib reads it

from course_lib import config  # noqa: E402
from course_lib.classical import dis, farneback  # noqa: E402
from course_lib.experiments.flow import flow_data, settings as flow_settings, train_all  # noqa: E402
from course_lib.metrics.flow import epe  # noqa: E402
from course_lib.models.flownet import FlowNet2CSS, FlowNetC, FlowNetS  # noqa: E402
from course_lib.train import dry_run  # noqa: E402

NETS = ("FlowNetS", "FlowNetC", "FlowNet2-CSS")


def build(name: str, width: float, displacement: int, stride: int):
    if name == "FlowNetS":
        return FlowNetS(width=width)
    if name == "FlowNetC":
        return FlowNetC(width=width, max_displacement=displacement, stride=stride)
    return FlowNet2CSS(width=width, max_displacement=displacement, stride=stride)


def frames_per_second(model, size, device, repeats=3) -> float:
    image1, image2 = torch.rand(2, 1, 3, *size, device=device).unbind(0)
    model.to(device).eval()
    with torch.no_grad():
        model(image1, image2)  # warm-up
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(repeats):
            model(image1, image2)
        if device.type == "cuda":
            torch.cuda.synchronize()
    return repeats / (time.perf_counter() - start)


def speed_table(device) -> None:
    print(f"inference, frames per second (batch 1, {device}, {torch.get_num_threads()} threads)")
    print(f"{'model':<14}{'setting':<26}{'384x512':>9}{'128x128':>9}")
    notebook = flow_settings()
    settings = [("paper: width 1, D=20 s=2", 1.0, 20, 2),
                (f"class: width {notebook.width}, D={notebook.displacement} s=1", notebook.width,
                 notebook.displacement, 1)]
    for name in NETS:
        for label, width, displacement, stride in settings:
            model = build(name, width, displacement, stride)
            fps = [frames_per_second(model, size, device) for size in ((384, 512), notebook.size)]
            print(f"{name:<14}{label:<26}{fps[0]:>9.2f}{fps[1]:>9.1f}")


def epe_table() -> None:
    settings = flow_settings()
    data = flow_data(settings)
    with dry_run() as plan:  # reload the notebook's runs; train nothing
        models = train_all(settings, data, progress=False)
    missing = [run["name"] for run in plan if not run["cached"]]
    methods = {"Farneback": farneback, "DIS": dis}
    if missing:
        print(f"no class-preset checkpoints of {missing} under {config.data_root()}; run "
              "notebooks/03_flownet.ipynb or `python -m course_lib.experiments 03` first")
    else:
        for name in NETS:
            methods[name] = lambda a, b, model=models[name].eval(): model(a[None], b[None])[0]
    samples = data.test_set
    flow = torch.stack([s["flow"] for s in samples])
    valid = torch.stack([s["valid"] for s in samples])
    height, width = settings.size
    print(f"\nEPE on the held-out set ({len(samples)} pairs, {height}x{width})")
    print(f"{'method':<14}{'EPE (px)':>10}")
    with torch.no_grad():
        for name, method in methods.items():
            estimate = torch.stack([method(s["image1"], s["image2"]) for s in samples])
            print(f"{name:<14}{epe(estimate, flow, valid).item():>10.3f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--skip-epe", action="store_true")
    args = parser.parse_args()
    speed_table(torch.device(args.device))
    if not args.skip_epe:
        epe_table()


if __name__ == "__main__":
    main()
