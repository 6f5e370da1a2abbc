"""The method of Mehr, Horowitz & Dragan (CDC 2016): online constraint inference with
moving-window kernel PCA, a learned pre-image, and confidence-weighted blending.

Pure numpy/scipy; knows nothing of robots, browsers or files.
"""
from .assistant import ConstraintAssistant, OracleAssistant, StepResult
from .config import CONFIDENCES, AssistConfig
from .kernels import Kernel
from .kpca import MovingWindowKPCA
from .preimage import PreImage, choose_components, fit_preimage, fit_preimages
from .variants import DESCRIPTIONS, VARIANTS

__all__ = ["AssistConfig", "ConstraintAssistant", "OracleAssistant", "StepResult", "VARIANTS",
           "DESCRIPTIONS", "CONFIDENCES", "Kernel", "MovingWindowKPCA", "PreImage",
           "fit_preimage", "fit_preimages", "choose_components"]
