"""The pipeline's stages from Python: the course route on Unity Hall, photos to a model on Unity Hall and
templeRing (checked against the ground truth), the database stages one by one, progress, and Ctrl-C."""

import _thread
import sqlite3
import threading
import time

import numpy as np
import pytest

import cairn
from conftest import TEMPLE_K, dataset


def unity_hall_k(unity_hall):
    k = np.loadtxt(unity_hall / "calibration.txt")
    return [k[0, 0], k[1, 1], k[0, 2], k[1, 2]]


def test_course_route_on_unity_hall(unity_hall, tmp_path):
    calls = []
    result = cairn.course(unity_hall, tmp_path / "out", progress=lambda *a: calls.append(a))
    rec = result.reconstruction
    assert rec.num_reg_images() == 5
    assert result.report.mean_reprojection_error_after_final_ba_px < 1.0
    assert (tmp_path / "out" / "sparse" / "0" / "points3D.bin").is_file()
    assert calls and calls[-1][0] == "mapping" and calls[-1][1] == 5
    reference = dataset("colmap-reference/unity-hall-colmap-3.8") / "bin"
    evaluation = cairn.evaluate(rec, reference, "colmap", align="poses")
    assert evaluation.num_registered == 5
    assert evaluation.rotation_error_max_deg < 1.0


def test_reconstruct_unity_hall_photos(unity_hall, tmp_path):
    images = tmp_path / "photos"
    images.mkdir()
    for k in range(1, 6):
        (images / f"{k}.png").symlink_to(unity_hall / f"{k}.png")
    options = cairn.ReconstructOptions(camera_model="PINHOLE", camera_params=unity_hall_k(unity_hall), single_camera=True)
    result = cairn.reconstruct(images, tmp_path / "out", options)
    assert len(result.reconstructions) >= 1
    rec = result.reconstructions[0]
    assert rec.num_reg_images() == 5
    assert rec.compute_mean_reprojection_error() < 1.0
    assert result.report.num_images == 5
    assert [s.name for s in result.report.stages][:3] == ["features", "matching", "verification"]
    reference = dataset("colmap-reference/unity-hall-colmap-3.8") / "bin"
    evaluation = cairn.evaluate(tmp_path / "out" / "sparse" / "0", reference, "colmap", align="poses")
    assert evaluation.rotation_error_max_deg < 1.0
    # A rerun reuses the database.
    again = cairn.reconstruct(images, tmp_path / "out", options)
    assert [s.reused for s in again.report.stages][:3] == [True, True, True]
    assert again.reconstructions[0].num_points3D() == rec.num_points3D()


def test_reconstruct_temple_ring_above_colmaps_auc(temple_images, tmp_path):
    options = cairn.ReconstructOptions(camera_model="PINHOLE", camera_params=TEMPLE_K, single_camera=True)
    stages = []
    result = cairn.reconstruct(temple_images, tmp_path / "out", options, progress=lambda s, d, t, m: stages.append(s))
    rec = result.reconstructions[0]
    assert rec.num_reg_images() == 47, result.report.unregistered_images
    evaluation = cairn.evaluate(rec, temple_images / "templeR_par.txt", "middlebury")
    # COLMAP 4.2.1 scores 70.5 here (BENCHMARKS.md); the Rust test asserts the same floor.
    assert evaluation.auc_pct[0] > 75.0
    assert set(stages) >= {"features", "matching", "verification", "mapping", "outputs"}
    # The global mapper on the same database: only mapping runs again, and it beats COLMAP's global
    # mapper (77.3 here, BENCHMARKS.md).
    options.mapper = "global"
    again = cairn.reconstruct(temple_images, tmp_path / "out", options)
    assert [s.reused for s in again.report.stages][:3] == [True, True, True]
    assert again.report.mapper[0]["mapper"] == "global"
    rec = again.reconstructions[0]
    assert rec.num_reg_images() == 47
    assert cairn.evaluate(rec, temple_images / "templeR_par.txt", "middlebury").auc_pct[0] > 77.3


