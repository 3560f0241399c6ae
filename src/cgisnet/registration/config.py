"""`RegistrationConfig`: how two prepared clouds are registered and scored."""

from __future__ import annotations

from dataclasses import dataclass, field

from cgisnet.io.bounds import MAX_COUNT, check_between, check_seed

FEATURES = ("fpfh", "network")
ESTIMATORS = ("ransac", "spectral")


@dataclass(frozen=True)
class RegistrationConfig:
    """One registration: keypoints, correspondences, a robust estimate, ICP, a score."""

    features: str = "fpfh"
    """Local features the correspondences come from: "fpfh" (geometry, `fpfh`) or "network"
    (the per-point features of the network that made the descriptor; CGiS-Net only)."""
    colour_weight: float = 500.0
    """FPFH matching in [fpfh, colour_weight · rgb] (colours in [0, 1]; FPFH blocks sum to
    100): > 0 lets the keypoints' colour tell apart shapes that look alike; 0 = shape only.
    500 was chosen on the demo's val split (docs/reranking.md)."""
    mutual: bool = True
    """Correspondences are mutual nearest neighbours (else every query keypoint's nearest)."""
    estimator: str = "ransac"
    """Robust estimate from the correspondences: "ransac" (3-point hypotheses, most inliers)
    or "spectral" (SpectralGV: the leading eigenvector of the pairwise length-consistency
    matrix picks the consistent set)."""
    voxel_m: float = 0.1
    """Grid of the keypoints (features, correspondences, ICP, score), metres."""
    normal_radius_m: float = 0.25
    """Neighbourhood of the normal estimate (PCA), metres."""
    fpfh_radius_m: float = 0.5
    """Neighbourhood of the FPFH histograms, metres."""
    match_points: int = 600
    """At most this many keypoints of each cloud are matched in feature space (an even
    subset in grid order): the matching costs their product."""
    icp_points: int = 500
    """At most this many query keypoints (an even subset) are paired in each ICP iteration;
    the score uses them all."""
    max_correspondences: int = 300
    """At most this many correspondences (the most similar mutual nearest neighbours)."""
    ransac_iterations: int = 1000
    """RANSAC hypotheses (evaluated together, vectorised)."""
    inlier_m: float = 0.2
    """A correspondence is an inlier within this distance after the estimate; also the
    length-consistency tolerance of the spectral matrix, metres."""
    icp_iterations: int = 15
    """Point-to-plane ICP iterations after the robust estimate (0 = none)."""
    icp_final_iterations: int = 3
    """Then this many steps with every query keypoint, pairs within `overlap_m`."""
    icp_max_m: float = 0.2
    """ICP pairs farther apart than this are ignored, metres."""
    overlap_m: float = 0.1
    """The score's overlap: query keypoints with a database keypoint this close after ICP."""
    colour_sigma: float = 0.0
    """> 0: the score is multiplied by exp(-mean squared colour difference / (2 σ²)) over the
    overlapping pairs (colours in [0, 1]); 0 = geometry only."""
    min_points: int = 30
    """A cloud with fewer keypoints than this gets no pose ("too few points")."""
    min_inliers: int = 6
    """A robust estimate with fewer inliers than this is no pose ("no consistent overlap")."""
    min_overlap: float = 0.05
    """A registration overlapping less than this fraction of the query is no pose."""
    seed: int = 0
    """RANSAC's random draws."""

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {list(FEATURES)}, got {self.features!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {list(ESTIMATORS)}, got {self.estimator!r}")
        for name in (
            "voxel_m",
            "normal_radius_m",
            "fpfh_radius_m",
            "inlier_m",
            "icp_max_m",
            "overlap_m",
        ):
            check_between(name, getattr(self, name), 1e-4, 100.0)
        check_between("colour_sigma", self.colour_sigma, 0.0, 100.0)
        check_between("colour_weight", self.colour_weight, 0.0, 1e4)
        check_between("max_correspondences", self.max_correspondences, 3, MAX_COUNT)
        check_between("match_points", self.match_points, 3, MAX_COUNT)
        check_between("icp_points", self.icp_points, 6, MAX_COUNT)
        check_between("ransac_iterations", self.ransac_iterations, 1, MAX_COUNT)
        check_between("icp_iterations", self.icp_iterations, 0, 10_000)
        check_between("icp_final_iterations", self.icp_final_iterations, 0, 10_000)
        check_between("min_points", self.min_points, 3, MAX_COUNT)
        check_between("min_inliers", self.min_inliers, 3, MAX_COUNT)
        check_between("min_overlap", self.min_overlap, 0.0, 1.0)
        check_seed("seed", self.seed)


DEFAULT_TRUSTED_SCORE = 21.0
"""The trusted-pose threshold (inlier correspondences) `cgisnet query` uses when none is given:
learnt on the demo's val split by `cgisnet evaluate --set rerank.k=10` (docs/reranking.md),
never on test."""


@dataclass(frozen=True)
class RerankConfig:
    """Geometric re-ranking of the top K retrievals and the pose of the query."""

    k: int = 0
    """Re-rank the descriptor's top `k` places (0 = no re-ranking)."""
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    """How a query is registered to each candidate and scored."""
    trusted_score: float | None = None
    """A pose is trusted when its registration score (inlier correspondences) reaches this. None: `cgisnet evaluate`
    learns it on `calibration_split` (the lowest score whose poses there reach
    `trusted_precision`); `cgisnet query` then uses `DEFAULT_TRUSTED_SCORE`."""
    trusted_precision: float = 0.95
    """The precision of trusted poses the learnt threshold aims at on the calibration split."""
    calibration_split: str = "val"
    """The split the trusted-pose threshold is learnt on (never the evaluated split)."""
    good_m: float = 0.5
    """A pose counts as right (for the threshold and the precision) when the place is right
    and the camera is within this many metres..."""
    good_deg: float = 10.0
    """... and this many degrees of the ground truth."""

    def __post_init__(self) -> None:
        check_between("k", self.k, 0, 10_000)
        if self.trusted_score is not None:
            check_between("trusted_score", self.trusted_score, 0.0, float(MAX_COUNT))
        check_between("trusted_precision", self.trusted_precision, 0.0, 1.0)
        check_between("good_m", self.good_m, 0.0, 1000.0)
        check_between("good_deg", self.good_deg, 0.0, 180.0)
        if not self.calibration_split:
            raise ValueError("calibration_split must name a split")
