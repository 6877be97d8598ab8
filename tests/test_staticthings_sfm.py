"""COLMAP (pycolmap) structure-from-motion on a rendered StaticThings3D sequence recovers our
cameras: an independent check of the poses, intrinsics and image content together."""
import numpy as np
import pytest

from toolkit.pack import Pack

from _staticthings_helpers import build


def rotation_angle_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_colmap_registers_all_frames_and_agrees_on_rotations(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    import cv2

    # specular highlights move with the view and pull SfM off (a real effect, not a pose
    # error), so this sequence is rendered without them
    pack_path = build(tmp_path / "pack", "--specular", "0", sequences=1, size="270x480")
    with Pack(pack_path) as pack:
        s = pack.sample(0)
        world_to_cam = [pack.view_pose[i] for i in pack.sample_view_indices(0)]
    K = s["intrinsics"][0]
    images = tmp_path / "images"
    images.mkdir()
    for i, img in enumerate(s["images"]):
        cv2.imwrite(str(images / f"{i:02d}.png"), img[:, :, ::-1])

    db = tmp_path / "db.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    # COLMAP puts pixel centres at +0.5; ours are at integer coordinates
    reader.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 2
    extraction.sift.max_num_features = 4000
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 2
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.multiple_models = False
    opts.num_threads = 1                      # deterministic bundle adjustment
    opts.random_seed = 0
    opts.mapper.init_min_tri_angle = 4.0      # a short camera path
    sparse = tmp_path / "sparse"
    sparse.mkdir()
    recs = pycolmap.incremental_mapping(db, images, sparse, options=opts)
    assert recs, "COLMAP reconstructed nothing"
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    assert rec.num_reg_images() == 10, rec.summary()

    ours, theirs, c_ours, c_theirs = [], [], [], []
    for im in rec.images.values():
        cam_from_world = im.cam_from_world()
        i = int(im.name[:2])
        ours.append(world_to_cam[i][:3, :3])
        theirs.append(cam_from_world.rotation.matrix())
        c_ours.append(-world_to_cam[i][:3, :3].T @ world_to_cam[i][:3, 3])
        c_theirs.append(im.projection_center())
    # similarity X_colmap = s·R·X + t  =>  R_colmap_i = R_i · Rᵀ; R from all cameras (SVD)
    M = sum(rt.T @ ro for ro, rt in zip(ours, theirs))
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    errors = [rotation_angle_deg((rt @ R).T @ ro) for ro, rt in zip(ours, theirs)]
    assert max(errors) < 0.1, errors
    # camera centres agree up to the same similarity (scale from the spread)
    a = np.array(c_ours) - np.mean(c_ours, 0)
    b = (np.array(c_theirs) - np.mean(c_theirs, 0)) @ R     # into our orientation
    scale = np.linalg.norm(b) / np.linalg.norm(a)
    dev = np.abs(b / scale - a).max() / np.abs(a).max()
    assert dev < 0.05, dev
