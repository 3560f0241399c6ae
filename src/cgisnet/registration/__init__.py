"""Pairwise registration of keyframe clouds (numpy / scipy only): what re-ranking and the pose of a
query are made of.

`config` (`RegistrationConfig`), `cloud` (`RegCloud`: a cloud prepared once — keypoints on a
voxel grid with normals, colours and local features; what a database stores per entry),
`fpfh` (normals and FPFH features), `estimate` (correspondences, Kabsch, RANSAC, spectral
verification), `icp` (point-to-plane ICP), `register` (`register`: correspondences → robust
estimate → ICP → score, or "no pose" with a reason), `pose` (rigid-transform errors), `store`
(prepared clouds in one `.npz`). It imports only `io`, `geometry`, numpy and scipy.
"""
