"""Parameter identification (paper §"Parameter identification"): pure prediction-error fits."""

from prosumer_daemon.identification.pem import FitResult, fit_scalar_affine, k_step_errors
from prosumer_daemon.identification.thermal import identify_room, identify_tank

__all__ = ["FitResult", "fit_scalar_affine", "identify_room", "identify_tank", "k_step_errors"]
