import numpy as np
import pytest

from mvsself.io import (
    MVSFormatError,
    ObsMask,
    PointCloud,
    atomic_write,
    ply_vertex_count,
    read_image,
    read_mask,
    read_obs_mask,
    read_pfm,
    read_plane,
    read_ply,
    write_image,
    write_obs_mask,
    write_pfm,
    write_plane,
    write_ply,
)

from support import mvsnet_read_pfm


def test_pfm_round_trip_and_row_order(tmp_path):
    depth = np.arange(12, dtype=np.float32).reshape(3, 4)  # top row 0..3
    write_pfm(tmp_path / "d.pfm", depth)
    assert np.array_equal(read_pfm(tmp_path / "d.pfm"), depth)
    assert np.array_equal(mvsnet_read_pfm(tmp_path / "d.pfm"), depth)
    raw = (tmp_path / "d.pfm").read_bytes()
    assert np.frombuffer(raw[-16:], "<f4").tolist() == [0, 1, 2, 3]  # the top row is stored last
    color = np.random.default_rng(0).random((5, 6, 3)).astype(np.float32)
    write_pfm(tmp_path / "c.pfm", color)
    assert np.array_equal(read_pfm(tmp_path / "c.pfm"), color)


def test_pfm_errors(tmp_path):
    depth = np.ones((4, 5), np.float32)
    depth[1, 2] = np.nan
    write_pfm(tmp_path / "nan.pfm", depth)
    with pytest.raises(MVSFormatError, match="1 NaN/inf"):
        read_pfm(tmp_path / "nan.pfm")
    assert np.isnan(read_pfm(tmp_path / "nan.pfm", allow_nonfinite=True)[1, 2])
    write_pfm(tmp_path / "t.pfm", np.ones((4, 5), np.float32))
    (tmp_path / "t.pfm").write_bytes((tmp_path / "t.pfm").read_bytes()[:-7])
    with pytest.raises(MVSFormatError, match="truncated"):
        read_pfm(tmp_path / "t.pfm")
    (tmp_path / "x.pfm").write_bytes(b"P6\n4 5\n255\n")
    with pytest.raises(MVSFormatError, match="not a PFM"):
        read_pfm(tmp_path / "x.pfm")


def test_image_round_trip_size_check_and_corrupt_file(tmp_path):
    image = np.random.default_rng(0).random((6, 8, 3)).astype(np.float32)
    write_image(tmp_path / "a.png", image)
    back = read_image(tmp_path / "a.png", expected_size=(8, 6))
    assert np.abs(back - image).max() <= 0.5 / 255 + 1e-6
    with pytest.raises(MVSFormatError, match="image is 8x6, expected 16x12"):
        read_image(tmp_path / "a.png", expected_size=(16, 12))
    (tmp_path / "bad.png").write_bytes((tmp_path / "a.png").read_bytes()[:20])
    with pytest.raises(MVSFormatError, match="cannot decode"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(MVSFormatError, match="does not exist"):
        read_image(tmp_path / "missing.png")
    write_image(tmp_path / "m.png", np.eye(4, dtype=bool))
    assert np.array_equal(read_mask(tmp_path / "m.png"), np.eye(4, dtype=bool))


def test_ply_round_trip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(0)
    cloud = PointCloud(
        rng.normal(size=(50, 3)),
        rng.integers(0, 255, (50, 3)).astype(np.uint8),
        rng.normal(size=(50, 3)).astype(np.float32),
    )
    write_ply(tmp_path / "c.ply", cloud)
    back = read_ply(tmp_path / "c.ply")
    assert np.allclose(back.points, cloud.points, atol=1e-6)
    assert np.array_equal(back.colors, cloud.colors) and np.allclose(back.normals, cloud.normals)
    ascii_ply = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n1 2 3\n4 5 6\n"
    )
    (tmp_path / "a.ply").write_text(ascii_ply)
    assert read_ply(tmp_path / "a.ply").points.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert ply_vertex_count(tmp_path / "a.ply") == 2 and ply_vertex_count(tmp_path / "c.ply") == len(cloud.points)
    (tmp_path / "t.ply").write_bytes((tmp_path / "c.ply").read_bytes()[:-10])
    with pytest.raises(MVSFormatError, match="truncated"):
        read_ply(tmp_path / "t.ply")
    (tmp_path / "n.ply").write_text("hello")
    with pytest.raises(MVSFormatError, match="not a PLY"):
        read_ply(tmp_path / "n.ply")
    (tmp_path / "e.ply").write_text(ascii_ply.replace("element vertex 2", "element vertex two"))
    with pytest.raises(MVSFormatError, match="expected 'element <name> <count>'") as info:
        read_ply(tmp_path / "e.ply")
    assert info.value.line == 3 and str(tmp_path / "e.ply") in str(info.value)
    (tmp_path / "p.ply").write_text(ascii_ply.replace("property float z", "property float"))
    with pytest.raises(MVSFormatError, match="expected 'property <type> <name>'"):
        read_ply(tmp_path / "p.ply")
    with pytest.raises(MVSFormatError, match="does not exist"):
        read_ply(tmp_path / "missing.ply")


def test_dtu_mat_files_round_trip(tmp_path):
    mask = np.zeros((3, 4, 5), bool)
    mask[1, 2, 3] = True
    write_obs_mask(tmp_path / "ObsMask1_10.mat", ObsMask(mask, np.array([[0, 0, 0], [2, 3, 4.0]]), 0.5))
    obs = read_obs_mask(tmp_path / "ObsMask1_10.mat")
    assert np.array_equal(obs.mask, mask) and obs.resolution == 0.5 and obs.bbox[1, 2] == 4
    write_plane(tmp_path / "Plane1.mat", np.array([0, 0, 1, 2.0]))
    assert read_plane(tmp_path / "Plane1.mat").tolist() == [0, 0, 1, 2]
    with pytest.raises(MVSFormatError, match=r"missing variables \['ObsMask', 'BB', 'Res'\]"):
        read_obs_mask(tmp_path / "Plane1.mat")


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "f.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(path, "w") as f:
        f.write("half")
        raise RuntimeError("killed")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]
