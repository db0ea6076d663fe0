"""Models of other projects in the zoo: the base class of their wrappers and their hub tags.

A foreign model is one file in ``dmzoo/models/``, imported by ``dmzoo/models/__init__.py``:

1. a :class:`ForeignDepthNet` subclass whose ``forward_normalized`` turns dmzoo's inputs (RGB
   ImageNet-normalised, depth in metres with 0 = missing) into the network's own and its output
   back into log metres at the input's size, and whose ``parameter_groups`` split encoder and head;
2. builders registered with :func:`~dmzoo.models.registry.register_model`;
3. its published checkpoints registered with :func:`register_hub_tag`.

Its library is an optional extra of dmzoo, imported only when the model is built
(:meth:`ForeignDepthNet.require`). ``prompt_da.py`` (Prompt Depth Anything, through Hugging Face
transformers) is the first; OMNI-DC (pure PyTorch, BSD-3, weights on the Hugging Face hub) would
be the next, as ``omni_dc.py`` with tags such as ``omni_dc.hf``.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from dmzoo.models.base import DepthCompletionNet

__all__ = ["HUB_TAGS", "ForeignDepthNet", "HubTag", "register_hub_tag"]


@dataclass(frozen=True)
class HubTag:
    """One published checkpoint of a foreign model: ``<model>.<tag>`` loads ``repo_id`` from its hub."""

    model: str
    tag: str
    repo_id: str
    licence: str
    trained_on: str

    @property
    def name(self) -> str:
        return f"{self.model}.{self.tag}"

    @property
    def url(self) -> str:
        return f"https://huggingface.co/{self.repo_id}"


#: ``<model>.<tag>`` -> its hub checkpoint; ``list_models(pretrained=True)`` lists them with the
#: authors' tags, and ``create_model(name, pretrained=True)`` passes ``repo_id`` to the builder.
HUB_TAGS: dict[str, HubTag] = {}


def register_hub_tag(tag: HubTag) -> HubTag:
    """Add ``tag`` to :data:`HUB_TAGS`; a name registered twice is an error."""
    if tag.name in HUB_TAGS:
        raise ValueError(f"pretrained tag {tag.name!r} is already registered")
    HUB_TAGS[tag.name] = tag
    return tag


class ForeignDepthNet(DepthCompletionNet):
    """Base class of a wrapper around another project's network.

    The base class checks the inputs and ImageNet-normalises RGB as for every zoo model; depth
    reaches :meth:`forward_normalized` in metres (0 = missing), not standardised, since foreign
    networks take metric depth. Class attributes name the model for tables and error messages.
    """

    #: The model family, as the model table shows it.
    family: str = ""
    #: The pip extra that installs the network's library (``pip install 'dmzoo[<extra>]'``).
    extra: str = ""
    #: Licence of the code that computes the network, as the model table shows it.
    code_licence: str = ""
    #: Licence of its published weights, as the model table shows it (each tag states its own).
    weights_licence: str = ""

    def normalize(self, rgb, depth, mask):
        """ImageNet-normalise RGB; keep depth in metres where the mask is set, 0 elsewhere."""
        rgb = (rgb - self.rgb_mean.to(rgb.dtype)) / self.rgb_std.to(rgb.dtype)
        return rgb, depth * (mask > 0).to(depth.dtype)

    @classmethod
    def require(cls, module: str) -> ModuleType:
        """Import ``module`` or raise ``ImportError`` naming the extra that installs it."""
        try:
            return importlib.import_module(module)
        except ImportError as error:
            raise ImportError(f"{cls.family or cls.__name__} needs {module.split('.')[0]}: "
                              f"pip install 'dmzoo[{cls.extra}]'") from error
