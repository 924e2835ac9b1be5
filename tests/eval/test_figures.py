"""The run's and the sweep's figures: a panel and an axis per metric, every cell labelled."""

import numpy as np

from mvsself.eval.figures import heatmap_figure, save_figure, stage_figure
from mvsself.io import read_image


def test_each_metric_has_its_own_panel_and_axis_and_gaps_stay_gaps(tmp_path):
    series = {"cloud overall": [1.72, 1.85, 1.73], "depth abs err": [8.05, 7.02, None], "never": [None, None, None]}
    figure = stage_figure(series, ["init", "iter1", "iter2"], "errors per stage")
    panels = figure.get_axes()
    assert [a.get_title() for a in panels] == ["cloud overall", "depth abs err"]  # an empty series is left out
    cloud, depth = (a.get_ylim() for a in panels)
    assert cloud[0] < 1.72 and cloud[1] > 1.85 and cloud[1] < 2.5  # its own scale, not the depth's 0-8
    assert depth[0] < 7.02 and depth[1] > 8.05
    assert [t.get_text() for t in panels[1].texts] == ["8.05", "7.02"]  # the missing iter2 is not drawn
    assert [t.get_text() for t in panels[0].get_xticklabels()] == ["init", "iter1", "iter2"]
    picture = read_image(save_figure(figure, tmp_path / "stages.png"))
    assert picture.shape[1] > 2 * picture.shape[0]  # two panels side by side


def test_values_that_three_digits_write_alike_get_the_decimals_that_tell_them_apart():
    series = {"mask covered": [99.965, 99.979, 99.985], "points inside": [90.135, 89.884, 90.001]}
    covered, inside = stage_figure(series, ["init", "iter1", "iter2"], "per stage").get_axes()
    assert [t.get_text() for t in covered.texts] == ["99.965", "99.979", "99.985"]  # not "100" three times
    assert [t.get_text() for t in inside.texts] == ["90.1", "89.9", "90"]  # three digits already tell them apart


def test_heatmap_labels_axes_and_every_cell_and_marks_failed_ones(tmp_path):
    grid = np.array([[0.5, 0.4], [np.nan, 0.2]])
    figure = heatmap_figure(
        grid, ["1", "2"], ["1", "2"], "pseudo.consistency.r_max", "pseudo.consistency.n_min", "coverage"
    )
    (axes, _colorbar) = figure.get_axes()
    assert axes.get_xlabel() == "pseudo.consistency.n_min" and axes.get_ylabel() == "pseudo.consistency.r_max"
    assert axes.get_title() == "coverage"
    assert sorted(t.get_text() for t in axes.texts) == ["0.2", "0.4", "0.5", "failed"]
    assert read_image(save_figure(figure, tmp_path / "map.png")).shape[0] > 100


def test_picture_grid_has_a_row_per_stage_and_titles_each_picture():
    from mvsself.eval.figures import picture_grid

    picture = np.zeros((48, 64, 3))
    rows = {"init": [("depth", picture), ("error", picture)], "iter1": [("depth", picture)]}
    figure = picture_grid(rows)
    shown = [a.get_title() for a in figure.get_axes() if a.images]
    assert shown == ["init: depth", "init: error", "iter1: depth"]  # iter1's second cell stays empty
