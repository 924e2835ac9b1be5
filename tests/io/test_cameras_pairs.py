from pathlib import Path

import numpy as np
import pytest

from mvsself.io import MVSFormatError, read_cam_file, read_pair_file, write_cam_file, write_pair_file
from mvsself.types import Camera

GOOD = """extrinsic
0.970263 0.00747983 0.241939 -191.02
-0.0147429 0.999493 0.0282234 3.28832
-0.241605 -0.030951 0.969881 22.5401
0.0 0.0 0.0 1.0

intrinsic
361.54125 0.0 82.900625
0.0 360.3975 66.383875
0.0 0.0 1.0

425.0 2.5
"""


def _write(tmp_path: Path, text: str, name="cam.txt") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_reads_dtu_camera(tmp_path):
    cam = read_cam_file(_write(tmp_path, GOOD))
    assert cam.K[0, 0] == pytest.approx(361.54125)
    assert cam.cam_T_world[0, 3] == pytest.approx(-191.02)
    assert cam.depth_min == 425.0 and cam.depth_interval == 2.5
    assert cam.depth_max() == pytest.approx(425.0 + 2.5 * 192)


def test_camera_round_trip(tmp_path):
    R = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [1.5, -2.25, 600.125]
    cam = Camera(np.array([[500.0, 0, 319.5], [0, 501.0, 239.5], [0, 0, 1]]), T, 425.0, 2.5, 192, 905.0)
    write_cam_file(tmp_path / "c.txt", cam)
    back = read_cam_file(tmp_path / "c.txt")
    assert np.allclose(back.K, cam.K) and np.allclose(back.cam_T_world, cam.cam_T_world, atol=1e-9)
    assert (back.depth_min, back.depth_interval, back.depth_num, back.depth_max()) == (425.0, 2.5, 192, 905.0)


@pytest.mark.parametrize(
    ("text", "message", "line"),
    [
        (GOOD.replace("extrinsic", "extrinsics"), "expected the line 'extrinsic'", 1),
        (GOOD.replace("-191.02", "abc"), "expected extrinsic matrix row 1", 2),
        (GOOD.replace("0.0 0.0 0.0 1.0", "0.0 0.0 1.0"), "expected 4 numbers for extrinsic matrix row 4", 5),
        (GOOD.replace("361.54125", "nan"), "NaN or inf", 8),
        (GOOD.replace("0.970263", "1.970263"), "not orthonormal", 2),
        (GOOD.replace("425.0 2.5", "-425.0 2.5"), "must be positive", 12),
        (GOOD.replace("425.0 2.5", "425.0 2.5 192 400"), "must exceed depth_min", 12),
        (GOOD.replace("0.0 0.0 1.0\n\n425", "0.0 0.0 2.0\n\n425"), "intrinsic matrix must be", 8),
        ("\n".join(GOOD.splitlines()[:8]), "file ends inside the intrinsic matrix", None),
        ("\n".join(GOOD.splitlines()[:11]), "missing the depth line", None),
    ],
)
def test_bad_camera_files_name_file_and_line(tmp_path, text, message, line):
    path = _write(tmp_path, text)
    with pytest.raises(MVSFormatError, match=message) as info:
        read_cam_file(path)
    assert str(path) in str(info.value)
    assert info.value.line == line


def test_missing_camera_file(tmp_path):
    with pytest.raises(MVSFormatError, match="does not exist"):
        read_cam_file(tmp_path / "nope_cam.txt")


def test_pair_round_trip(tmp_path):
    pairs = {0: [(1, 10.5), (2, 3.25)], 1: [(0, 10.5), (2, 1.0)], 2: [(1, 1.0), (0, 3.25)]}
    write_pair_file(tmp_path / "pair.txt", pairs)
    assert read_pair_file(tmp_path / "pair.txt", known_views={0, 1, 2}) == pairs


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("2\n0\n1 1 5.0\n", "truncated"),
        ("1\n0\n2 1 5.0\n", "declares 2 sources"),
        ("1\n0\n1 0 5.0\n", "lists itself"),
        ("x\n", "expected an integer view count"),
        ("2\n0\n1 1 5.0\n0\n1 1 5.0\n", "listed twice"),
        ("", "empty"),
    ],
)
def test_bad_pair_files(tmp_path, text, message):
    path = _write(tmp_path, text, "pair.txt")
    with pytest.raises(MVSFormatError, match=message) as info:
        read_pair_file(path)
    assert str(path) in str(info.value)


def test_pair_naming_unknown_view(tmp_path):
    path = _write(tmp_path, "2\n0\n1 1 5.0\n1\n1 7 2.0\n", "pair.txt")
    with pytest.raises(MVSFormatError, match=r"names views without camera or image: \[7\]"):
        read_pair_file(path, known_views={0, 1})
