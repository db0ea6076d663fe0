"""dmzoo: DM-LRN depth completion (Senushkin et al., CVPR 2021) as a PyTorch Lightning zoo."""
from dmzoo.callbacks import BatchNormSchedule, ValidationImagePanels
from dmzoo.inference import complete, predict_folder
from dmzoo.models import create_model, list_models, register_model
from dmzoo.module import DepthCompletionModule

__version__ = "0.1.0"
__all__ = ["BatchNormSchedule", "DepthCompletionModule", "ValidationImagePanels", "complete",
           "create_model", "list_models", "predict_folder", "register_model"]
