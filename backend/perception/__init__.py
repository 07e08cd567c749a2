"""Perception: point clouds -> elevation map -> terrain metrics, stairs; the simulated LIDAR's math.

Pure data processing (numpy, scipy, the file readers): no MuJoCo, no Zenoh.
The simulator passes its ray cast (``mj_multiRay`` on a ray-only mesh) to
:mod:`lidar`; :mod:`mujoco_terrain` gives it the heightfield and mesh data.

| module | block |
|---|---|
| ``readers`` | file formats -> raw float64 points, ``TerrainError`` |
| ``cloud`` | units, noise, outliers, levelling, recentring, crop -> ``Cloud`` |
| ``elevation`` | ``ElevationMap``: binning, despiking, hole filling, fusion of new points |
| ``mapping`` | ``TerrainMapper``: scans fused into the map as the robot walks |
| ``metrics`` | slope, step height, roughness, traversability; ``terrain_ahead`` |
| ``stairs`` | stair count, rise and run |
| ``mujoco_terrain`` | heightfield data (normalised, MuJoCo's layout) and a triangle mesh |
| ``lidar`` | LMS111-class scanner on a spindle: beams, noise, dropouts |
| ``raycast`` | numpy ray casters: heightfield, box, plane |
| ``writers`` | point-cloud files of every format |
| ``samples`` | the bundled sample terrains (truth heightfields, scanned) |
| ``report`` | the ``hexapod terrain`` figures and PNG |
"""

from backend.perception.cloud import Cloud, CloudConfig, load_cloud, load_cloud_bytes
from backend.perception.elevation import (
    Binning,
    ElevationMap,
    MapConfig,
    build_elevation_map,
    empty_map,
    fuse_points,
)
from backend.perception.lidar import LidarConfig, LidarScan, RayCast, simulate_scan, simulate_sweep
from backend.perception.mapping import TerrainMapper
from backend.perception.metrics import MetricsConfig, TerrainMetrics, TerrainSummary, terrain_ahead, terrain_metrics
from backend.perception.mujoco_terrain import HeightfieldData, UnknownFill, heightfield_data, terrain_mesh
from backend.perception.readers import MAX_POINTS, TerrainError
from backend.perception.stairs import StairConfig, Stairs, detect_stairs

__all__ = [
    "MAX_POINTS",
    "Binning",
    "Cloud",
    "CloudConfig",
    "ElevationMap",
    "HeightfieldData",
    "LidarConfig",
    "LidarScan",
    "MapConfig",
    "MetricsConfig",
    "RayCast",
    "StairConfig",
    "Stairs",
    "TerrainError",
    "TerrainMapper",
    "TerrainMetrics",
    "TerrainSummary",
    "UnknownFill",
    "build_elevation_map",
    "detect_stairs",
    "empty_map",
    "fuse_points",
    "heightfield_data",
    "load_cloud",
    "load_cloud_bytes",
    "simulate_scan",
    "simulate_sweep",
    "terrain_ahead",
    "terrain_mesh",
    "terrain_metrics",
]
