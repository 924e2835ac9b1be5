"""Self-training on pseudo labels (paper sec. 3.3), or supervised training on ground truth.

Which labels a batch carries is the data's choice (``data.depth_source.train``: ``pseudo`` or
``gt``); the module regresses every level's depth onto ``batch["depth"]``.

Beside the labels, the unsupervised image-synthesis loss can go on training the pixels the labels leave
out (``synthesis_where="unlabelled"``: at each level the pixels :func:`~mvsself.losses.pseudo.label_at` gives
no label) or every pixel (``"all"``), weighted by ``synthesis_weight`` (0, the paper's: labels only). Without
it nothing holds the unlabelled pixels to what the initialisation learnt there; with it every depth moves, the
labelled ones too, since the weights are shared (docs/results.md, "The unsupervised loss beside the labels").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from torch import Tensor, nn

from mvsself.losses.pseudo import PseudoDepthLoss, label_at
from mvsself.systems.base import MVSModule

SYNTHESIS_WHERE = ("unlabelled", "all")


class PseudoSupervisedMVSModule(MVSModule):
    """``loss``: a :class:`~mvsself.losses.pseudo.PseudoDepthLoss` (default: L1); ``synthesis``: a
    :class:`~mvsself.losses.SynthesisLoss` (or its node), built and used only when ``synthesis_weight > 0``."""

    def __init__(
        self,
        net: nn.Module | Mapping,
        loss: nn.Module | Mapping | None = None,
        optimizer: Callable | Mapping | None = None,
        scheduler: Callable | Mapping | None = None,
        depth_thresholds: Sequence[float] = (2.0, 4.0, 8.0),
        on_nonfinite: str = "raise",
        synthesis: nn.Module | Mapping | None = None,
        synthesis_weight: float = 0.0,
        synthesis_where: str = "unlabelled",
    ) -> None:
        if not synthesis_weight >= 0:
            raise ValueError(f"synthesis_weight must be >= 0, got {synthesis_weight}")
        if synthesis_where not in SYNTHESIS_WHERE:
            raise ValueError(f"synthesis_where must be one of {SYNTHESIS_WHERE}, got {synthesis_where!r}")
        if synthesis_weight > 0 and synthesis is None:
            raise ValueError(f"synthesis_weight={synthesis_weight} needs a synthesis loss (system ... synthesis)")
        super().__init__(
            net,
            loss,
            optimizer,
            scheduler,
            depth_thresholds,
            on_nonfinite,
            own_parts={"synthesis": synthesis if synthesis_weight > 0 else None},
            own_settings={"synthesis_weight": float(synthesis_weight), "synthesis_where": synthesis_where},
        )
        self.synthesis_weight, self.synthesis_where = float(synthesis_weight), synthesis_where

    def default_loss(self) -> PseudoDepthLoss:
        return PseudoDepthLoss()

    def training_step(self, batch: dict, batch_idx: int):
        if "depth" not in batch:
            raise ValueError("pseudo-supervised training needs labels: set data.depth_source.train to pseudo or gt")
        out = self(batch)
        terms = self.loss(out.depths, batch["depth"], batch.get("depth_spread"))
        if self.synthesis is not None:
            terms = self.with_synthesis(terms, out, batch)
        return self.training_loss(terms, batch)

    def with_synthesis(self, terms: dict[str, Tensor], out, batch: dict) -> dict[str, Tensor]:
        """The label terms with the synthesis loss's (``synthesis/<term>``) and its weighted total added."""
        pixels = None
        if self.synthesis_where == "unlabelled":
            label = batch["depth"]
            pixels = [label_at(label.to(depth.dtype), depth.shape[-2:]) == 0 for depth in out.depths]
        synthesis = self.synthesis(out, batch["extrinsics"], pixels)
        return {
            **terms,
            **{f"synthesis/{k}": v for k, v in synthesis.items()},
            "total": terms["total"] + self.synthesis_weight * synthesis["total"],
        }
