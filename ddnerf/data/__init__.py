"""Datasets: readers, the procedural scene, room and apartments, camera rays and view partitions."""

from ddnerf.data.config import DatasetConfig
from ddnerf.data.load import (
    DATASETS,
    BlenderConfig,
    EyefulConfig,
    LLFFConfig,
    NerfstudioConfig,
    ProceduralConfig,
    ReplicaConfig,
    RoomConfig,
    evenly_spaced,
    load_dataset,
    prepare_scene,
)
from ddnerf.data.partition import PARTITIONS, partition_views, select_views
from ddnerf.data.rays import RayBatcher, camera_rays
from ddnerf.data.readers.blender import load_blender
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.scenes.apartment import ApartmentSettings, generate_apartment
from ddnerf.data.scenes.procedural import generate_procedural
from ddnerf.data.scenes.room import generate_room, read_room_scene
from ddnerf.data.views import DatasetError, Views

__all__ = [
    "ApartmentSettings",
    "DATASETS",
    "PARTITIONS",
    "BlenderConfig",
    "DatasetConfig",
    "EyefulConfig",
    "LLFFConfig",
    "NerfstudioConfig",
    "ProceduralConfig",
    "ReplicaConfig",
    "RoomConfig",
    "DatasetError",
    "RayBatcher",
    "Views",
    "camera_rays",
    "evenly_spaced",
    "generate_procedural",
    "generate_apartment",
    "generate_room",
    "load_blender",
    "load_dataset",
    "load_replica",
    "partition_views",
    "prepare_scene",
    "read_room_scene",
    "select_views",
]
