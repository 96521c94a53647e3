"""Train a notebook's models from the command line, on one process or many (torchrun).

    python -m course_lib.experiments 03                      # notebook 03, class preset
    python -m course_lib.experiments 03 --preset full --device cuda
    torchrun --standalone --nproc_per_node=4 -m course_lib.experiments 03 --preset full
    python -m course_lib.experiments --list                  # every notebook's runs, cached?
    python -m course_lib.experiments --list --preset full    # ... their steps and times

``--list`` trains nothing: for every run it prints whether it is cached, its optimizer steps,
and its estimated time on this machine and on one GPU, from one optimizer step timed here
(``course_lib.estimates``; the GPU time is an estimate from the step's operations unless the
device is a GPU).

Every run lands in the checkpoint cache under ``COURSE_DATA`` exactly where the notebook looks
for it: the configuration, global batch included, is the notebook's own
(``course_lib.experiments.<topic>``); under torchrun ``course_lib.train.fit`` gives each of the
N ranks a share of batch / N, and the cache key records the global batch.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m course_lib.experiments",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("notebook", nargs="?", help="notebook number, e.g. 03")
    parser.add_argument("--preset", choices=("tiny", "class", "full"),
                        help="sets COURSE_PRESET (default: the environment's, else class)")
    parser.add_argument("--device", help="sets COURSE_DEVICE: cpu, cuda, cuda:N or mps")
    parser.add_argument("--list", action="store_true",
                        help="show which models each notebook trains and whether each is cached")
    args = parser.parse_args(argv)
    if args.preset:
        os.environ["COURSE_PRESET"] = args.preset
    if args.device:
        os.environ["COURSE_DEVICE"] = args.device
    # imported after the variables are set: everything below reads them
    from course_lib import config
    from course_lib.estimates import format_duration
    from course_lib.experiments import NOTEBOOKS, experiment
    from course_lib.train import dry_run

    if args.list:
        where = "GPU" if config.device().type == "cuda" else "this CPU"
        print(f"{config.preset()} preset; times estimated from one optimizer step timed on "
              f"{where} (course_lib.estimates), training only")
        for number in [args.notebook] if args.notebook else NOTEBOOKS:
            module = experiment(number)
            with dry_run() as plan:
                module.train_all(progress=False)
            print(f"notebook {NOTEBOOKS[module_number(number)][0]}:")
            print(f"  {'run':<46}{'cached':<8}{'steps':>9}{'this machine':>14}{'one GPU':>10}"
                  f"  checkpoint")
            for run in plan:
                print(f"  {run['name']:<46}{'yes' if run['cached'] else 'no':<8}"
                      f"{run['steps']:>9}{format_duration(run['seconds']):>14}"
                      f"{format_duration(run['gpu_seconds']):>10}  {run['path'].name}")
            total = sum(run["seconds"] for run in plan), sum(run["gpu_seconds"] for run in plan)
            print(f"  {'all runs':<46}{'':<8}{sum(run['steps'] for run in plan):>9}"
                  f"{format_duration(total[0]):>14}{format_duration(total[1]):>10}")
        return 0
    if not args.notebook:
        parser.error("name a notebook (e.g. 03) or pass --list")
    module = experiment(args.notebook)
    started = time.perf_counter()
    module.train_all()
    if int(os.environ.get("RANK", "0")) == 0:
        print(f"trained notebook {args.notebook}'s runs {module.RUNS} in the {config.preset()} "
              f"preset on {os.environ.get('WORLD_SIZE', '1')} process(es) in "
              f"{time.perf_counter() - started:.0f} s; "
              f"cache: {config.data_root() / 'checkpoints'}")
    return 0


def module_number(notebook: str) -> str:
    return notebook.split("_")[0].zfill(2)


if __name__ == "__main__":
    sys.exit(main())
