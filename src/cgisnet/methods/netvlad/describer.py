"""NetVLAD on images behind the describer contract, and its checkpoint.

`ImageNetVLADDescriber` puts a trained `ImageNetVLADNet` behind the describer contract
(reads = "images"); `image_netvlad_checkpoint_fields` is what a checkpoint of `cgisnet
train-netvlad` holds (`kind` = `IMAGE_NETVLAD_KIND`, the whole trunk included, so no package
needs to be installed to describe with a trained model) and `image_netvlad_describer(state, path,
device)` rebuilds the describer from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cgisnet.io.config import config_from_dict
from cgisnet.io.errors import ConfigError, FormatError
from cgisnet.methods.netvlad.network import ImageNetVLADConfig, ImageNetVLADNet
from cgisnet.methods.netvlad.vgg16 import prepare_images
from cgisnet.models.checkpoint import config_dict, load_weights
from cgisnet.models.inference import batched_descriptors

IMAGE_NETVLAD_KIND = "cgisnet.image_netvlad/1"
"""The `kind` of a checkpoint of the image NetVLAD baseline (`cgisnet train-netvlad`)."""


class ImageNetVLADDescriber:
    """A trained `ImageNetVLADNet` behind the describer contract: RGB images → unit descriptors.

    Each image is squashed to `image_size`² on its own (`methods.netvlad.vgg16.prepare_images`) and the
    network runs in eval mode without gradients, `batch_size` images at a time, so a descriptor
    does not depend on its batch-mates beyond float rounding.
    """

    reads = "images"

    def __init__(
        self,
        net: ImageNetVLADNet,
        name: str,
        training: dict[str, Any] | None = None,
        batch_size: int = 16,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.net, self.name, self.batch_size = net, name, batch_size
        self.training = dict(training or {})

    @property
    def dim(self) -> int:
        return self.net.dim

    def describe(
        self, images: Sequence[np.ndarray], keys: Sequence[str] | None = None
    ) -> np.ndarray:
        device = next(self.net.head.parameters()).device

        def part(items: slice) -> torch.Tensor:
            return self.net(prepare_images(images[items], self.net.cfg.image_size, device))

        return batched_descriptors(self.net, len(images), self.batch_size, self.dim, part)

    def provenance(self) -> str:
        """One line on how this network was obtained (the report prints it under Table I)."""
        t, src = self.training, self.net.trunk_source
        if not t:
            return "untrained (cluster-initialised or random head): not a trained baseline"
        trunk = (
            f"VGG16-HED weights of {src.get('package', '?')} {src.get('version', '')} "
            f"({src.get('licence', '?')} licence; an edge-detection fine-tune of ImageNet VGG16)"
            if self.net.cfg.trunk_weights == "hed"
            else "a randomly initialised VGG16"
        )
        frozen = (
            "frozen trunk"
            if t.get("trunk_trained_from") is None
            else f"trunk trained from {t.get('trunk_trained_from')}"
        )
        dataset = Path(str(t.get("dataset", "?"))).name
        epochs = t.get("epochs_trained")
        return (
            f"trained here on {dataset}/{t.get('split', '?')} images "
            f"({epochs if epochs is not None else '?'} of {t.get('epochs_planned', '?')} epochs, "
            f"checkpoint picked by {t.get('val_split', 'val')} Recall@1 or the last epoch), "
            f"{frozen}, from {trunk}"
        )

    def settings(self) -> dict[str, Any]:
        """The main settings, as the report lists them."""
        cfg, t = self.net.cfg, self.training
        loss = (t.get("loss") or {}).get("kind", "?")
        return {
            "image": f"{cfg.image_size}x{cfg.image_size} squashed",
            "K": cfg.num_clusters,
            "dim": self.dim,
            "loss": loss,
            "lr": (t.get("optimiser") or {}).get("lr", "?"),
            "tuples_per_step": t.get("tuples_per_step", "?"),
        }

    def config(self) -> dict[str, Any]:
        return {
            "method": self.name,
            "provenance": self.provenance(),
            "settings": self.settings(),
            "model_config": config_dict(self.net.cfg),
            "descriptor_dim": self.dim,
            "input": f"RGB squashed to {self.net.cfg.image_size}x{self.net.cfg.image_size} "
            "(PIL bilinear), BGR minus the Caffe mean",
            "trunk_source": self.net.trunk_source,
            "training": self.training,
        }


def image_netvlad_checkpoint_fields(
    net: ImageNetVLADNet, name: str, training: dict[str, Any]
) -> dict[str, Any]:
    """What a checkpoint needs to rebuild the describer alone (the whole trunk travels with it:
    no package needs to be installed to describe with a trained model)."""
    return {
        "kind": IMAGE_NETVLAD_KIND,
        "method": name,
        "model_config": config_dict(net.cfg),
        "trunk": net.trunk.state_dict(),
        "head": net.head.state_dict(),
        "trunk_source": net.trunk_source,
        "training": training,
    }


def image_netvlad_describer(
    state: dict[str, Any], path: str | Path, device: str | torch.device = "cpu"
) -> ImageNetVLADDescriber:
    """The describer of an image-NetVLAD checkpoint (read by `load_checkpoint`), in eval mode on
    `device`; a missing or ill-typed field is a FormatError naming the file and the field."""
    if state.get("kind") != IMAGE_NETVLAD_KIND:
        raise FormatError(path, "kind", repr(IMAGE_NETVLAD_KIND), repr(state.get("kind")))
    kinds = {
        "method": str,
        "model_config": dict,
        "trunk": dict,
        "head": dict,
        "trunk_source": dict,
        "training": dict,
    }
    for field, kind in kinds.items():
        value = state.get(field)
        if not isinstance(value, kind):
            found = "missing" if field not in state else type(value).__name__
            raise FormatError(path, field, f"a {kind.__name__} (image NetVLAD checkpoint)", found)
    try:
        cfg = config_from_dict(ImageNetVLADConfig, state["model_config"], "model_config")
    except ConfigError as exc:
        raise FormatError(path, "model_config", "an ImageNetVLADConfig", str(exc)) from exc
    net = ImageNetVLADNet(cfg, load_weights=False)  # every weight comes from the checkpoint
    for field, module in (("trunk", net.trunk), ("head", net.head)):
        load_weights(module, state[field], path, field, "weights matching model_config")
    net.trunk_source = dict(state["trunk_source"])
    training = {**state["training"], "epochs_trained": state.get("epoch")}
    return ImageNetVLADDescriber(net.to(device).eval(), state["method"], training)


def default_name(cfg: ImageNetVLADConfig, loss: str) -> str:
    """E.g. "NetVLAD (VGG16-HED, 256-d, lazy quadruplet)", "NetVLAD (VGG16-HED trained from
    conv5_1, 32768-d, triplet)", "NetVLAD (VGG16 from scratch, …)" (random init, all trained),
    "NetVLAD (VGG16 random, frozen, …)"."""
    start = cfg.trunk_trainable_from
    if cfg.trunk_weights == "hed":
        trunk = "VGG16-HED" if start is None else f"VGG16-HED trained from {start}"
    elif start == "conv1_1":
        trunk = "VGG16 from scratch"
    else:
        trunk = "VGG16 random, frozen" if start is None else f"VGG16 random, trained from {start}"
    return f"NetVLAD ({trunk}, {cfg.dim}-d, {loss.replace('_', ' ')})"
