"""GPDM with a latent space shared by poses and image features (Sec. 3.1-3.2 of the paper).

After GPyTorch's split: ``kernels`` (covariance functions), ``objective`` (the negative log
posterior), ``model`` (the fitted ``GPDM`` and its fast ``GPDMPredictor``), ``train``
(``GPDMConfig``, ``fit_gpdm``: PCA initialization and L-BFGS MAP learning). The model file
format is tools/io/gpdm_file.py.
"""

from hulltrack.motion.gpdm.model import GPDM, GPDMPredictor
from hulltrack.motion.gpdm.train import GPDMConfig, fit_gpdm

__all__ = ["GPDM", "GPDMConfig", "GPDMPredictor", "fit_gpdm"]
