"""dbnlab.features: raw navigation logs -> features -> discrete variables, and the model structure.

- :mod:`~dbnlab.features.variables`: the 19 observed navigation variables, their four sets and
  the two hidden variables (one source of truth);
- :mod:`~dbnlab.features.extract`: sliding-window features from a raw log;
- :mod:`~dbnlab.features.discretise`: k-means / level / fixed discretisers, saved as JSON;
- :mod:`~dbnlab.features.structure`: the DBN structure variants as data, the model builder and
  table sizes;
- :mod:`~dbnlab.features.dataset`: the dataset builder, data card and the online path.
"""

from dbnlab.features.dataset import (
    Dataset,
    OnlineObserver,
    build_dataset,
    online_observations,
    read_dataset,
)
from dbnlab.features.discretise import Discretiser, Discretisers
from dbnlab.features.extract import WINDOW, compute_features
from dbnlab.features.structure import DEFAULT_VARIANT, VARIANTS, memory_comparison, navigation_model

__all__ = [
    "DEFAULT_VARIANT",
    "VARIANTS",
    "WINDOW",
    "Dataset",
    "Discretiser",
    "Discretisers",
    "OnlineObserver",
    "build_dataset",
    "compute_features",
    "memory_comparison",
    "navigation_model",
    "online_observations",
    "read_dataset",
]
