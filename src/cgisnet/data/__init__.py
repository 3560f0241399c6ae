"""What the networks read: the input pipeline, packed KPConv batches and their collate, the stage-1
cloud dataset, the stage-2 keyframe inputs and the tuple sampler."""

from cgisnet.data.batch import Collate, KPConvBatch, collate_clouds
from cgisnet.data.inputs import InputConfig, InputPipeline, Sample

__all__ = ["Collate", "InputConfig", "InputPipeline", "KPConvBatch", "Sample", "collate_clouds"]
