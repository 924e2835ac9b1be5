"""Self-training on pseudo labels (paper sec. 3.3), or supervised training on ground truth.

Which labels a batch carries is the data's choice (``data.depth_source.train``: ``pseudo`` or
``gt``); the module regresses every level's depth onto ``batch["depth"]``.

Beside the labels, the unsupervised image-synthesis loss can go on training the pixels the labels leave
out (``synthesis_where="unlabelled"``: each level's pixels without a label,
:func:`~mvsself.losses.pseudo.unlabelled_pixels`) or every pixel (``"all"``), weighted by ``synthesis_weight``
(0, the paper's: labels only). Without it nothing holds the unlabelled pixels to what the initialisation learnt
there; with it every depth moves, the labelled ones too, since the weights are shared (docs/results.md, "The
unsupervised loss beside the labels").

**Units.** The labels' L1 is a length (scene units) and grows with the scene; the synthesis loss is a photometric
error and does not. So the weight has a unit (``synthesis_unit``): ``scene`` (the weight multiplies the loss as
given) or ``interval`` (it is multiplied by the batch's mean ``scene_interval``, each sample's scene's depth
interval in scene units: ``Scene.depth_interval``), which gives the two terms the same balance in a scene of any
size.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor, nn

from mvsself.losses.pseudo import PseudoDepthLoss, unlabelled_pixels
from mvsself.params import check_unit
from mvsself.systems.base import MVSModule

SYNTHESIS_WHERE = ("unlabelled", "all")


def check_synthesis(weight: float, where: str, unit: str = "scene") -> None:
    """The synthesis term's settings (``synthesis_weight``, ``synthesis_where``, ``synthesis_unit``) are ones the
    module takes."""
    if not weight >= 0:
        raise ValueError(f"synthesis_weight must be >= 0, got {weight}")
    if where not in SYNTHESIS_WHERE:
        raise ValueError(f"synthesis_where must be one of {SYNTHESIS_WHERE}, got {where!r}")
    check_unit(unit, "synthesis_unit")


class PseudoSupervisedMVSModule(MVSModule):
    """``loss``: a :class:`~mvsself.losses.pseudo.PseudoDepthLoss` (default: L1); ``synthesis``: a
    :class:`~mvsself.losses.SynthesisLoss` (or its node), built and used only when ``synthesis_weight > 0``."""

    def __init__(
        self,
        *args: Any,
        synthesis: nn.Module | Mapping | None = None,
        synthesis_weight: float = 0.0,
        synthesis_where: str = "unlabelled",
        synthesis_unit: str = "scene",
        **kwargs: Any,
    ) -> None:
        """``args`` / ``kwargs``: :class:`~mvsself.systems.base.MVSModule`'s (``net``, ``loss``, ``optimizer``, ...)."""
        check_synthesis(synthesis_weight, synthesis_where, synthesis_unit)
        if synthesis_weight > 0 and synthesis is None:
            raise ValueError(
                f"synthesis_weight={synthesis_weight} needs a synthesis loss "
                "(the system node's synthesis, conf/system/default.yaml)"
            )
        super().__init__(
            *args,
            own_parts={"synthesis": synthesis if synthesis_weight > 0 else None},
            own_settings={
                "synthesis_weight": float(synthesis_weight),
                "synthesis_where": synthesis_where,
                "synthesis_unit": synthesis_unit,
            },
            **kwargs,
        )
        self.synthesis_weight, self.synthesis_where = float(synthesis_weight), synthesis_where
        self.synthesis_unit = synthesis_unit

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
        pixels = unlabelled_pixels(batch["depth"], out.depths) if self.synthesis_where == "unlabelled" else None
        synthesis = self.synthesis(out, batch["extrinsics"], pixels)
        return {
            **terms,
            **{f"synthesis/{k}": v for k, v in synthesis.items()},
            "total": terms["total"] + self.synthesis_weight * self.synthesis_scale(batch) * synthesis["total"],
        }

    def synthesis_scale(self, batch: dict) -> Tensor | float:
        """What the weight is multiplied by: 1 (``synthesis_unit="scene"``), or the batch's mean scene interval."""
        if self.synthesis_unit == "scene":
            return 1.0
        if "scene_interval" not in batch:
            raise ValueError("synthesis_unit='interval' needs the batch's scene_interval (each dataset sample has it)")
        interval = batch["scene_interval"].to(batch["depth"].dtype).mean()
        if not interval > 0:
            raise ValueError(
                f"synthesis_unit='interval' needs positive depth intervals in the cam files of {batch.get('scene')}: "
                "give the weight in scene units (pseudo.synthesis.unit=scene)"
            )
        return interval
