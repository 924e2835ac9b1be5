from mvsself.eval.report import write_pipeline_report


def _metrics(**stages):
    out = {}
    for stage, (depth, cloud, fscore) in stages.items():
        out |= {f"{stage}/depth/abs_err": depth, f"{stage}/pcd/overall": cloud, f"{stage}/pcd/fscore": fscore}
    return out


def test_headline_gives_each_iteration_its_ratios_against_the_initialisation_and_the_verdicts(tmp_path):
    metrics = _metrics(init=(10.0, 1.0, 0.40), iter1=(8.5, 0.94, 0.39), iter2=(7.9, 0.96, 0.45))
    text = write_pipeline_report(tmp_path, metrics, ["init", "iter1", "iter2"], 2, [2.0]).read_text()
    lines = text.splitlines()
    iter1 = next(line for line in lines if line.startswith("- **iter1 against init**"))
    iter2 = next(line for line in lines if line.startswith("- **iter2 against init**"))
    assert "held-out depth x0.85 (fails <= 0.80)" in iter1 and "cloud overall x0.94 (passes <= 0.95)" in iter1
    assert "f-score 40.0 -> 39.0 % (fails >= init)" in iter1
    assert "held-out depth x0.79 (passes" in iter2 and "cloud overall x0.96 (fails" in iter2
    assert "40.0 -> 45.0 % (passes" in iter2
    assert lines.index(iter1) < lines.index(next(line for line in lines if line.startswith("## ")))  # at the top


def test_headline_is_left_out_where_the_first_stage_has_no_score(tmp_path):
    metrics = {"iter1/depth/abs_err": 5.0}
    text = write_pipeline_report(tmp_path, metrics, ["init", "iter1"], 1, [2.0]).read_text()
    assert "against init" not in text
