"""PseudoLabelCallback: Algorithm 1's outer loop inside one ``Trainer.fit``.

An outer iteration is ``epochs_per_round`` epochs. Before the first one the callback makes
round 1's labels with the weights training starts from (the unsupervised model); at the end
of iteration ``k`` it saves ``checkpoints/iter{k}.pt`` and, while ``k < rounds``, makes
round ``k + 1``'s labels with the current weights and points the training data at them (the
trainer reloads its dataloaders every epoch). Every outer iteration trains with a fresh
optimiser state and learning-rate schedule (as the reference trains each iteration anew), from
weights chosen by ``weights``: ``continue`` the previous iteration's, ``restart`` the starting
(unsupervised) ones, ``scratch`` a new random initialisation (seeded by the round: the
reference's choice). Round ``k``'s labels always come from iteration ``k - 1``'s model.

Its bookkeeping (rounds made, iterations trained, label folders) is part of Lightning
checkpoints; before it makes a round it saves the resume checkpoint, and a round resumes from
its stage manifests, so a run killed anywhere continues without redoing finished work.

Lightning only notes a SIGTERM and acts on it between training batches, and a round takes
minutes, so while one is made a SIGTERM stops it at once (every write is atomic and a round
resumes from its manifests; the run exits with 143, as a shell reports a SIGTERM). Under DDP a
rank waiting in a collective for the stopped one is stopped by the launcher (torchrun and srun
signal every rank, then kill the ones left).

Under DDP every rank runs these hooks: all ranks make each round together (each its share of
the views and scenes, see :mod:`mvsself.dist`), all get the same labels folder and metrics, and
each points its own datamodule at it; rank 0 alone writes the iteration checkpoints, and the
resume checkpoint is Lightning's (rank 0 writes, every rank calls). The round folder must be on
a filesystem that every node sees.
"""

from __future__ import annotations

import copy
import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities.exceptions import SIGTERMException

from mvsself import dist
from mvsself.models.checkpoint import write_weights
from mvsself.pseudo.labeler import PseudoLabeler

log = logging.getLogger(__name__)

WEIGHTS = ("continue", "restart", "scratch")


