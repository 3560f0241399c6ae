"""The registration keypoints of a place database's entries, stored beside its index.

`registration.npz` in the database folder (`registration.store`) holds every entry's prepared
cloud (keypoints, normals, colours, FPFH and, for CGiS-Net, the network's per-point features),
so a query registers against them without reading a cloud. A database saved before re-ranking
has none: `entry_clouds` then prepares them from the entries' cloud files (and says so), and
`upgrade_database` (`cgisnet upgrade-database`) stores them once.
"""

from __future__ import annotations

import logging
from pathlib import Path

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.hashing import stable_hash
from cgisnet.registration.cloud import RegCloud, prepare_clouds
from cgisnet.registration.config import RegistrationConfig
from cgisnet.registration.store import load_clouds, save_clouds
from cgisnet.retrieval.database import PlaceDatabase

log = logging.getLogger(__name__)

REGISTRATION_FILE = "registration.npz"
PREPARED_FIELDS = ("voxel_m", "normal_radius_m", "fpfh_radius_m")
"""The settings the stored keypoints depend on (the rest apply at registration)."""


def store_info(cfg: RegistrationConfig, describer, network: bool) -> dict:
    """What stored keypoints were made with (compared before they are used)."""
    info: dict = {"prepared": {k: getattr(cfg, k) for k in PREPARED_FIELDS}, "network": None}
    if network:
        info["network"] = {"method": describer.name, "config": stable_hash(describer.config())}
    return info


def entry_keys(database: PlaceDatabase) -> list[str]:
    return [str(database.metadata(i).get("key", i)) for i in range(len(database))]


def has_point_features(describer) -> bool:
    return hasattr(describer, "describe_points")


def compute_entry_clouds(
    database: PlaceDatabase, cfg: RegistrationConfig, describer, batch_size: int = 16
) -> list[RegCloud]:
    """Every entry's prepared cloud, from the cloud file its metadata names (with the network's
    per-point features when the describer gives them)."""
    out: list[RegCloud] = []
    network = has_point_features(describer)
    for start in range(0, len(database), batch_size):
        clouds, keys = [], []
        for i in range(start, min(start + batch_size, len(database))):
            meta = database.metadata(i)
            path = meta.get("cloud")
            if not isinstance(path, str):
                raise InputError(
                    f"database entry {i} records no cloud file: it cannot be re-ranked"
                )
            if not Path(path).is_file():
                raise MissingInputError(f"database entry {i}: cloud {path} does not exist")
            clouds.append(read_cloud_ply(path))
            keys.append(str(meta.get("key", i)))
        points = describer.describe_points(clouds, keys)[1] if network else None
        out += prepare_clouds(clouds, cfg, points)
    return out


def entry_clouds(
    folder: str | Path, database: PlaceDatabase, cfg: RegistrationConfig, describer
) -> tuple[list[RegCloud], str]:
    """(every entry's prepared cloud, "stored" or "computed"): the stored ones when they match
    the database and these settings, else prepared now with a warning saying how to store them."""
    path = Path(folder) / REGISTRATION_FILE
    want = store_info(cfg, describer, cfg.features == "network")
    if path.is_file():
        try:
            keys, clouds, info = load_clouds(path)
        except FormatError as exc:
            log.warning("%s; preparing the entries again", exc)
        else:
            network_ok = want["network"] is None or info.get("network") == want["network"]
            if (
                keys == entry_keys(database)
                and info.get("prepared") == want["prepared"]
                and network_ok
            ):
                return clouds, "stored"
            log.warning(
                "%s was made for other entries or settings; preparing the %d entries again "
                "(`cgisnet upgrade-database --database %s --method ...` stores them)",
                path,
                len(database),
                folder,
            )
    else:
        log.warning(
            "the database %s was saved before re-ranking (no %s): preparing its %d entries from "
            "their clouds now; `cgisnet upgrade-database --database %s --method ...` stores "
            "them once",
            folder,
            REGISTRATION_FILE,
            len(database),
            folder,
        )
    return compute_entry_clouds(database, cfg, describer), "computed"


def upgrade_database(
    folder: str | Path, database: PlaceDatabase, cfg: RegistrationConfig, describer
) -> Path:
    """Prepare and store every entry's registration keypoints in the database folder (the
    network's per-point features too when the describer gives them); returns the file."""
    clouds = compute_entry_clouds(database, cfg, describer)
    path = Path(folder) / REGISTRATION_FILE
    info = store_info(cfg, describer, has_point_features(describer))
    save_clouds(path, entry_keys(database), clouds, info)
    log.info("stored the registration keypoints of %d entries in %s", len(clouds), path)
    return path
