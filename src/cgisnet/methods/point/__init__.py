"""What the point-cloud baselines (PointNetVLAD, MinkLoc3D, Indoor DH3D) share: their config
sections (`config`), their spec and registry entry (`spec.PointMethod`), the describe loop and
checkpoint fields (`describer`) and the one training task (`task`)."""
