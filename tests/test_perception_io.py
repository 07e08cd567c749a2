"""Point-cloud loading: every format round trips, units, levelling, and every bad input is refused."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest

from backend.perception import CloudConfig, TerrainError, build_elevation_map, load_cloud, load_cloud_bytes
from backend.perception.cloud import rotation_to_z
from backend.perception.readers import US_SURVEY_FOOT_M, las_units_m, read_points, text_prefix_problem
from backend.perception.writers import cloud_bytes

FORMATS = [
    ("a.ply", {"ply_encoding": "binary"}),
    ("a.ply", {"ply_encoding": "ascii"}),
    ("a.pcd", {"pcd_encoding": "ascii"}),
    ("a.pcd", {"pcd_encoding": "binary"}),
    ("a.pcd", {"pcd_encoding": "binary_compressed"}),
    ("a.las", {}),
    ("a.laz", {}),
    ("a.npy", {}),
    ("a.xyz", {}),
    ("a.csv", {}),
    ("a.txt", {}),
]
RAW = CloudConfig(level=False, recentre=False, drop_outliers=False)


@pytest.fixture
def ground_cloud(rng) -> np.ndarray:
    """4000 points on a 2 m x 1.5 m patch: flat ground and a 0.2 m box, small noise."""
    xy = rng.uniform([-1.0, -0.75], [1.0, 0.75], (4000, 2))
    z = np.where((np.abs(xy[:, 0] - 0.5) < 0.2) & (np.abs(xy[:, 1]) < 0.2), 0.2, 0.0) + rng.normal(0, 0.002, 4000)
    return np.column_stack([xy, z])


@pytest.mark.parametrize(("filename", "options"), FORMATS, ids=[f"{f}-{'-'.join(o.values())}" for f, o in FORMATS])
def test_perception_io_round_trip_every_format(ground_cloud, filename, options):
    data = cloud_bytes(ground_cloud, filename, **options)
    cloud = load_cloud_bytes(data, filename, RAW)
    assert len(cloud.points_m) == len(ground_cloud)
    restored = cloud.points_m - cloud.shift_m + cloud.offset_m  # level=False: R = I
    tolerance = 6e-4 if filename.endswith((".las", ".laz")) else 1.5e-4  # 1 mm LAS ints; float32 / 4 decimals
    for k in range(3):
        np.testing.assert_allclose(np.sort(restored[:, k]), np.sort(ground_cloud[:, k]), atol=tolerance)


def test_perception_io_loads_a_file_from_disk(tmp_path, ground_cloud):
    path = tmp_path / "patch.laz"
    path.write_bytes(cloud_bytes(ground_cloud, path.name))
    assert len(load_cloud(path, RAW).points_m) == len(ground_cloud)


@pytest.mark.parametrize(("unit", "metres_per_unit"), [("us-survey-foot", US_SURVEY_FOOT_M), ("foot", 0.3048)])
def test_perception_io_las_in_feet_comes_out_in_metres(ground_cloud, unit, metres_per_unit):
    data = cloud_bytes(ground_cloud, "feet.las", las_unit=unit)
    cloud = load_cloud_bytes(data, "feet.las", RAW)
    assert f"{9003 if unit == 'us-survey-foot' else 9002}" in cloud.units
    np.testing.assert_allclose(np.ptp(cloud.points_m, axis=0), np.ptp(ground_cloud, axis=0), atol=1e-3)
    np.testing.assert_allclose(cloud.unit_scale, metres_per_unit)


def test_perception_io_wkt_units():
    wkt = (
        'PROJCS["NAD83 / Texas (ftUS)",GEOGCS["NAD83",UNIT["degree",0.0174532925199433]],'
        'PROJECTION["Lambert"],UNIT["US survey foot",0.304800609601219]]'
    )
    xy, z, source = las_units_m([SimpleNamespace(string=wkt)])
    assert xy == pytest.approx(US_SURVEY_FOOT_M) and z == pytest.approx(US_SURVEY_FOOT_M)
    assert "US survey foot" in source
    assert las_units_m([])[:2] == (1.0, 1.0)


def test_perception_io_las_noise_classes_dropped(ground_cloud):
    classes = np.full(len(ground_cloud), 2, np.uint8)
    classes[:50], classes[50:80] = 7, 18
    cloud = load_cloud_bytes(cloud_bytes(ground_cloud, "n.laz", classification=classes), "n.laz", RAW)
    assert cloud.dropped["noise_class"] == 80
    assert len(cloud.points_m) == len(ground_cloud) - 80


def test_perception_io_user_scale_and_crop(ground_cloud):
    data = cloud_bytes(ground_cloud, "a.npy")
    scaled = load_cloud_bytes(data, "a.npy", CloudConfig(scale=0.5, level=False, drop_outliers=False))
    np.testing.assert_allclose(np.ptp(scaled.points_m[:, :2], axis=0), 0.5 * np.ptp(ground_cloud[:, :2], axis=0))
    cropped = load_cloud_bytes(data, "a.npy", CloudConfig(crop_xy_m=(0.0, 1.0, -1.0, 1.0), drop_outliers=False))
    assert cropped.points_m[:, 0].min() >= 0.0 and cropped.dropped["cropped"] > 1000


def test_perception_io_text_reader_is_robust():
    text = (
        "// exported by a scanner\n"
        "# another comment\n"
        "\n"
        "X;Y;Z;Intensity;R;G;B\n"
        "1.0;2.0;0.5;100;1;2;3\n"
        "% a comment between data lines\n"
        "1.5;2.5;0.25;100;1;2;3\n"
        "2.0;3.0;0.75;100;1;2;3\r\n"
    )
    raw = read_points(text.encode(), "scan.txt")
    np.testing.assert_allclose(raw.xyz + raw.offset_m, [[1.0, 2.0, 0.5], [1.5, 2.5, 0.25], [2.0, 3.0, 0.75]])
    swapped = read_points(b"i z y x\n9 0.5 2.0 1.0\n9 0.25 2.5 1.5\n", "cols.xyz")
    np.testing.assert_allclose(swapped.xyz + swapped.offset_m, [[1.0, 2.0, 0.5], [1.5, 2.5, 0.25]])
    tabs = read_points(b"1\t2\t3\n4\t5\t6\n", "t.csv")
    np.testing.assert_allclose(tabs.xyz + tabs.offset_m, [[1, 2, 3], [4, 5, 6]])


def test_perception_io_levels_a_tilted_cloud(ground_cloud, rng):
    axis = np.array([1.0, 2.0, 0.0]) / np.sqrt(5.0)
    angle = np.deg2rad(7.0)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    tilted = ground_cloud @ R.T + np.array([4.0e5, 5.1e6, 120.0])  # tilted, far from the origin
    cloud = load_cloud_bytes(cloud_bytes(tilted, "t.npy"), "t.npy")
    tilt_deg = np.degrees(np.arccos(cloud.ground_normal_raw[2]))
    assert tilt_deg == pytest.approx(7.0, abs=0.2)
    ground = cloud.points_m[np.abs(cloud.points_m[:, 2]) < 0.02]
    centred = ground - ground.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    assert np.degrees(np.arccos(abs(normal[2]))) < 1.0
    assert abs(np.median(ground[:, 2])) < 0.002  # the ground plane is z = 0
    box = cloud.points_m[cloud.points_m[:, 2] > 0.1]
    assert np.median(box[:, 2]) == pytest.approx(0.2, abs=0.005)
    np.testing.assert_allclose(np.abs(cloud.points_m[:, :2].max(0) + cloud.points_m[:, :2].min(0)), 0, atol=1e-9)


def test_perception_io_rotation_to_z():
    for n in ([0, 0, 1], [0.1, -0.2, 0.97], [0.5, 0.5, 0.5]):
        n = np.array(n) / np.linalg.norm(n)
        R = rotation_to_z(n)
        np.testing.assert_allclose(R @ n, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_perception_io_isolated_outliers_dropped(ground_cloud):
    dust = np.array([[0.0, 0.0, 3.0], [0.3, -0.2, 1.5], [0.9, 0.5, 2.2]])
    cloud = load_cloud_bytes(cloud_bytes(np.vstack([ground_cloud, dust]), "d.npy"), "d.npy")
    assert cloud.dropped["outliers"] == 3
    assert cloud.points_m[:, 2].max() < 0.3


# --- bad input --------------------------------------------------------------------------------


def _npy(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def _refused(data: bytes, filename: str, *words: str, config: CloudConfig | None = None) -> str:
    with pytest.raises(TerrainError) as info:
        load_cloud_bytes(data, filename, config)
    message = str(info.value)
    assert filename in message
    assert any(w in message for w in words), message
    return message


@pytest.mark.parametrize("filename", ["e.ply", "e.pcd", "e.las", "e.laz", "e.npy", "e.xyz", "e.csv"])
def test_perception_io_refuses_empty_file(filename):
    _refused(b"", filename, "empty file")


def test_perception_io_refuses_zero_points(ground_cloud):
    _refused(cloud_bytes(ground_cloud[:0], "z.pcd"), "z.pcd", "zero points")
    _refused(_npy(np.zeros((0, 3))), "z.npy", "zero points")
    _refused(b"x,y,z\n# nothing\n", "z.csv", "zero points")
    ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
    _refused(ply + b"property float z\nend_header\n", "z.ply", "zero points")


@pytest.mark.parametrize(
    ("filename", "options"),
    [("t.pcd", {"pcd_encoding": "binary"}), ("t.pcd", {}), ("t.las", {}), ("t.laz", {}), ("t.ply", {})],
)
def test_perception_io_refuses_truncated_binary(ground_cloud, filename, options):
    data = cloud_bytes(ground_cloud, filename, **options)
    _refused(data[: len(data) // 2], filename, "truncated", "corrupt")


@pytest.mark.parametrize("filename", ["c.ply", "c.pcd", "c.las", "c.laz", "c.npy", "c.xyz"])
def test_perception_io_refuses_corrupt_bytes(filename, rng):
    junk = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()
    _refused(junk, filename, "not a", "corrupt", "binary data", "not UTF-8")


def test_perception_io_refuses_corrupt_headers(ground_cloud):
    pcd = cloud_bytes(ground_cloud, "h.pcd", pcd_encoding="ascii").replace(b"POINTS 4000", b"POINTS lots")
    _refused(pcd, "h.pcd", "corrupt", "not a")
    ply = cloud_bytes(ground_cloud, "h.ply").replace(b"element vertex 4000", b"element vertex 9999")
    _refused(ply, "h.ply", "truncated")
    _refused(b"1 2 3\n4 5 abc\n", "h.xyz", "unreadable")
    _refused(b"1 2\n3 4\n", "h.xyz", "3 numeric columns")


def test_perception_io_refuses_nan_only():
    _refused(_npy(np.full((100, 3), np.nan)), "nan.npy", "no finite points")
    _refused(b"nan nan nan\ninf 1 2\n", "nan.xyz", "no finite points")


def test_perception_io_drops_non_finite_points(ground_cloud):
    cloud_pts = ground_cloud.copy()
    cloud_pts[:10, 2] = np.nan
    cloud_pts[10:15, 0] = np.inf
    cloud = load_cloud_bytes(_npy(cloud_pts), "f.npy", RAW)
    assert cloud.dropped["non_finite"] == 15 and len(cloud.points_m) == len(ground_cloud) - 15


def test_perception_io_refuses_absurd_extent(rng):
    """Kilometre tiles load (the robot's world is a region of them); a planet-sized extent is wrong units."""
    huge = rng.uniform(-5e8, 5e8, (2000, 3))
    _refused(_npy(huge), "huge.npy", "absurd extent")
    hundreds = rng.uniform(0, 100, (2000, 3))
    _refused(_npy(hundreds), "scaled.npy", "absurd extent", config=CloudConfig(scale=1e4))
    tile = rng.uniform(0, 5000, (2000, 3)) * [1, 1, 0.01]
    assert len(load_cloud_bytes(_npy(tile), "tile.npy").points_m) > 1900


@pytest.mark.parametrize(("filename", "options"), FORMATS, ids=[f"{f}-{'-'.join(o.values())}" for f, o in FORMATS])
def test_perception_io_refuses_more_points_than_the_cap(ground_cloud, filename, options):
    data = cloud_bytes(ground_cloud, filename, **options)
    _refused(data, filename, "over the cap", config=CloudConfig(max_points=1000))


def test_perception_io_refuses_unknown_extension(ground_cloud):
    _refused(cloud_bytes(ground_cloud, "a.npy"), "mesh.obj", "unknown extension")
    _refused(b"1 2 3\n", "noextension", "unknown extension")


def test_perception_io_refuses_pickled_npy():
    _refused(_npy(np.array([{"x": 1}, None], dtype=object), allow_pickle=True), "p.npy", "pickle")


@pytest.mark.parametrize("shape", [(100, 2), (300,), (10, 10, 3)])
def test_perception_io_refuses_wrong_npy_shape(shape):
    _refused(_npy(np.zeros(shape)), "s.npy", "shape")


def test_perception_io_structured_npy():
    arr = np.zeros(50, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "u2")])
    arr["x"], arr["y"] = np.arange(50) * 0.1, np.arange(50) % 7 * 0.1
    assert len(load_cloud_bytes(_npy(arr), "st.npy", RAW).points_m) == 50
    _refused(_npy(np.zeros(5, dtype=[("a", "f4"), ("b", "f4")])), "st.npy", "no x, y, z")


