"""KITTI parsers (calibration, annotated depth PNG, odometry poses) and the pose convention,
checked against real KITTI files and the published sample list."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from _kitti_helpers import DATA, REAL_POSES_00
from toolkit import splits
from toolkit.errors import UserError
from toolkit.kitti.calib import parse_calib_file, read_cam2_calibration
from toolkit.kitti.depth_png import decode_depth_png, encode_depth_png, read_depth_png
from toolkit.kitti.poses import keyview_relative, read_odometry_poses, window_poses, world_to_cam2


def frozen(drive: str) -> list[dict]:
    return [s for s in splits.samples("kitti") if s["name"].split("/")[0].startswith(drive)]


def frame_numbers(sample: dict) -> list[int]:
    return [int(v.rsplit("/", 1)[1].split(".")[0]) for v in sample["views"]]


# calibration ------------------------------------------------------------------------------------

def test_real_calibration_file():
    cal = read_cam2_calibration(DATA / "2011_09_26" / "calib_cam_to_cam.txt")
    assert cal.size == (375, 1242)
    np.testing.assert_allclose(cal.K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    t = cal.T_cam2_from_cam0[:3, 3]
    # t = K^-1 P[:,3] by hand: (44.85728 - 609.5593*0.002745884)/721.5377,
    #                          (0.2163791 - 172.854*0.002745884)/721.5377, 0.002745884
    np.testing.assert_allclose(t, [0.0598493, -3.5793e-4, 0.002745884], rtol=0, atol=2e-7)
    # and physically: the cam0 -> cam2 baseline of the same file's unrectified T_02, within 1 mm
    T02 = parse_calib_file(DATA / "2011_09_26" / "calib_cam_to_cam.txt")["T_02"]
    assert np.abs(t - T02).max() < 1e-3
    np.testing.assert_array_equal(cal.T_cam2_from_cam0[:3, :3], np.eye(3))


@pytest.mark.parametrize("date,drive", [("2011_09_30", "2011_09_30_drive_0016"),
                                        ("2011_10_03", "2011_10_03_drive_0027")])
def test_calibration_reproduces_published_intrinsics_and_offset(date, drive):
    cal = read_cam2_calibration(DATA / date / "calib_cam_to_cam.txt")
    for s in frozen(drive):
        np.testing.assert_allclose(cal.K, s["intrinsics"][0], atol=1e-4)  # list is float32
        # the published poses[0] is T_cam2<-cam0 (world = cam0 of the window's first frame)
        np.testing.assert_allclose(cal.T_cam2_from_cam0, s["poses"][0], atol=1e-6)


def test_calibration_errors_name_file_and_field(tmp_path):
    p = tmp_path / "calib_cam_to_cam.txt"
    p.write_text("calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n")
    with pytest.raises(UserError, match=r"calib_cam_to_cam.txt: field P_rect_02 missing"):
        read_cam2_calibration(p)
    p.write_text("S_rect_02: 1242 375\nP_rect_02: 1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(UserError, match=r"P_rect_02 has 11 numbers, expected 12"):
        read_cam2_calibration(p)
    with pytest.raises(UserError, match="not found"):
        read_cam2_calibration(tmp_path / "nope.txt")


# annotated depth --------------------------------------------------------------------------------

def test_depth_png_is_value_over_256_and_zero_invalid(tmp_path):
    raw = np.array([[0, 256, 65535], [1, 5120, 0]], dtype=np.uint16)
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), raw)
    d = read_depth_png(p)
    assert d.dtype == np.float32
    np.testing.assert_array_equal(d, raw.astype(np.float64) / 256.0)
    # our encoder writes the same encoding back
    assert np.array_equal(decode_depth_png(encode_depth_png(d)), d)


def test_depth_png_refuses_8bit_and_colour(tmp_path):
    p8 = tmp_path / "vis.png"
    cv2.imwrite(str(p8), np.full((4, 5), 200, np.uint8))
    with pytest.raises(UserError, match=r"vis.png: 8-bit PNG; KITTI annotated depth must be a 16-bit"):
        read_depth_png(p8)
    p3 = tmp_path / "rgb16.png"
    cv2.imwrite(str(p3), np.full((4, 5, 3), 1000, np.uint16))
    with pytest.raises(UserError, match=r"3-channel"):
        read_depth_png(p3)
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(UserError, match="not a PNG"):
        read_depth_png(tmp_path / "x.png")


# odometry poses ---------------------------------------------------------------------------------

def test_real_odometry_poses():
    P = read_odometry_poses(REAL_POSES_00)
    assert P.shape == (4541, 4, 4)  # sequence 00 = 2011_10_03_drive_0027 frames 0-4540
    np.testing.assert_allclose(P[0], np.eye(4), atol=1e-6)
    # rotations are orthonormal
    R = P[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(P[1, :3, 3], [-4.690294e-02, -2.839928e-02, 8.586941e-01])


def test_odometry_poses_errors_name_line(tmp_path):
    p = tmp_path / "00.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(UserError, match=r"00.txt: line 2: 11 numbers, expected 12"):
        read_odometry_poses(p)


def test_published_poses_of_2011_10_03_drive_0027_reproduced():
    """T_i = T_cam2<-cam0 inv(Pose_i) Pose_first with odometry sequence 00 gives the published
    inline poses of all 23 samples (483 views) within 1e-5."""
    P = read_odometry_poses(REAL_POSES_00)
    T = read_cam2_calibration(DATA / "2011_10_03" / "calib_cam_to_cam.txt").T_cam2_from_cam0
    samples = frozen("2011_10_03_drive_0027")
    assert len(samples) == 23
    worst, n = 0.0, 0
    for s in samples:
        ours = window_poses(P[frame_numbers(s)], T)
        worst = max(worst, max(np.abs(a - np.asarray(b)).max() for a, b in zip(ours, s["poses"])))
        n += len(ours)
    assert n == 483
    assert worst < 1e-5, worst
    # a wrong convention (no cam2 offset, or camera-to-world) is far off
    wrong = window_poses(P[frame_numbers(samples[0])], np.eye(4))
    assert max(np.abs(a - np.asarray(b)).max() for a, b in zip(wrong, samples[0]["poses"])) > 0.05


def test_drive_world_frame_gives_the_published_keyview_relative_poses():
    """Packs store W_i = T inv(Pose_i) (one world per drive); re-based to the keyview they equal
    the published (window-first-frame) poses re-based to the keyview."""
    P = read_odometry_poses(REAL_POSES_00)
    T = read_cam2_calibration(DATA / "2011_10_03" / "calib_cam_to_cam.txt").T_cam2_from_cam0
    for s in frozen("2011_10_03_drive_0027")[::5]:
        k = s["keyview_idx"]
        ours = keyview_relative([world_to_cam2(P[f], T) for f in frame_numbers(s)], k)
        theirs = keyview_relative([np.asarray(x) for x in s["poses"]], k)
        assert max(np.abs(a - b).max() for a, b in zip(ours, theirs)) < 1e-5
        np.testing.assert_allclose(ours[k], np.eye(4), atol=1e-12)
