"""Methods behind the describer contract (`cgisnet.retrieval.describer`), other than CGiS-Net.

- `random_descriptor.RandomDescriptor` — a seeded unit vector per keyframe: chance level.
- `histogram.HistogramDescriptor` — colour + geometry histograms: the no-learning reference.
"""

from cgisnet.baselines.histogram import HistogramConfig, HistogramDescriptor
from cgisnet.baselines.random_descriptor import RandomConfig, RandomDescriptor

__all__ = ["HistogramConfig", "HistogramDescriptor", "RandomConfig", "RandomDescriptor"]
