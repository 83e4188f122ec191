"""The model classes against pycolmap: the same model read by both gives the same numbers, a model written
by one is read by the other, and the points' arrays are views of the model's memory."""

import copy

import numpy as np
import pycolmap
import pytest

import cairn


def stats_of_pycolmap(rec):
    return {
        "cameras": rec.num_cameras(),
        "images": rec.num_images(),
        "registered_images": rec.num_reg_images(),
        "points": rec.num_points3D(),
        "observations": sum(p.track.length() for p in rec.points3D.values()),
        "mean_track_length": rec.compute_mean_track_length(),
        "mean_observations_per_image": rec.compute_mean_observations_per_reg_image(),
        "mean_reprojection_error_px": rec.compute_mean_reprojection_error(),
    }


def assert_same_stats(ours, theirs):
    s = ours.stats()
    t = stats_of_pycolmap(theirs)
    for key in ["cameras", "images", "registered_images", "points", "observations"]:
        assert s[key] == t[key], key
    for key in ["mean_track_length", "mean_observations_per_image", "mean_reprojection_error_px"]:
        assert s[key] == pytest.approx(t[key], rel=1e-9), key


def pycolmap_pose(image):
    pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    x, y, z, w = pose.rotation.quat  # pycolmap stores (x, y, z, w)
    return np.array([w, x, y, z]), np.asarray(pose.translation)


def assert_same_model(ours, theirs):
    assert_same_stats(ours, theirs)
    for cid, cam in ours.cameras.items():
        other = theirs.cameras[cid]
        assert cam.model == other.model.name
        assert (cam.width, cam.height) == (other.width, other.height)
        np.testing.assert_allclose(cam.params, other.params, rtol=1e-12)
    by_name = {im.name: im for im in theirs.images.values()}
    for image in ours.images.values():
        other = by_name[image.name]
        q, t = pycolmap_pose(other)
        pose = image.cam_from_world
        q_ours = pose.rotation.quat_wxyz
        # q and -q are one rotation.
        assert min(np.abs(q_ours - q).max(), np.abs(q_ours + q).max()) < 1e-9
        np.testing.assert_allclose(pose.translation, t, atol=1e-9)
        xy = np.array([p.xy for p in other.points2D])
        np.testing.assert_allclose(image.points2D, xy, atol=1e-9)
    ids = ours.point_ids()
    xyz = ours.points_xyz()
    theirs_xyz = np.array([theirs.points3D[int(i)].xyz for i in ids])
    np.testing.assert_allclose(xyz, theirs_xyz, atol=1e-12)
    colors = np.array([theirs.points3D[int(i)].color for i in ids])
    np.testing.assert_array_equal(ours.points_color(), colors)
    lengths = np.array([theirs.points3D[int(i)].track.length() for i in ids])
    np.testing.assert_array_equal(ours.points_track_length(), lengths)


def test_read_matches_pycolmap(temple_model):
    ours = cairn.Reconstruction(temple_model)
    theirs = pycolmap.Reconstruction(str(temple_model))
    assert ours.num_reg_images() == 47
    assert_same_model(ours, theirs)


@pytest.mark.parametrize("text", [False, True])
def test_cairn_writes_what_pycolmap_reads(temple_model, tmp_path, text):
    ours = cairn.Reconstruction(temple_model)
    ours.write(tmp_path, text=text)
    suffix = "txt" if text else "bin"
    assert (tmp_path / f"points3D.{suffix}").is_file()
    theirs = pycolmap.Reconstruction(str(tmp_path))
    assert_same_model(ours, theirs)


@pytest.mark.parametrize("text", [False, True])
def test_pycolmap_writes_what_cairn_reads(temple_model, tmp_path, text):
    theirs = pycolmap.Reconstruction(str(temple_model))
    if text:
        theirs.write_text(str(tmp_path))
    else:
        theirs.write_binary(str(tmp_path))
    ours = cairn.Reconstruction(tmp_path)
    assert_same_model(ours, theirs)


def test_a_model_built_in_python_is_read_by_pycolmap(tmp_path):
    rec = cairn.Reconstruction()
    rec.add_camera(cairn.Camera("PINHOLE", 640, 480, [500.0, 500.0, 320.0, 240.0], camera_id=1))
    rng = np.random.default_rng(0)
    points = rng.uniform([-1, -1, 4], [1, 1, 6], size=(20, 3))
    poses = [cairn.Rigid3(cairn.Rotation3.from_angle_axis([0, a, 0]), [b, 0, 0]) for a, b in [(0, 0), (0.1, -0.5)]]
    ids = []
    for k, pose in enumerate(poses):
        pixels = rec.cameras[1].img_from_cam(pose * points)
        ids.append(rec.add_image(f"{k}.png", 1, cam_from_world=pose, points2D=pixels))
    for j, xyz in enumerate(points):
        rec.add_point3D(xyz, [(ids[0], j), (ids[1], j)], color=[j, 2 * j, 3 * j])
    assert rec.update_reprojection_errors() < 1e-9
    rec.write(tmp_path)
    theirs = pycolmap.Reconstruction(str(tmp_path))
    assert theirs.num_points3D() == 20
    assert theirs.compute_mean_reprojection_error() < 1e-6
    assert_same_model(rec, theirs)