class PseudoLabelCallback(Callback):
    def __init__(
        self,
        labeler: PseudoLabeler,
        root: str,
        rounds: int = 2,
        epochs_per_round: int = 1,
        weights: str = "continue",
        checkpoint_dir: str | None = None,
        resume_name: str = "self-last.ckpt",
        progress: bool = True,
    ) -> None:
        if rounds < 1 or epochs_per_round < 1:
            raise ValueError(f"rounds and epochs_per_round must be >= 1, got {rounds} and {epochs_per_round}")
        if weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {weights!r}")
        labeler.check_rounds(rounds)
        self.labeler, self.root = labeler, Path(root)
        self.rounds, self.epochs_per_round, self.weights = rounds, epochs_per_round, weights
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir else None
        self.resume_name = resume_name
        self.progress = progress
        self.rounds_made = 0
        self.iterations_done = 0
        self.labels: dict[int, str] = {}
        self.metrics: dict[str, float] = {}
        self._initial_state: dict | None = None
        self._fresh_optimiser = False

    @property
    def max_epochs(self) -> int:
        return self.rounds * self.epochs_per_round

    def round_dir(self, k: int) -> Path:
        return self.root / f"round{k}"

    def labels_missing(self) -> bool:
        """The iteration about to train has no labels yet: a fresh start, or a run killed after it saved
        the last iteration and before it had made the next round's labels (``on_train_epoch_end``)."""
        return self.rounds_made == self.iterations_done < self.rounds

    def iteration_ended(self, epoch: int) -> int | None:
        """``k`` when epoch ``epoch`` (0-based) is the last of outer iteration ``k`` and ``k`` is not counted
        yet (a run resumed from the checkpoint saved at that epoch's end may end it again), else None."""
        if (epoch + 1) % self.epochs_per_round:
            return None
        k = (epoch + 1) // self.epochs_per_round
        return k if k > self.iterations_done else None

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.weights == "restart" and self._initial_state is None:
            self._initial_state = copy.deepcopy(pl_module.net.state_dict())
        if self.labels_missing():
            self._next_round(trainer, pl_module)
        trainer.datamodule.use_pseudo_labels(self.labels[self.rounds_made])

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        k = self.iteration_ended(trainer.current_epoch)
        if k is None:
            return
        self.iterations_done = k
        if self.checkpoint_dir is not None:
            if trainer.is_global_zero:
                self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
                write_weights(self.iteration_checkpoint(k), pl_module.net, f"iter{k}")
            # with this iteration counted: a kill while the next round is made resumes from here
            trainer.save_checkpoint(self.checkpoint_dir / self.resume_name)
        if k < self.rounds:
            self._next_round(trainer, pl_module)
            trainer.datamodule.use_pseudo_labels(self.labels[self.rounds_made])

    def iteration_checkpoint(self, k: int) -> Path:
        return self.checkpoint_dir / f"iter{k}.pt"

    def _next_round(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._make_round(self.rounds_made + 1, trainer, pl_module)
        if self.weights == "restart":
            pl_module.net.load_state_dict(self._initial_state)
        elif self.weights == "scratch":
            reinitialise(pl_module.net, seed=self.rounds_made)
            dist.broadcast_module(pl_module.net)
        # the first iteration starts with the optimiser Lightning just made; later ones get a fresh one when
        # their first epoch starts (on resume Lightning restores the optimisers only after on_fit_start)
        self._fresh_optimiser = self.rounds_made > 1

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._fresh_optimiser:
            fresh_optimisation(trainer)
            self._fresh_optimiser = False

    def _make_round(self, k: int, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        previous = Path(self.labels[k - 1]) if k - 1 in self.labels else None
        if trainer.is_global_zero:
            log.info("pseudo labels: round %d of %d into %s", k, self.rounds, self.round_dir(k))
        with _stopped_by_sigterm(f"pseudo-label round {k}"):
            labeler = self.labeler.for_round(k)
            result = labeler.run(pl_module.net, trainer.datamodule, self.round_dir(k), previous, self.progress)
        self.labels[k] = str(result.labels_dir)
        self.rounds_made = k
        self.metrics.update({f"pseudo/iter{k}/{name}": value for name, value in result.metrics.items()})
        for logger in trainer.loggers:  # a curve over the run: one point a round, at the step it was made
            logger.log_metrics({f"pseudo/{name}": value for name, value in result.metrics.items()}, trainer.global_step)
        if trainer.is_global_zero:
            shown = {n: round(v, 4) for n, v in result.metrics.items() if not n.startswith("time/")}
            log.info("pseudo labels: round %d done %s", k, shown)

    def state_dict(self) -> dict:
        return {
            "rounds_made": self.rounds_made,
            "iterations_done": self.iterations_done,
            "labels": dict(self.labels),
            "metrics": dict(self.metrics),
            "initial_state": self._initial_state,
        }

    def load_state_dict(self, state_dict: dict) -> None:
        self.rounds_made = state_dict["rounds_made"]
        self.iterations_done = state_dict["iterations_done"]
        self.labels = {int(k): v for k, v in state_dict["labels"].items()}
        self.metrics = dict(state_dict["metrics"])
        self._initial_state = state_dict.get("initial_state")


def reinitialise(net: torch.nn.Module, seed: int) -> None:
    """Every layer of ``net`` back to a random initialisation drawn from ``seed`` (the global RNGs are left as they
    were). Layers on a GPU draw from that GPU's generator: it is seeded, and restored after, too."""
    devices = cuda_devices(net)
    with torch.random.fork_rng(devices=devices):
        torch.random.default_generator.manual_seed(seed)
        for index in devices:  # only the GPUs the layers are on (torch.manual_seed would seed all, lazily)
            torch.cuda.default_generators[index].manual_seed(seed)
        for module in net.modules():
            if module is not net and hasattr(module, "reset_parameters"):
                module.reset_parameters()


def cuda_devices(module: torch.nn.Module) -> list[int]:
    """The indices of the CUDA devices holding ``module``'s parameters and buffers (sorted; [] on CPU)."""
    tensors = [*module.parameters(), *module.buffers()]
    return sorted({t.device.index for t in tensors if t.device.type == "cuda"})


def fresh_optimisation(trainer: L.Trainer) -> None:
    """Optimiser state cleared, learning rates back to their initial values, schedules at their epoch 0."""
    for optimizer in trainer.optimizers:
        optimizer.state.clear()
        for group in optimizer.param_groups:
            group["lr"] = group.get("initial_lr", group["lr"])
    for config in trainer.lr_scheduler_configs:
        config.scheduler.last_epoch = 0
        if hasattr(config.scheduler, "_last_lr"):
            config.scheduler._last_lr = [group["lr"] for group in config.scheduler.optimizer.param_groups]


@contextmanager
def _stopped_by_sigterm(what: str) -> Iterator[None]:
    """Inside: a SIGTERM runs the handler it finds (Lightning's notes it), then raises ``SIGTERMException``."""
    previous = signal.getsignal(signal.SIGTERM)
    # signal handlers live in the main thread; a SIGTERM someone chose to ignore stays ignored
    if threading.current_thread() is not threading.main_thread() or previous == signal.SIG_IGN:
        yield
        return

    def stop(signum, frame) -> None:
        if callable(previous):
            previous(signum, frame)
        log.warning("SIGTERM: stopping %s; a rerun resumes it", what)
        raise SIGTERMException(128 + signal.SIGTERM)

    signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)  # None: not set from Python
