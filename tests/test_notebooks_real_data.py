"""Notebooks 03, 04 and 05 on real datasets: their "On real data" paths run in the tiny preset.

Under pytest every notebook runs once with an empty data root, where each real-data section
skips with one line. Here the notebooks run again with tiny copies of MPI Sintel, KITTI 2015
and NYU Depth v2 written in their exact on-disk layouts (``real_format``): a photograph moved
by known shifts, so the truth in each file is exact. The tests check that each notebook took
its real path (its table printed, no skip line) and every assert cell held.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

import real_format

NOTEBOOKS = Path(__file__).parent.parent / "notebooks"
SKIPPED = "is not in the data root"


def run_notebook(name: str, data_root: Path, monkeypatch, first_cell: str = "") -> str:
    """Execute ``notebooks/name`` in the tiny preset with ``data_root``; its text output."""
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(data_root))
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    if first_cell:  # plays a part of the real dataset that a tiny copy cannot (below)
        notebook.cells.insert(0, nbformat.v4.new_code_cell(first_cell))
    NotebookClient(notebook, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    return "\n".join(output.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
                     for output in cell.get("outputs", []) if output.get("output_type") == "stream")


def test_notebook_03_scores_every_net_on_sintel_and_kitti(tmp_path, monkeypatch):
    real_format.write_sintel(tmp_path / "sintel")
    real_format.write_kitti(tmp_path / "kitti2015")
    text = run_notebook("03_flownet.ipynb", tmp_path, monkeypatch)
    assert SKIPPED not in text
    for column in ("Sintel clean EPE", "Sintel final EPE", "KITTI 2015 EPE"):
        assert column in text
    for row in ("PWCNet (1/4)", "FlowNet2-CSS (1/4)", "zero flow"):
        assert row in text
    assert "KITTI 2015: best learned model" in text


def test_notebook_03_without_the_data_skips_each_dataset_in_one_line(tmp_path, monkeypatch):
    real_format.write_kitti(tmp_path / "kitti2015")  # KITTI only: the Sintel columns are skipped
    text = run_notebook("03_flownet.ipynb", tmp_path, monkeypatch)
    assert text.count(SKIPPED) == 2 and "Sintel clean is not in the data root" in text
    assert "KITTI 2015 EPE" in text and "Sintel clean EPE" not in text


def test_notebook_05_scores_d1_on_kitti_by_the_devkits_rule(tmp_path, monkeypatch):
    real_format.write_kitti(tmp_path / "kitti2015")
    text = run_notebook("05_stereo_dispnet.ipynb", tmp_path, monkeypatch)
    assert SKIPPED not in text and "D1 by the devkit's rule" in text
    for row in ("SGBM", "BM census", "DispNetS (1/4)", "CostVolumeStereo (1/4)"):
        assert row in text


def test_notebook_04_trains_and_tests_on_nyu_and_says_what_the_small_split_holds(tmp_path,
                                                                                 monkeypatch):
    """12 training and 6 test rooms, fewer than the tiny preset's 48 + 8 and 16: the notebook
    takes what there is and says so. NYU's ``splits.mat`` must have the official SHA-256; the
    first cell stands the copy's hash in for it, as the unit tests of the loader do."""
    digest = real_format.write_nyu(tmp_path / "nyu_depth_v2")
    stand_in = f"from course_lib.datasets import formats\nformats.NYU_SPLITS_SHA256 = {digest!r}"
    text = run_notebook("04_monocular_depth.ipynb", tmp_path, monkeypatch, first_cell=stand_in)
    assert "source=NYUDepthV2" in text
    assert "NYU Depth v2 training rooms" in text and "NYU Depth v2 test rooms" in text
