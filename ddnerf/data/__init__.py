"""Datasets: readers, the procedural scene and room, camera rays and view partitions."""

from ddnerf.data.blender import load_blender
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
from ddnerf.data.procedural import generate_procedural
from ddnerf.data.rays import RayBatcher, camera_rays
from ddnerf.data.replica import load_replica
from ddnerf.data.room import generate_room, read_room_scene
from ddnerf.data.views import DatasetError, Views

__all__ = [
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
    "generate_room",
    "load_blender",
    "load_dataset",
    "load_replica",
    "partition_views",
    "prepare_scene",
    "read_room_scene",
    "select_views",
]
