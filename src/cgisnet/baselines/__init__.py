"""Methods behind the describer contract (`cgisnet.retrieval.describer`), other than CGiS-Net.

- `random_descriptor.RandomDescriptor` — a seeded unit vector per keyframe: chance level.
- `histogram.HistogramDescriptor` — colour + geometry histograms: the no-learning reference.
- `sift_bow.SiftBowDescriptor` — SIFT + BoW on the keyframe image (a k-means vocabulary and idf
  learnt on train images, tf-idf; `cgisnet train-bow`). The learned baselines' networks are in
  `cgisnet.models` (docs/baselines.md).
"""

from cgisnet.baselines.histogram import HistogramConfig, HistogramDescriptor
from cgisnet.baselines.random_descriptor import RandomConfig, RandomDescriptor

__all__ = ["HistogramConfig", "HistogramDescriptor", "RandomConfig", "RandomDescriptor"]
