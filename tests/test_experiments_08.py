"""Notebook 08 plans on notebook 04's UNet: one cache entry for both notebooks (issue 17)."""

from course_lib.experiments import depth, path_planning as planning
from course_lib.train import dry_run as planned_runs


def test_notebook_08_lists_exactly_notebook_04s_unet_run(course_data):
    with planned_runs() as notebook_08:
        planning.train_all(progress=False)
    with planned_runs() as notebook_04:
        depth.train_all(progress=False)
    assert [run["path"] for run in notebook_08] == [notebook_04[0]["path"]]
    assert notebook_04[0]["name"] == planning.RUNS[0] == depth.RUNS[0]