def test_database_stages_one_by_one(unity_hall, tmp_path):
    db = tmp_path / "database.db"
    options = cairn.ReconstructOptions(camera_model="PINHOLE", camera_params=unity_hall_k(unity_hall), single_camera=True)
    extracted = cairn.extract_features(unity_hall, db, options)
    assert extracted["images"] == 5 and extracted["keypoints"] > 5 * 500
    assert cairn.extract_features(unity_hall, db, options)["skipped_existing"] == 5
    matched = cairn.match_sequential(db, overlap=1)
    assert matched["pairs"] == 4
    matched = cairn.match_exhaustive(db)
    assert matched["pairs"] == 10 and matched["matches"] > 1000
    verified = cairn.verify(db, seed=1)
    assert verified["verified_pairs"] >= 4
    # COLMAP's schema: one camera (single_camera), five images, ten pairs of two-view geometry.
    with sqlite3.connect(db) as con:
        assert con.execute("select count(*) from cameras").fetchone()[0] == 1
        assert con.execute("select count(*) from images").fetchone()[0] == 5
        assert con.execute("select count(*) from two_view_geometries").fetchone()[0] == 10
    # Read back through cairn.Database.
    database = cairn.Database(db)
    images = database.images()
    assert [name for _, name, _ in images] == [f"{k}.png" for k in range(1, 6)]
    (camera_id, camera), = database.cameras()
    assert camera.model == "PINHOLE" and camera.width == 800
    first, second = images[0][0], images[1][0]
    keypoints = database.read_keypoints(first)
    assert keypoints.shape[1] == 6 and keypoints.shape[0] > 500
    assert (keypoints[:, 0] >= 0).all() and (keypoints[:, 0] <= camera.width).all()
    descriptors = database.read_descriptors(first)
    assert descriptors.shape == (keypoints.shape[0], 128) and descriptors.dtype == np.uint8
    assert len(database.match_pairs()) == 10
    geometry = database.read_two_view_geometry(first, second)
    assert geometry["config"] == "calibrated"
    inliers = geometry["inlier_matches"]
    x1 = np.c_[keypoints[inliers[:, 0], :2], np.ones(len(inliers))]
    x2 = np.c_[database.read_keypoints(second)[inliers[:, 1], :2], np.ones(len(inliers))]
    # The stored E, with K, explains the inliers: the median distance to the epipolar line is under 1 px.
    k = camera.calibration_matrix()
    f = np.linalg.inv(k).T @ geometry["E"] @ np.linalg.inv(k)
    lines = x1 @ f.T
    distance = np.abs(np.sum(lines * x2, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert np.median(distance) < 1.0
    assert database.read_two_view_geometry(first, 999) is None
    with pytest.raises(FileNotFoundError):
        cairn.Database(tmp_path / "nope.db")


def test_bad_options_and_inputs_raise_with_the_reason(tmp_path):
    with pytest.raises(ValueError, match="camera_params"):
        cairn.ReconstructOptions(camera_model="PINHOLE", camera_params=[1.0, 2.0])
    with pytest.raises(ValueError, match="camera model named"):
        # Four numbers would be read as SIMPLE_RADIAL's f, cx, cy, k without the model named.
        cairn.ReconstructOptions(camera_params=[531.0, 531.0, 407.0, 313.0])
    with pytest.raises(ValueError, match="focal length and must be positive"):
        cairn.ReconstructOptions(camera_model="PINHOLE", camera_params=[-531.0, 531.0, 407.0, 313.0])
    with pytest.raises(ValueError, match="matcher"):
        cairn.ReconstructOptions(matcher="vocab")
    with pytest.raises(ValueError, match="threads"):
        cairn.ReconstructOptions(threads=0)
    with pytest.raises(ValueError, match="mapper"):
        cairn.ReconstructOptions(mapper="glomap")
    with pytest.raises(TypeError, match="unknown option"):
        cairn.DenseOptions(max_size=10)
    with pytest.raises(FileNotFoundError, match="no_such_folder"):
        cairn.reconstruct(tmp_path / "no_such_folder", tmp_path / "out")
    with pytest.raises(ValueError, match="format"):
        cairn.evaluate(tmp_path, tmp_path, "nope")
    with pytest.raises(cairn.CairnError, match="no readable images"):
        (tmp_path / "empty").mkdir()
        cairn.reconstruct(tmp_path / "empty", tmp_path / "out2")


def test_an_exception_in_the_progress_callback_stops_the_work(temple_images, tmp_path):
    db = tmp_path / "database.db"

    def progress(stage, done, total, message):
        if done >= 3:
            raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        cairn.extract_features(temple_images, db, progress=progress)
    # The images finished before the stop are in the database, each whole; a rerun does the rest.
    with sqlite3.connect(db) as con:
        kept = con.execute("select count(*) from images").fetchone()[0]
    assert 3 <= kept < 47
    report = cairn.extract_features(temple_images, db)
    assert report["skipped_existing"] == kept and report["images"] == 47 - kept


def test_ctrl_c_stops_a_long_stage_cleanly(temple_images, tmp_path):
    db = tmp_path / "database.db"
    started = threading.Event()

    def progress(stage, done, total, message):
        if done >= 2:
            started.set()

    def interrupt():
        started.wait(60)
        _thread.interrupt_main()  # what Ctrl-C does: SIGINT's handler on the main thread

    threading.Thread(target=interrupt, daemon=True).start()
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        cairn.extract_features(temple_images, db, progress=progress)
    assert time.perf_counter() - t0 < 60
    with sqlite3.connect(db) as con:
        kept = con.execute("select count(*) from images").fetchone()[0]
        cameras = con.execute("select count(*) from cameras").fetchone()[0]
    assert 0 < kept < 47 and cameras == kept
    assert cairn.extract_features(temple_images, db)["images"] == 47 - kept


def test_dense_on_the_course_workspace(unity_hall, tmp_path):
    out = tmp_path / "out"
    cairn.course(unity_hall, out)
    result = cairn.dense(out, cairn.DenseOptions(max_image_size=240, figures=False))
    assert result.points.shape[1] == 3 and result.points.shape[0] > 1000
    assert result.colors.dtype == np.uint8 and result.colors.shape == result.points.shape
    assert np.allclose(np.linalg.norm(result.normals, axis=1), 1.0, atol=1e-3)
    assert (out / "dense" / "0" / "fused.ply").is_file()
    assert result.report.num_points == result.points.shape[0]
    # The dense points lie among the sparse ones: most within the sparse cloud's bounding box.
    sparse = cairn.Reconstruction(out / "sparse" / "0").points_xyz()
    lo, hi = np.percentile(sparse, 1, axis=0), np.percentile(sparse, 99, axis=0)
    pad = 0.1 * (hi - lo)
    inside = np.all((result.points > lo - pad) & (result.points < hi + pad), axis=1)
    assert inside.mean() > 0.8


def test_native_work_releases_the_gil(temple_images, tmp_path):
    # While a stage runs in one thread, Python code keeps running in another.
    done = threading.Event()
    result = {}

    def work():
        result["report"] = cairn.extract_features(temple_images, tmp_path / "database.db")
        done.set()

    worker = threading.Thread(target=work)
    worker.start()
    ticks = 0
    start = time.perf_counter()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    elapsed = time.perf_counter() - start
    worker.join()
    assert result["report"]["images"] == 47
    # About one tick per millisecond of the stage when the GIL is free (sleep's overhead aside).
    assert ticks > 0.3 * elapsed * 1000, (ticks, elapsed)
