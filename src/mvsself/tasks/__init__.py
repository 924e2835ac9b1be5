"""Tasks: what ``python run.py task=<name>`` runs; plain functions ``(cfg, run_dir) -> metrics``."""

from mvsself.tasks.runner import TASKS, run_task

__all__ = ["TASKS", "run_task"]
