"""The command line: ``mvsself task=<name> [overrides]`` (also ``python -m mvsself`` and ``python run.py``).

The configs ship inside the package (``pkg://mvsself.conf``); a user's own config folder joins them with
Hydra's search path, ``mvsself --config-dir my_conf experiment=mine``, without touching the package.

Importing this module imports neither torch nor Lightning (``--help`` and ``--cfg`` answer without them): the
task's module brings them when :func:`~mvsself.tasks.runner.run_task` runs it.
"""

from __future__ import annotations

import logging
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

import mvsself.conf  # noqa: F401  (importing it registers the config schemas, before @hydra.main composes)
from mvsself.cli_help import HELP_FLAGS, fast_group_listing
from mvsself.tasks.devices import check_launch
from mvsself.tasks.preflight import InputError
from mvsself.tasks.runner import objective, run_task


def main() -> None:
    """The command: Hydra's, with ``--help``/``-h`` listing the config groups in one pass (see
    :func:`fast_group_listing`)."""
    if HELP_FLAGS.intersection(sys.argv[1:]):
        with fast_group_listing():
            run()
    else:
        run()


@hydra.main(version_base="1.3", config_path="pkg://mvsself.conf", config_name="config")
def run(cfg: DictConfig) -> float | None:
    check_launch(cfg, HydraConfig.get())  # before the sweep's jobs: a launch that cannot work ends the sweep
    try:
        metrics = run_task(cfg)
    except Exception as error:
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            if is_input_error(error):
                logging.getLogger("mvsself").error("%s", error)
                sys.exit(2)
            raise
        # one bad job must not end a sweep: its metrics.json says why, task=summary shows it
        logging.getLogger("mvsself").exception("job %s failed", HydraConfig.get().job.num)
        metrics = {}
    return objective(cfg, metrics)  # what an optimising sweeper (optuna) reads


def is_input_error(error: BaseException) -> bool:
    """A file the user gave that is missing or not what it should be, or a value a task refused before it started
    (:class:`~mvsself.tasks.preflight.InputError`): its message names the file or key and says what is wrong, so
    a traceback would only bury it."""
    if isinstance(error, FileNotFoundError | InputError):
        return True  # without importing the io package, which loads torch: a preflight's refusal answers at once
    from mvsself.io.errors import MVSFormatError

    return isinstance(error, MVSFormatError)
