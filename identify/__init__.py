"""System identification of the servo pendulum.

- ``collect`` runs the paper's identification experiment (LSVF-stabilised plant, band-limited
  white noise on the voltage, optionally a noisy, quantising sensor) in Rust; ``collect_wide``
  mixes it with random gains, larger excitation and uncontrolled falls to cover where an RL
  agent goes; :class:`Dataset` holds the result, or any logged rig data, and saves it as ``.npz``.
- :class:`ArxModel` fits least-squares ARX, held as a :class:`NarxModel` without hidden neurons.
- :class:`NarxModel` is the paper's NARX network trained by trainlm-faithful
  Levenberg-Marquardt, plus the linear+tansig structure and :meth:`NarxModel.refine` (LM on
  windowed free-run errors) for surrogates that survive free run; :func:`least_squares` is that
  LM for any residual function.
- :mod:`~servo_pendulum.identify.stability`: the spectral radius of a model's closed loop at
  upright, beside the plant's; :mod:`~servo_pendulum.identify.surrogate`: the candidates of
  ``servo-pendulum train``, their report and the choice.
- :mod:`~servo_pendulum.identify.metrics`: MSE, RMSE, fit percent, range-normalised RMSE.
- :mod:`~servo_pendulum.identify.compare`: a surrogate env and the true env rolled out side by
  side from the same starts, policy and excitation (``servo-pendulum compare`` and ``demo``; the
  rollouts in :mod:`.rollouts`, the numbers and reports in :mod:`.comparison`). It makes the envs
  when called, so importing this package never imports Gymnasium.

Presets and control design come from :mod:`servo_pendulum.plant` and :mod:`servo_pendulum.control`;
``identify`` depends on them, the envs depend on ``identify``, never the reverse.
"""

from . import metrics, rig_replay, stability
from .arx import ArxModel
from .calibrate import Calibration, calibrate
from .collection import IP02_ENCODER_QUANTIZATION, collect, collect_wide
from .dataset import FORMAT_VERSION, Dataset, DatasetFormatError, FallWarning
from .ensemble import load_model
from .fit import NarxEnsemble, fit
from .lm import LeastSquaresResult, least_squares
from .narx import ModelFormatError, NarxModel, NoValidationWarning, RedundantRegressorWarning
from .rig_fit import fit_rig

__all__ = [
    "ArxModel",
    "Calibration",
    "FORMAT_VERSION",
    "Dataset",
    "DatasetFormatError",
    "FallWarning",
    "IP02_ENCODER_QUANTIZATION",
    "LeastSquaresResult",
    "ModelFormatError",
    "NarxEnsemble",
    "NarxModel",
    "NoValidationWarning",
    "RedundantRegressorWarning",
    "calibrate",
    "collect",
    "collect_wide",
    "fit",
    "fit_rig",
    "least_squares",
    "load_model",
    "metrics",
    "rig_replay",
    "stability",
]

import sys as _sys

if "gymnasium" in _sys.modules:
    # A model unpickled in a worker process (AsyncVectorEnv, SB3's SubprocVecEnv with spawn) is often
    # the first servo_pendulum import there: register the env ids it is made with. Only when
    # Gymnasium is loaded already, so that identification alone never imports it.
    from servo_pendulum import envs as _envs  # noqa: F401
