"""A procedural indoor world written in ScanNet v2's on-disk layout.

Rooms of several types are furnished from ScanNet's classes, scanned along hand-held trajectories
(rendered colour + depth, poses), meshed and annotated, then written through `cgisnet.scannet`'s
writers, so the same readers load real ScanNet and this world.
"""

from cgisnet.synth.config import SynthConfig
from cgisnet.synth.world import generate_world, plan_world

__all__ = ["SynthConfig", "generate_world", "plan_world"]