def test_points_array_is_a_view_of_the_model(temple_model):
    rec = cairn.Reconstruction(temple_model)
    xyz = rec.points_xyz()
    assert xyz.shape == (rec.num_points3D(), 3) and xyz.dtype == np.float64
    assert xyz.flags.writeable and not xyz.flags.owndata
    # Two views start at the same address: the model's memory, not copies.
    again = rec.points_xyz()
    assert xyz.__array_interface__["data"][0] == again.__array_interface__["data"][0]
    first = int(rec.point_ids()[0])
    before = rec.points3D[first].xyz.copy()
    xyz[0] += [1.0, 2.0, 3.0]
    np.testing.assert_allclose(rec.points3D[first].xyz, before + [1.0, 2.0, 3.0])
    # And the other way: the model's change shows in the view.
    rec.points3D[first].xyz = [7.0, 8.0, 9.0]
    np.testing.assert_array_equal(again[0], [7.0, 8.0, 9.0])
    rec.points_color()[0] = [1, 2, 3]
    np.testing.assert_array_equal(rec.points3D[first].color, [1, 2, 3])
    assert rec.points_error().shape == (rec.num_points3D(),)


def test_points_cannot_move_while_a_view_lives(temple_model):
    rec = cairn.Reconstruction(temple_model)
    xyz = rec.points_xyz()
    first = int(rec.point_ids()[0])
    with pytest.raises(BufferError, match="view"):
        rec.delete_point3D(first)
    with pytest.raises(BufferError):
        rec.read(temple_model)
    del xyz
    rec.delete_point3D(first)
    assert rec.num_points3D() == 7596
    assert first not in rec.point_ids()


def test_projection_matches_the_keypoints(temple_model):
    rec = cairn.Reconstruction(temple_model)
    image = rec.images[rec.reg_image_ids()[0]]
    ids = image.point3D_ids
    observed = ids >= 0
    points = np.array([rec.points3D[int(i)].xyz for i in ids[observed]])
    projected = image.project(points)
    errors = np.linalg.norm(projected - image.points2D[observed], axis=1)
    # COLMAP's mean reprojection error of this model is 0.29 px.
    assert np.median(errors) < 0.5
    center = image.projection_center()
    np.testing.assert_allclose(image.cam_from_world * center, [0, 0, 0], atol=1e-9)
    # Behind the camera: NaN.
    behind = center - 2 * image.viewing_direction()
    assert np.isnan(image.project(behind)).all()


def test_handles_change_the_model(temple_model, tmp_path):
    rec = cairn.Reconstruction(temple_model)
    image = rec.images[1]
    pose = image.cam_from_world
    moved = cairn.Rigid3(pose.rotation, pose.translation + [0.0, 0.0, 1.0])
    image.cam_from_world = moved
    np.testing.assert_allclose(rec.images[1].cam_from_world.translation, moved.translation)
    rec.cameras[1].params = [1000.0, 1000.0, 320.0, 240.0]
    np.testing.assert_array_equal(rec.cameras[1].params, [1000.0, 1000.0, 320.0, 240.0])
    with pytest.raises(ValueError, match="PINHOLE takes 4 parameters"):
        rec.cameras[1].params = [1.0, 2.0]
    # A copy is independent.
    other = copy.deepcopy(rec)
    other.images[1].cam_from_world = pose
    assert not np.allclose(rec.images[1].cam_from_world.translation, pose.translation)


def test_rigid_and_rotation_algebra():
    rng = np.random.default_rng(1)
    r = cairn.Rotation3.from_angle_axis(rng.normal(size=3))
    m = r.matrix()
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert cairn.Rotation3(matrix=m).angle_to_deg(r) < 1e-6
    assert cairn.Rotation3(r.quat_wxyz).angle_to_deg(r) < 1e-6
    t = cairn.Rigid3(r, rng.normal(size=3))
    points = rng.normal(size=(5, 3))
    np.testing.assert_allclose(t.inverse() * (t * points), points, atol=1e-12)
    np.testing.assert_allclose(t * points, points @ m.T + t.translation, atol=1e-12)
    np.testing.assert_allclose((t * t.inverse()).matrix(), np.hstack([np.eye(3), np.zeros((3, 1))]), atol=1e-12)
    np.testing.assert_allclose(cairn.Rigid3.from_matrix(t.matrix()).matrix(), t.matrix(), atol=1e-12)
    with pytest.raises(ValueError, match="rotation"):
        cairn.Rotation3(matrix=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="points"):
        t * np.zeros((4, 2))


