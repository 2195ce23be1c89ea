"""System identification of the servo pendulum: closed-loop data and its file format.

``collect`` runs the paper's identification experiment (LSVF-stabilised plant, band-limited white
noise on the voltage) in Rust; :class:`Dataset` holds the result, or any logged rig data, and
saves it as ``.npz``. The NARX identifier builds on these.
"""

from .collection import collect
from .dataset import FORMAT_VERSION, Dataset, DatasetFormatError, FallWarning

__all__ = ["FORMAT_VERSION", "Dataset", "DatasetFormatError", "FallWarning", "collect"]
