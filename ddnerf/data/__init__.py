"""Datasets: the readers' registry (``registry``), the readers (``readers/``: one module per
format on disk, each with its schema; ``ros/``: robots' bags), the generated scenes
(``scenes/``: procedural, room, apartments), and the camera and ray core (views, rays,
partitions, frame streams)."""

from ddnerf.data.config import DatasetConfig
from ddnerf.data.partition import PARTITIONS, partition_views, select_views
from ddnerf.data.rays import RayBatcher, camera_rays
from ddnerf.data.readers.blender import BlenderConfig, load_blender
from ddnerf.data.readers.eyeful import EyefulConfig
from ddnerf.data.readers.llff import LLFFConfig
from ddnerf.data.readers.nerfstudio import NerfstudioConfig
from ddnerf.data.readers.replica import ReplicaConfig, load_replica
from ddnerf.data.registry import (
    DATASETS,
    DatasetKind,
    evenly_spaced,
    load_dataset,
    prepare_scene,
)
from ddnerf.data.ros.bag import RosbagConfig
from ddnerf.data.scenes.apartment import ApartmentConfig, apartment_root, generate_apartment
from ddnerf.data.scenes.procedural import ProceduralConfig, generate_procedural, procedural_root
from ddnerf.data.scenes.room import RoomConfig, generate_room, read_room_scene, room_root
from ddnerf.data.views import DatasetError, Views

__all__ = [
    "ApartmentConfig",
    "DATASETS",
    "PARTITIONS",
    "BlenderConfig",
    "DatasetConfig",
    "DatasetKind",
    "EyefulConfig",
    "LLFFConfig",
    "NerfstudioConfig",
    "ProceduralConfig",
    "ReplicaConfig",
    "RoomConfig",
    "RosbagConfig",
    "DatasetError",
    "RayBatcher",
    "Views",
    "apartment_root",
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
    "procedural_root",
    "read_room_scene",
    "room_root",
    "select_views",
]
