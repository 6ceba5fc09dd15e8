"""beefilter: per-cell brood maps of a honeybee comb from robot scans (Janota et al.)."""
from .observations import Observations
from .params import Gates, ModelParams, load_params, save_params
from .replay import ReplayResult, daily_counts, replay
from .states import CLASS_NAMES, NUM_CLASSES, NUM_STATES, STATE_NAMES

__all__ = ["Observations", "Gates", "ModelParams", "load_params", "save_params", "ReplayResult",
           "daily_counts", "replay", "CLASS_NAMES", "NUM_CLASSES", "NUM_STATES", "STATE_NAMES"]
__version__ = "0.1.0"
