"""Tasks: what ``mvsself task=<name>`` runs; plain functions ``(cfg, run_dir, metrics) -> None`` that add their
final values to ``metrics`` as they go (:func:`run_task` writes them to ``metrics.json``, even on failure)."""

from mvsself.tasks.runner import TASKS, run_task

__all__ = ["TASKS", "run_task"]
