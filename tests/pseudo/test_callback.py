"""PseudoLabelCallback inside Trainer.fit: rounds, iteration checkpoints, resume after a kill."""

import os
import signal
import time

import lightning as L
import pytest
import torch

from mvsself.callbacks import PseudoLabelCallback
from mvsself.models import CVPMVSNet
from mvsself.pseudo import Fusion, Inference, PseudoLabeler
from mvsself.recon import ConsistencyFilter, PoissonSurface
from mvsself.systems import PseudoSupervisedMVSModule

from support import tiny_datamodule


class CountingLabeler(PseudoLabeler):
    def __init__(self, fail_on_call: int | None = None):
        super().__init__(
            Inference(image_set="hr", n_src_views=2),
            ConsistencyFilter(r_max=20.0, n_min=0, n_neighbors=2),
            Fusion(knn=8),
            PoissonSurface(depth=6, min_points=10),
        )
        self.calls, self.fail_on_call = [], fail_on_call

    def run(self, net, datamodule, round_dir, previous_labels=None, progress=True):
        self.calls.append(round_dir.name)
        if self.fail_on_call == len(self.calls):
            raise RuntimeError(f"killed in {round_dir.name}")
        return super().run(net, datamodule, round_dir, previous_labels, progress=False)


def _fit(tmp_path, dm, labeler, ckpt_path=None):
    torch.manual_seed(0)
    callback = PseudoLabelCallback(
        labeler, root=str(tmp_path / "pseudo"), rounds=2, checkpoint_dir=str(tmp_path / "checkpoints"), progress=False
    )
    trainer = L.Trainer(
        max_epochs=callback.max_epochs,
        limit_train_batches=2,
        limit_val_batches=0,
        reload_dataloaders_every_n_epochs=1,
        callbacks=[callback],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path),
    )
    module = PseudoSupervisedMVSModule(CVPMVSNet(), optimizer=lambda params: torch.optim.Adam(params, 1e-3))
    trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)
    return callback