def test_camera_models():
    cam = cairn.Camera.create("SIMPLE_RADIAL", 800.0, 640, 480)
    assert cam.model == "SIMPLE_RADIAL" and cam.params_info == "f, cx, cy, k"
    np.testing.assert_allclose(cam.params, [800.0, 320.0, 240.0, 0.0])
    cam.params = [800.0, 320.0, 240.0, -0.1]
    pixels = np.array([[10.5, 20.5], [320.0, 240.0], [600.0, 400.0]])
    normalised = cam.cam_from_img(pixels)
    np.testing.assert_allclose(cam.img_from_cam(normalised), pixels, atol=1e-6)
    np.testing.assert_allclose(cam.calibration_matrix(), [[800, 0, 320], [0, 800, 240], [0, 0, 1]])
    with pytest.raises(ValueError, match="model"):
        cairn.Camera("NOPE", 640, 480, [1.0])
    with pytest.raises(ValueError, match="width|size"):
        cairn.Camera("PINHOLE", 0, 480, [1.0, 1.0, 0.0, 0.0])


def test_errors_name_the_file(tmp_path, temple_model):
    with pytest.raises(cairn.CairnError, match=str(tmp_path)):
        cairn.Reconstruction(tmp_path)
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 640 480 500 500\n")
    (tmp_path / "images.txt").write_text("")
    (tmp_path / "points3D.txt").write_text("")
    with pytest.raises(cairn.CairnError, match=r"cameras\.txt:1"):
        cairn.Reconstruction(tmp_path)
    bad = tmp_path / "bin"
    bad.mkdir()
    for name in ["cameras.bin", "images.bin", "points3D.bin"]:
        (bad / name).write_bytes((temple_model / name).read_bytes()[:37])
    with pytest.raises(cairn.CairnError, match=r"\.bin"):
        cairn.Reconstruction(bad)


def test_bundle_adjust_brings_a_disturbed_model_back(temple_model):
    rec = cairn.Reconstruction(temple_model)
    rec.update_reprojection_errors()
    truth_error = rec.compute_mean_reprojection_error()
    view = rec.points_xyz()
    rng = np.random.default_rng(3)
    scale = np.ptp(view, axis=0).max()
    view += rng.normal(scale=2e-3 * scale, size=view.shape)
    for image_id in rec.reg_image_ids()[2:]:
        image = rec.images[image_id]
        pose = image.cam_from_world
        nudge = cairn.Rotation3.from_angle_axis(rng.normal(scale=2e-3, size=3))
        image.cam_from_world = cairn.Rigid3(nudge * pose.rotation, pose.translation)
    rec.update_reprojection_errors()
    disturbed = rec.compute_mean_reprojection_error()
    assert disturbed > 3 * truth_error
    before = view.copy()
    report = cairn.bundle_adjust(rec, refine_focal_length=False, refine_extra_params=False)
    assert report["usable"] and report["final_cost"] < 0.1 * report["initial_cost"]
    # Written in place: the live view sees the adjusted points.
    assert not np.allclose(view, before)
    assert rec.compute_mean_reprojection_error() < 1.1 * truth_error
    with pytest.raises(ValueError, match="loss"):
        cairn.bundle_adjust(rec, loss="l3")


def test_the_model_maps_are_live_mappings(temple_model):
    import collections.abc
    import time

    rec = cairn.Reconstruction(temple_model)
    points = rec.points3D
    assert isinstance(points, collections.abc.Mapping)
    assert len(points) == 7597 and len(rec.images) == 47 and list(rec.cameras) == [1]
    ids = rec.point_ids()
    assert int(ids[0]) in points and -5 not in points and 10**12 not in points
    with pytest.raises(KeyError):
        rec.images[999]
    assert rec.images.get(999) is None
    # One lookup costs one lookup, not a pass over the model.
    start = time.perf_counter()
    for i in ids[:2000]:
        points[int(i)].track_length
    assert time.perf_counter() - start < 1.0
    rec.delete_point3D(int(ids[0]))
    assert len(points) == 7596 and int(ids[0]) not in points
    assert {k for k, _ in rec.images.items()} == set(rec.reg_image_ids())
