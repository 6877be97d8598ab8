"""StaticThings3D with --meshes / --textures folders, and bad input."""
import numpy as np
import pytest
import trimesh

from toolkit.pack import Pack, file_sha256

from _staticthings_helpers import build, toolkit


def write_good_meshes(folder):
    (folder / "nested").mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(1, 2, 0.5)).export(folder / "box.obj")
    trimesh.creation.icosphere(subdivisions=2).export(folder / "nested" / "sphere.ply")


def write_bad_meshes(folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "garbage.glb").write_bytes(b"\x00\x01 not a mesh at all" * 10)
    # all three vertices on a line: every triangle has zero area
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 1, 1], [2, 2, 2]], faces=[[0, 1, 2]], process=False)
    flat.export(folder / "degenerate.ply")


def test_mesh_folder_used_and_bad_files_skipped(tmp_path):
    meshes = tmp_path / "meshes"
    write_good_meshes(meshes)
    write_bad_meshes(meshes)
    pack_path = build(tmp_path / "out", "--meshes", meshes, sequences=1, size="54x96")
    with Pack(pack_path) as pack:
        params = pack.attrs["builder_params"]
        assert params["meshes"] == {"folder": "meshes", "files": 4}
        assert params["skipped_meshes"] == 2
        assert set(params["skipped"]) == {"meshes/garbage.glb", "meshes/degenerate.ply"}
        assert "degenerate" in params["skipped"]["meshes/degenerate.ply"]
        # messages name the file relative to the folder, not where the folder is
        assert str(tmp_path) not in str(params["skipped"])
        used = pack.attrs["source_checksums"]
        assert used["meshes/box.obj"] == file_sha256(meshes / "box.obj")
        assert used["meshes/nested/sphere.ply"] == file_sha256(meshes / "nested" / "sphere.ply")
        assert (pack.sample(0)["depth"] > 0).all()


def test_mesh_folder_with_only_bad_files_fails_clearly(tmp_path):
    write_bad_meshes(tmp_path / "bad")
    rc, _, err = toolkit("build", "staticthings", "--sequences", "1", "--size", "54x96",
                         "--meshes", tmp_path / "bad", "--out", tmp_path / "out")
    assert rc == 1 and "no usable file" in err and "--meshes" in err
    assert not (tmp_path / "out" / "staticthings.test.h5").exists()
    assert not (tmp_path / "out" / "staticthings.test.h5.partial").exists()


def test_texture_folder_used_and_bad_files_skipped(tmp_path):
    import cv2

    tex = tmp_path / "textures"
    tex.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tex / "photo.png"), rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    (tex / "broken.jpg").write_bytes(b"\xff\xd8 truncated")
    pack_path = build(tmp_path / "out", "--textures", tex, sequences=1, size="54x96")
    with Pack(pack_path) as pack:
        params = pack.attrs["builder_params"]
        assert params["skipped_textures"] == 1 and "textures/broken.jpg" in params["skipped"]
        assert pack.attrs["source_checksums"] == {"textures/photo.png": file_sha256(tex / "photo.png")}


@pytest.mark.parametrize("args, message", [
    (["--meshes", "{empty}"], "no mesh files"),
    (["--textures", "{empty}"], "no image files"),
    (["--textures", "{missing}"], "not a folder"),
    (["--size", "12x"], "expected HxW"),
    (["--sequences", "61"], "1..60"),
    (["--supersample", "0"], "1..8"),
])
def test_bad_arguments_give_one_clear_line(tmp_path, args, message):
    (tmp_path / "empty").mkdir()
    args = [a.format(empty=tmp_path / "empty", missing=tmp_path / "missing") for a in args]
    rc, _, err = toolkit("build", "staticthings", "--out", tmp_path / "out", *args)
    assert rc == 1
    assert message in err.splitlines()[0] and err.startswith("error: ")