def test_perception_io_missing_file_and_failed_load_leave_the_map_alone(tmp_path, ground_cloud):
    elevation = build_elevation_map(ground_cloud)
    before = elevation.heights.copy()
    with pytest.raises(TerrainError, match="cannot read"):
        load_cloud(tmp_path / "missing.ply")
    with pytest.raises(TerrainError):
        load_cloud_bytes(b"garbage", "g.pcd")
    np.testing.assert_array_equal(elevation.heights, before)
    assert not elevation.heights.flags.writeable


def test_perception_io_cap_is_checked_from_the_header_before_reading():
    """A header claiming tens of millions of points is refused without allocating them."""
    pcd = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 50000000\nHEIGHT 1\nPOINTS 50000000\n"
    _refused(pcd + b"DATA binary\n" + bytes(120), "huge.pcd", "50,000,000 points is over the cap")
    npy = _npy(np.zeros((4, 3)))
    _refused(npy.replace(b"(4, 3)", b"(50000000, 3)"), "huge.npy", "over the cap")
    ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 50000000\nproperty float x\nproperty float y\n"
    _refused(ply + b"property float z\nend_header\n" + bytes(120), "huge.ply", "over the cap")
    las = bytearray(cloud_bytes(np.tile([1.0, 2.0, 3.0], (4, 1)), "huge.las"))
    las[107:111] = (50_000_000).to_bytes(4, "little")  # LAS 1.2 legacy point count
    _refused(bytes(las), "huge.las", "over the cap")


def test_perception_io_text_prefix_refuses_a_first_line_longer_than_any_point_line():
    one_line = b"1 2 3 " * 20_000  # 120 KB, no line break
    assert "line.xyz: no line break in the first 65,536 bytes" in text_prefix_problem(one_line, "line.xyz")
    assert text_prefix_problem(b"1 2 3\n" * 20_000, "ok.xyz") is None
    assert text_prefix_problem(one_line, "cloud.laz") is None  # binary formats have their own header checks
    assert text_prefix_problem(b"1 2 3", "tiny.csv") is None
