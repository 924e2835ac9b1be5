"""The label strategies against the fair control, over seeds: one markdown table and one figure.

Reads finished ``task=control`` runs (each seed's unsupervised, label and ground-truth arms) and the
multirun folders of label strategies compared with them (``control.arms=[labels]
control.compare_with=<run>``, conf/experiment/control_cpu.yaml), then prints, per seed and model, the
held-out and test-view depth, the test cloud, the gaps closed and the labels' coverage, precision and
times, and draws how each label arm's change of test-view median bias goes with its change of cloud
overall, both against more unsupervised steps.

    python bench/control_strategies.py --control outputs/experiment/control_cpu/<time>/{0,1,2} \\
        --strategies outputs/experiment/control_cpu/<strategies of seed 1> ... --figure strategies.png
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import yaml

DEPTH_AND_CLOUD = [
    ("held-out depth", "depth/abs_err"),
    ("test-view depth", "test/depth/abs_err"),
    ("test-view median bias", "test/depth/median_bias"),
    ("cloud overall", "pcd/overall"),
    ("acc", "pcd/acc"),
    ("comp", "pcd/comp"),
    ("f-score @0.5", "pcd/fscore_0.5"),
]
LABELS = "labels/pseudo/"


def _metrics(run: Path) -> dict:
    path = run / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"{path}: missing (is {run} a finished run?)")
    return json.loads(path.read_text())


def _config(run: Path) -> dict:
    path = run / "config.yaml"
    if not path.is_file():
        raise SystemExit(f"{path}: missing (is {run} a run folder?)")
    return yaml.safe_load(path.read_text())


def _strategy(job: Path) -> str:
    """The job's label strategy (with its loss where not the strategy's own, and the synthesis term beside the
    labels if it has one) from its overrides."""
    overrides = (
        yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()) if job.joinpath(".hydra").is_dir() else []
    )

    def given(key: str) -> str | None:
        return next((o.split("=", 1)[1] for o in overrides if o.startswith(f"{key}=")), None)

    name = given("pseudo/labels") or "mesh"
    loss, weight = given("pseudo.loss"), given("pseudo.synthesis.weight")
    if loss:
        name = f"{name}, {loss}"
    if weight and float(weight) > 0:
        name = f"{name}, synthesis x{weight} on {given('pseudo.synthesis.where') or 'unlabelled'}"
    return name


def _fmt(value, percent: bool = False) -> str:
    if not isinstance(value, int | float) or math.isnan(value):
        return "-"
    return f"{100 * value:.1f} %" if percent else f"{value:.3f}" if abs(value) < 10 else f"{value:.2f}"


def collect(controls: list[Path], strategies: list[Path]) -> list[dict]:
    """One row per (seed, model): the control's three arms, then each strategy's label arm."""
    rows = []
    for run in controls:
        metrics, seed = _metrics(run), _config(run)["seed"]
        models = {"unsup": ("unsup", metrics), "labels: mesh": ("labels", metrics), "truth": ("truth", metrics)}
        for folder in strategies:
            for job in sorted(p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()):
                if not (job / "metrics.json").is_file() or _config(job)["seed"] != seed:
                    continue
                job_metrics = _metrics(job)
                if "labels/pcd/overall" in job_metrics:
                    models[f"labels: {_strategy(job)}"] = ("labels", job_metrics)
        for name, (arm, m) in models.items():
            row = {"seed": seed, "model": name, "unsup": metrics}
            row.update({label: m.get(f"{arm}/{key}") for label, key in DEPTH_AND_CLOUD})
            if arm == "labels":
                row["gap closed: cloud"] = m.get("gap_closed/pcd/overall")
                row["gap closed: held-out depth"] = m.get("gap_closed/depth/abs_err")
                row["labels: coverage"] = m.get(LABELS + "coverage")
                row["within 2"] = m.get(LABELS + "within_2")
                row["median bias"] = m.get(LABELS + "median_bias")
                row["spread median"] = m.get(LABELS + "spread_median")
                round_s = sum(v for k, v in m.items() if k.startswith(LABELS + "time/"))
                row["round s"] = round_s
                row["training s"] = m.get("time/labels_s", math.nan) - round_s
            rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    columns = [
        "seed",
        "model",
        *(label for label, _ in DEPTH_AND_CLOUD),
        "gap closed: cloud",
        "gap closed: held-out depth",
    ]
    columns += ["labels: coverage", "within 2", "median bias", "spread median", "round s", "training s"]
    percent = {"f-score @0.5", "labels: coverage", "within 2"}
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = [str(row["seed"]), row["model"]]
        for column in columns[2:]:
            value = row.get(column)
            cells.append(
                f"{value:.0f}" if column.endswith(" s") and isinstance(value, float) else _fmt(value, column in percent)
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> None:
    """Each label arm's change of test-view median bias against its change of cloud overall (both minus the
    same seed's unsupervised arm): below 0 on the x axis, nearer the camera."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = [r for r in rows if r["model"].startswith("labels")]
    strategies = sorted({r["model"] for r in arms})
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for i, name in enumerate(strategies):
        mine = [r for r in arms if r["model"] == name]
        dx = [r["test-view median bias"] - r["unsup"]["unsup/test/depth/median_bias"] for r in mine]
        dy = [r["cloud overall"] - r["unsup"]["unsup/pcd/overall"] for r in mine]
        ax.scatter(dx, dy, label=name.removeprefix("labels: "), marker="os^Dv"[i % 5])
        for x, y, r in zip(dx, dy, mine, strict=True):
            ax.annotate(f"seed {r['seed']}", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.axhline(0, color="grey", lw=0.6)
    ax.axvline(0, color="grey", lw=0.6)
    ax.set_xlabel("test-view median bias, labels - more unsupervised steps (mm)")
    ax.set_ylabel("cloud overall, labels - more unsupervised (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--control", type=Path, nargs="+", required=True, help="finished task=control runs, one per seed"
    )
    parser.add_argument("--strategies", type=Path, nargs="*", default=[], help="multirun folders of label strategies")
    parser.add_argument("--figure", type=Path, help="write the bias-against-cloud figure here")
    args = parser.parse_args()
    rows = collect(args.control, args.strategies)
    print(table(rows))
    arms = [r for r in rows if r["model"].startswith("labels")]
    dx = [r["test-view median bias"] - r["unsup"]["unsup/test/depth/median_bias"] for r in arms]
    dy = [r["cloud overall"] - r["unsup"]["unsup/pcd/overall"] for r in arms]
    if len(arms) > 2:
        mx, my = sum(dx) / len(dx), sum(dy) / len(dy)
        cov = sum((x - mx) * (y - my) for x, y in zip(dx, dy, strict=True))
        r = cov / math.sqrt(sum((x - mx) ** 2 for x in dx) * sum((y - my) ** 2 for y in dy))
        print(
            f"\ncorrelation of the label arms' change of test-view median bias with their change of cloud: {r:.2f} "
            f"({len(arms)} arms)"
        )
    if args.figure:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
