"""The multirun summary from job folders: swept parameters, failed and killed jobs, heat map."""

import json

from mvsself.eval.summary import read_jobs, swept_parameters, write_summary
from mvsself.io import read_image


def _job(root, n, overrides, metrics=None):
    folder = root / str(n)
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if metrics is not None:
        (folder / "metrics.json").write_text(json.dumps(metrics))


def test_summary_lists_every_job_and_says_which_failed(tmp_path):
    _job(
        tmp_path,
        0,
        ["task=pseudo", "pseudo.consistency.r_max=1", "pseudo.consistency.n_min=1"],
        {"pseudo/iter1/coverage": 0.5},
    )
    _job(
        tmp_path,
        1,
        ["task=pseudo", "pseudo.consistency.r_max=1", "pseudo.consistency.n_min=2"],
        {"pseudo/iter1/coverage": 0.4},
    )
    _job(
        tmp_path,
        2,
        ["task=pseudo", "pseudo.consistency.r_max=2", "pseudo.consistency.n_min=1"],
        {"error": "ValueError: bad", "time/x_s": 1},
    )
    _job(
        tmp_path, 10, ["task=pseudo", "pseudo.consistency.r_max=2", "pseudo.consistency.n_min=2"]
    )  # killed: no metrics
    jobs = read_jobs(tmp_path)
    assert [j.name for j in jobs] == ["0", "1", "2", "10"]  # numeric order
    assert swept_parameters(jobs) == ["pseudo.consistency.r_max", "pseudo.consistency.n_min"]
    assert jobs[2].status == "failed: ValueError: bad" and jobs[3].status.startswith("no metrics.json")
    written = write_summary(tmp_path, ["coverage"])
    table = written["md"].read_text()
    assert "| 0 | 1 | 1 | ok | 0.5 |" in table and "| 10 | 2 | 2 | no metrics.json" in table
    assert "2 finished" in table
    picture = read_image(written["heatmap"])
    assert picture.shape[0] > 100 and picture.shape[1] > 200
