"""Perceptual loss with VGG16 features (Johnson et al. 2016), defined in plain torch.

The weights come from a local file: a torchvision-format VGG16 state dict (keys
``features.<i>.weight`` / ``.bias``; the ImageNet ``vgg16-397923af.pth`` is one) or just its
``features`` part. Nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

# torchvision's VGG16 "D" configuration of ``features``: numbers are conv widths, "M" max-pools.
VGG16_CONFIG = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

MISSING_WEIGHTS_HELP = (
    "the perceptual loss (loss.weights.perceptual > 0) needs VGG16 ImageNet weights in a local file: "
    "save a torchvision VGG16 state dict (e.g. torchvision's vgg16-397923af.pth, which "
    "`torchvision.models.vgg16(weights='IMAGENET1K_V1').state_dict()` gives on a machine with internet) "
    "and set loss.vgg_weights=/path/to/it, or turn the term off with loss.weights.perceptual=0"
)


def vgg16_features(last_layer: int) -> nn.Sequential:
    """torchvision's ``vgg16().features[: last_layer + 1]``, with the same module indices."""
    layers: list[nn.Module] = []
    channels = 3
    for item in VGG16_CONFIG:
        if item == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(channels, item, 3, padding=1), nn.ReLU(inplace=False)]
            channels = item
    return nn.Sequential(*layers[: last_layer + 1])


class VGGPerceptual(nn.Module):
    """Frozen VGG16 feature extractor returning the activations after ``layers`` (default 3, 8, 15, 22)."""

    def __init__(self, weights: str | Path | None, layers: tuple[int, ...] = (3, 8, 15, 22)) -> None:
        super().__init__()
        if weights is None or not Path(weights).is_file():
            raise FileNotFoundError(f"{MISSING_WEIGHTS_HELP} (got {weights!r})")
        self.layers = tuple(sorted(layers))
        self.features = vgg16_features(self.layers[-1])
        state = torch.load(weights, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state)
        prefix = "features." if any(k.startswith("features.") for k in state) else ""
        wanted = {k: state[prefix + k] for k in self.features.state_dict() if prefix + k in state}
        missing = sorted(set(self.features.state_dict()) - set(wanted))
        if missing:
            raise ValueError(f"{weights}: not a torchvision VGG16 state dict, missing {missing[:4]}...")
        self.features.load_state_dict(wanted)
        self.features.requires_grad_(False).eval()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True) -> VGGPerceptual:
        return super().train(False)  # always frozen

    def forward(self, image: Tensor) -> list[Tensor]:
        x = (image - self.mean.to(image.dtype)) / self.std.to(image.dtype)
        outputs = []
        for index, layer in enumerate(self.features):
            x = layer(x)
            if index in self.layers:
                outputs.append(x)
        return outputs

    def distance(self, synthesized: Tensor, reference: Tensor, valid: Tensor) -> Tensor:
        """Mean L1 feature distance over the layers, with invalid pixels blacked out in both images."""
        mask = valid.unsqueeze(1).to(synthesized.dtype)
        feats_syn, feats_ref = self(synthesized * mask), self(reference * mask)
        fraction = mask.mean().clamp_min(1e-6)  # masked-out pixels add ~nothing: renormalise
        return sum((a - b).abs().mean() for a, b in zip(feats_syn, feats_ref, strict=True)) / fraction