def test_two_rounds_make_labels_checkpoints_and_metrics(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    labeler = CountingLabeler()
    callback = _fit(tmp_path, dm, labeler)
    assert labeler.calls == ["round1", "round2"]
    assert (callback.rounds_made, callback.iterations_done) == (2, 2)
    assert (tmp_path / "checkpoints" / "iter1.pt").is_file() and (tmp_path / "checkpoints" / "iter2.pt").is_file()
    assert dm.pseudo_dir.endswith("round2/labels")
    assert {"pseudo/iter1/coverage", "pseudo/iter2/coverage"} <= set(callback.metrics)
    state = callback.state_dict()
    fresh = PseudoLabelCallback(labeler, root=str(tmp_path / "pseudo"))
    fresh.load_state_dict(state)
    assert fresh.state_dict() == state


def test_a_run_killed_while_making_round_two_resumes_there(tiny_synthetic, tmp_path):
    dm = tiny_datamodule(tiny_synthetic)
    with pytest.raises(RuntimeError, match="killed in round2"):  # Lightning swallows a real KeyboardInterrupt
        _fit(tmp_path, dm, CountingLabeler(fail_on_call=2))
    resume = tmp_path / "checkpoints" / "self-last.ckpt"
    assert resume.is_file() and (tmp_path / "checkpoints" / "iter1.pt").is_file()
    labeler = CountingLabeler()
    callback = _fit(tmp_path, tiny_datamodule(tiny_synthetic), labeler, ckpt_path=resume)
    assert labeler.calls == ["round2"]  # round 1 and its training are not redone
    assert (callback.rounds_made, callback.iterations_done) == (2, 2)
    assert (tmp_path / "checkpoints" / "iter2.pt").is_file()


class SlowLabeler(CountingLabeler):
    """A round that is sent SIGTERM at its start and would then take a minute."""

    def run(self, net, datamodule, round_dir, previous_labels=None, progress=True):
        self.calls.append(round_dir.name)
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(600):
            time.sleep(0.1)
        self.calls.append("finished")


@pytest.mark.slow  # minutes: `make test-slow` (CI runs it after `make test`)
def test_a_sigterm_stops_a_round_at_once_and_a_rerun_completes_it(tiny_synthetic, tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    labeler, start = SlowLabeler(), time.perf_counter()
    with pytest.raises(SystemExit) as stopped:  # Lightning's SIGTERMException
        _fit(tmp_path, tiny_datamodule(tiny_synthetic), labeler)
    assert time.perf_counter() - start < 30 and labeler.calls == ["round1"]
    assert stopped.value.code == 143
    assert signal.getsignal(signal.SIGTERM) is before  # Lightning's handler and ours are gone again
    labeler = CountingLabeler()
    callback = _fit(tmp_path, tiny_datamodule(tiny_synthetic), labeler)
    assert labeler.calls == ["round1", "round2"] and callback.iterations_done == 2


def test_bad_callback_settings():
    with pytest.raises(ValueError, match="weights"):
        PseudoLabelCallback(CountingLabeler(), root="x", weights="sometimes")
    with pytest.raises(ValueError, match="rounds"):
        PseudoLabelCallback(CountingLabeler(), root="x", rounds=0)


def _fit_two_one_batch_epochs(tmp_path, tiny_synthetic, module, callbacks) -> None:
    """Two outer iterations of one batch each, no validation, nothing written but the rounds."""
    trainer = L.Trainer(
        max_epochs=2,
        limit_train_batches=1,
        limit_val_batches=0,
        reload_dataloaders_every_n_epochs=1,
        callbacks=callbacks,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=str(tmp_path),
    )
    trainer.fit(module, datamodule=tiny_datamodule(tiny_synthetic))


def test_restart_mode_starts_every_iteration_from_the_initial_weights(tiny_synthetic, tmp_path):
    from mvsself.pseudo.labeler import weights_fingerprint

    class Watch(L.Callback):
        def __init__(self):
            self.at_epoch_start = []

        def on_train_epoch_start(self, trainer, pl_module):
            self.at_epoch_start.append(weights_fingerprint(pl_module.net))

    torch.manual_seed(0)
    net = CVPMVSNet()
    initial = weights_fingerprint(net)
    watch = Watch()
    callback = PseudoLabelCallback(
        CountingLabeler(), root=str(tmp_path / "p"), rounds=2, weights="restart", progress=False
    )
    module = PseudoSupervisedMVSModule(net, optimizer=lambda params: torch.optim.Adam(params, 1e-3))
    _fit_two_one_batch_epochs(tmp_path, tiny_synthetic, module, [callback, watch])
    assert watch.at_epoch_start == [initial, initial]
    assert weights_fingerprint(net) != initial


def test_a_round_keeps_an_ignored_sigterm_ignored_and_restores_the_handler_it_found():
    from mvsself.callbacks.pseudo_label import _stopped_by_sigterm

    before = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with _stopped_by_sigterm("a round"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.2)
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        with pytest.raises(SystemExit) as stopped, _stopped_by_sigterm("a round"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        assert stopped.value.code == 143 and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, before)


def test_every_iteration_gets_a_fresh_optimiser_and_schedule_and_scratch_new_weights(tiny_synthetic, tmp_path):
    # scratch: new weights each iteration; the optimiser and schedule are reset alike in every mode
    from mvsself.callbacks.pseudo_label import reinitialise
    from mvsself.pseudo.labeler import weights_fingerprint

    class Watch(L.Callback):
        def __init__(self):
            self.seen = []

        def on_train_epoch_start(self, trainer, pl_module):
            optimizer = trainer.optimizers[0]
            self.seen.append(
                (weights_fingerprint(pl_module.net), optimizer.param_groups[0]["lr"], len(optimizer.state))
            )

    torch.manual_seed(0)
    net = CVPMVSNet()
    initial = weights_fingerprint(net)
    expected = {}
    for seed in (1, 2):
        probe = CVPMVSNet()
        reinitialise(probe, seed)
        expected[seed] = weights_fingerprint(probe)
    watch = Watch()
    callback = PseudoLabelCallback(
        CountingLabeler(), root=str(tmp_path / "p"), rounds=2, weights="scratch", progress=False
    )
    module = PseudoSupervisedMVSModule(
        net,
        optimizer=lambda params: torch.optim.Adam(params, 1e-3),
        scheduler=lambda opt: torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[1], gamma=0.5),
    )
    _fit_two_one_batch_epochs(tmp_path, tiny_synthetic, module, [callback, watch])
    (w1, lr1, state1), (w2, lr2, state2) = watch.seen
    assert lr1 == lr2 == 1e-3 and state1 == state2 == 0  # iteration 2 did not inherit the halved lr or Adam's moments
    assert (w1, w2) == (expected[1], expected[2]) and initial not in (w1, w2)


def test_reinitialising_draws_from_the_seed_and_restores_the_generators_of_the_layers_devices():
    from types import SimpleNamespace

    from mvsself.callbacks.pseudo_label import cuda_devices, reinitialise
    from mvsself.pseudo.labeler import weights_fingerprint

    torch.manual_seed(0)
    a, b = CVPMVSNet(), CVPMVSNet()
    state = torch.random.get_rng_state()
    reinitialise(a, 3)
    reinitialise(b, 3)
    assert weights_fingerprint(a) == weights_fingerprint(b)
    assert torch.equal(torch.random.get_rng_state(), state)  # the global generator is left as it was
    assert cuda_devices(a) == []

    class OnGPUs:  # what cuda_devices reads of a module whose layers sit on GPUs 1 and 0
        def parameters(self):
            return [SimpleNamespace(device=torch.device("cuda", 1)), SimpleNamespace(device=torch.device("cpu"))]

        def buffers(self):
            return [SimpleNamespace(device=torch.device("cuda", 0))]

    assert cuda_devices(OnGPUs()) == [0, 1]
