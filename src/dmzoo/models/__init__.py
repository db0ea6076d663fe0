"""The dmzoo model zoo: DM-LRN, LRN and LRN + mask with EfficientNet-B0..B4 encoders."""
from dmzoo.models.base import DepthCompletionModel
from dmzoo.models.dm_lrn import DMLRN, VARIANTS, DepthHead  # importing it registers the builders
from dmzoo.models.encoder import AUTHORS_TAPS, ENCODER_CHANNELS, ENCODER_STRIDES, EfficientNetEncoder, InputStem
from dmzoo.models.lrn import CRP, FUSE, LRNDecoder, LRNHead
from dmzoo.models.modulation import SPADE, DecoderModulation, MaskEncoder, MaskProjection, SPADEBlock
from dmzoo.models.registry import create_model, list_models, register_model

__all__ = ["CRP", "DMLRN", "ENCODER_CHANNELS", "ENCODER_STRIDES", "FUSE", "SPADE", "VARIANTS",
           "DecoderModulation", "DepthCompletionModel", "DepthHead", "EfficientNetEncoder",
           "LRNDecoder", "LRNHead", "MaskEncoder", "MaskProjection", "SPADEBlock", "create_model",
           "list_models", "register_model"]
