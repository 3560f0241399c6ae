"""Methods behind the describer contract, other than CGiS-Net itself.

- `describer` — the `Describer` protocol every method implements and `load_describer(spec)`,
  which turns a `--method` ("random", "histogram" or a stage-2 checkpoint path) into one.
- `random_descriptor.RandomDescriptor` — a seeded unit vector per keyframe: chance level.
- `histogram.HistogramDescriptor` — colour + geometry histograms: the no-learning reference.
"""

from cgisnet.baselines.describer import Describer, load_describer
from cgisnet.baselines.histogram import HistogramConfig, HistogramDescriptor
from cgisnet.baselines.random_descriptor import RandomConfig, RandomDescriptor

__all__ = [
    "Describer",
    "HistogramConfig",
    "HistogramDescriptor",
    "RandomConfig",
    "RandomDescriptor",
    "load_describer",
]
