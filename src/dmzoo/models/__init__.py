"""The dmzoo model zoo: DM-LRN, LRN and LRN + mask with EfficientNet-B0..B4 encoders, PromptDA, and the paper's comparison models."""
from dmzoo.deprecation import renamed
from dmzoo.models.base import DepthCompletionNet
from dmzoo.models.dm_lrn import BUILDS, DMLRN, VARIANTS, DepthHead  # importing it registers the builders
from dmzoo.models.hub import HUB_TAGS, ForeignDepthNet, HubTag, register_hub_tag
from dmzoo.models.prompt_da import PromptDA  # registers prompt_da_vits/vitl (transformers loads when built)
from dmzoo.models.comparison import ComparisonNet  # registers the paper's comparison models
from dmzoo.models.encoder import (AUTHORS_TAPS, ENCODER_CHANNELS, ENCODER_STRIDES,
                                  EfficientNetEncoder, InputStem)
from dmzoo.models.lrn import CRP, FUSE, LRNDecoder, LRNHead
from dmzoo.models.modulation import SPADE, DecoderModulation, MaskEncoder, MaskProjection, SPADEBlock
from dmzoo.models.pretrained import DRIVE_TAGS, PRETRAINED, DriveTag, PretrainedTag
from dmzoo.models.registry import create_model, list_models, pretrained_info, register_model
from dmzoo.models.weights import ModelWeights, load_weights, read_model_weights

__all__ = ["AUTHORS_TAPS", "BUILDS", "CRP", "ComparisonNet", "DMLRN", "DRIVE_TAGS", "DriveTag", "ENCODER_CHANNELS",
           "ENCODER_STRIDES", "FUSE", "ForeignDepthNet", "HUB_TAGS", "HubTag", "PRETRAINED", "PromptDA", "register_hub_tag", "SPADE", "VARIANTS", "InputStem", "ModelWeights", "PretrainedTag",
           "DecoderModulation", "DepthCompletionNet", "DepthHead", "EfficientNetEncoder",
           "LRNDecoder", "LRNHead", "MaskEncoder", "MaskProjection", "SPADEBlock", "create_model",
           "list_models", "load_weights", "pretrained_info", "read_model_weights", "register_model"]


# The old name, still importable with a DeprecationWarning.
__getattr__ = renamed(__name__, globals(), {"DepthCompletionModel": "DepthCompletionNet"})
