"""Cairn's estimators from Python against OpenCV on seeded synthetic problems like bench/geometry's:
640 x 480 pinhole cameras with f = 500 px, 0.5 px Gaussian noise, 30 % outlier matches, a 2 px threshold.

Each test checks what a user would: the model explains the true inliers as well as OpenCV's does, the pose
is close to the truth, the inlier mask finds the outliers, and bad input raises ValueError naming the
argument.
"""

import math

import cv2
import numpy as np
import pytest

import cairn

W, H, F_PX = 640, 480, 500.0
K = np.array([[F_PX, 0.0, W / 2], [0.0, F_PX, H / 2], [0.0, 0.0, 1.0]])
THRESHOLD = 2.0
CONF = 0.9999
cv2.setNumThreads(1)


# ------------------------------------------------------------------------------------------------------
# Synthetic scenes


def look_at(center, target=np.zeros(3), up=np.array([0.0, 0.0, 1.0])):
    """cam_from_world (R, t) of a camera at `center` looking at `target` (x right, y down, z forward)."""
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


def project(R, t, X):
    Xc = X @ R.T + t
    return Xc[:, :2] / Xc[:, 2:3] * F_PX + K[:2, 2], Xc[:, 2]


def rot_err_deg(R, R_true):
    c = (np.trace(R @ R_true.T) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def quat_to_matrix(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def f1(mask, truth):
    tp = np.sum(mask & truth)
    if tp == 0:
        return 0.0
    p, r = tp / mask.sum(), tp / truth.sum()
    return 2 * p * r / (p + r)


def add_outliers(rng, x2, ratio):
    n = len(x2)
    outlier = np.zeros(n, dtype=bool)
    outlier[rng.choice(n, int(round(ratio * n)), replace=False)] = True
    x2 = x2.copy()
    x2[outlier] = rng.uniform([0, 0], [W, H], size=(outlier.sum(), 2))
    return x2, ~outlier


def two_view_scene(seed, n=600, outliers=0.3, planar=False):
    """Two cameras on a ring 60 degrees apart at distance 5 looking at a ball of points of radius 2 (or
    the plane z = 0); returns pixels (noisy, with outliers), the true inliers, the noise-free pixels and the
    poses."""
    rng = np.random.default_rng(seed)
    a0 = rng.uniform(0, 2 * np.pi)
    centres = [5.0 * np.array([np.cos(a), np.sin(a), 0.6]) for a in (a0, a0 + np.pi / 3)]
    R1, t1 = look_at(centres[0])
    R2, t2 = look_at(centres[1])
    pts, x1c, x2c = [], [], []
    while sum(len(p) for p in pts) < n:
        if planar:
            X = np.column_stack([rng.uniform(-2, 2, (n, 2)), np.zeros(n)])
        else:
            X = rng.normal(size=(n, 3))
            X = X / np.linalg.norm(X, axis=1, keepdims=True) * 2.0 * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
        p1, z1 = project(R1, t1, X)
        p2, z2 = project(R2, t2, X)
        ok = (z1 > 0) & (z2 > 0) & np.all((p1 >= 0) & (p1 < [W, H]) & (p2 >= 0) & (p2 < [W, H]), axis=1)
        pts.append(X[ok])
        x1c.append(p1[ok])
        x2c.append(p2[ok])
    X = np.concatenate(pts)[:n]
    x1c, x2c = np.concatenate(x1c)[:n], np.concatenate(x2c)[:n]
    x1 = x1c + rng.normal(scale=0.5, size=x1c.shape)
    x2 = x2c + rng.normal(scale=0.5, size=x2c.shape)
    x2, inlier = add_outliers(rng, x2, outliers)
    R_rel = R2 @ R1.T
    t_rel = t2 - R_rel @ t1
    return dict(x1=x1, x2=x2, x1c=x1c, x2c=x2c, X=X, inlier=inlier, R=R_rel, t=t_rel,
                poses=[(R1, t1), (R2, t2)])


def sampson_px(F, x1, x2):
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    Fx1 = h1 @ F.T
    Ftx2 = h2 @ F
    e = np.sum(h2 * Fx1, axis=1)
    return np.abs(e) / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)


SEEDS = [1, 2, 3]


# ------------------------------------------------------------------------------------------------------
# Fundamental matrix


@pytest.mark.parametrize("seed", SEEDS)
def test_fundamental_matches_opencv(seed):
    s = two_view_scene(seed)
    r = cairn.estimate_fundamental(s["x1"], s["x2"], max_error_px=THRESHOLD, confidence=CONF, seed=seed)
    assert r["success"]
    F = r["F"]
    assert F.shape == (3, 3) and F.dtype == np.float64
    assert abs(np.linalg.norm(F) - 1.0) < 1e-9
    assert abs(np.linalg.det(F)) < 1e-9  # rank 2
    mask = r["inlier_mask"]
    assert mask.dtype == np.bool_ and mask.shape == (len(s["x1"]),)
    assert r["num_inliers"] == mask.sum()
    assert r["num_trials"] >= 1
    Fcv, mcv = cv2.findFundamentalMat(s["x1"], s["x2"], cv2.FM_RANSAC, THRESHOLD, CONF, 10000)
    truth = s["inlier"]
    # The noise-free true inliers lie on the true epipolar lines: under a good model their Sampson error
    # is small, and Cairn's is no worse than OpenCV's (within a factor).
    ours = np.median(sampson_px(F, s["x1c"][truth], s["x2c"][truth]))
    theirs = np.median(sampson_px(Fcv[:3], s["x1c"][truth], s["x2c"][truth]))
    assert ours < 0.5, ours
    assert ours <= 1.5 * theirs + 0.05, (ours, theirs)
    assert f1(mask, truth) >= 0.95
    assert f1(mask, truth) >= f1(mcv.ravel().astype(bool), truth) - 0.02
    # The rotation of E = K^T F K by OpenCV's cheirality on Cairn's inliers is the true one.
    E = K.T @ F @ K
    _, R, _, _ = cv2.recoverPose(E, s["x1"][mask].copy(), s["x2"][mask].copy(), K)
    assert rot_err_deg(R, s["R"]) < 2.0


def test_fundamental_seven_point_and_determinism():
    s = two_view_scene(7)
    a = cairn.estimate_fundamental(s["x1"], s["x2"], max_error_px=THRESHOLD, seed=5)
    b = cairn.estimate_fundamental(s["x1"].tolist(), s["x2"].tolist(), max_error_px=THRESHOLD, seed=5)
    np.testing.assert_array_equal(a["F"], b["F"])  # array-likes work, and a seed fixes the run
    np.testing.assert_array_equal(a["inlier_mask"], b["inlier_mask"])
    assert a["num_trials"] == b["num_trials"]
    c = cairn.estimate_fundamental(s["x1"], s["x2"], max_error_px=THRESHOLD, seed=5, method="7pt")
    assert c["success"] and f1(c["inlier_mask"], s["inlier"]) >= 0.95


# ------------------------------------------------------------------------------------------------------
# Essential matrix and relative pose


@pytest.mark.parametrize("seed", SEEDS)
def test_essential_pose_matches_truth_and_opencv(seed):
    s = two_view_scene(seed)
    r = cairn.estimate_essential(s["x1"], s["x2"], K, K, max_error_px=THRESHOLD, confidence=CONF, seed=seed)
    assert r["success"]
    E = r["E"]
    sv = np.linalg.svd(E, compute_uv=False)
    assert sv[2] < 1e-9 * sv[0] and abs(sv[0] - sv[1]) < 1e-6 * sv[0]  # an essential matrix
    pose = r["cam2_from_cam1"]
    Rq = quat_to_matrix(pose["rotation"])
    np.testing.assert_allclose(Rq, pose["rotation_matrix"], atol=1e-9)
    err = rot_err_deg(pose["rotation_matrix"], s["R"])
    t_dir = s["t"] / np.linalg.norm(s["t"])
    t_err = math.degrees(math.acos(np.clip(pose["translation"] @ t_dir, -1, 1)))
    Ecv, mcv = cv2.findEssentialMat(s["x1"], s["x2"], K, cv2.RANSAC, CONF, THRESHOLD, 10000)
    _, Rcv, _, _ = cv2.recoverPose(Ecv[:3], s["x1"], s["x2"], K, mask=mcv.copy())
    err_cv = rot_err_deg(Rcv, s["R"])
    assert err < 0.5, err
    assert err <= 2.0 * err_cv + 0.1, (err, err_cv)
    assert t_err < 3.0, t_err
    assert f1(r["inlier_mask"], s["inlier"]) >= 0.95
    assert 0 < r["num_in_front"] <= r["num_inliers"]
    # x2^T E x1 = 0 for the noise-free true inliers in normalised coordinates.
    truth = s["inlier"]
    n1 = (s["x1c"][truth] - K[:2, 2]) / F_PX
    n2 = (s["x2c"][truth] - K[:2, 2]) / F_PX
    assert np.median(sampson_px(E, n1, n2)) * F_PX < 0.5


def test_essential_accepts_every_camera_form():
    import pycolmap

    s = two_view_scene(11)
    params = [F_PX, F_PX, W / 2, H / 2]

    class MyCamera:  # anything with .model, .width, .height, .params
        model, width, height = "PINHOLE", W, H
        params = np.array([F_PX, F_PX, W / 2, H / 2])

    forms = [
        K,
        ("PINHOLE", W, H, params),
        {"model": "SIMPLE_PINHOLE", "width": W, "height": H, "params": [F_PX, W / 2, H / 2]},
        MyCamera(),
        pycolmap.Camera(model="PINHOLE", width=W, height=H, params=params),
    ]
    results = [cairn.estimate_essential(s["x1"], s["x2"], c, max_error_px=THRESHOLD, seed=3) for c in forms]
    for r in results[1:]:
        np.testing.assert_allclose(r["E"], results[0]["E"], atol=1e-12)
        np.testing.assert_array_equal(r["inlier_mask"], results[0]["inlier_mask"])
    with pytest.raises(ValueError, match="camera1"):
        cairn.estimate_essential(s["x1"], s["x2"], np.eye(2))
    with pytest.raises(ValueError, match="NOT_A_MODEL"):
        cairn.estimate_essential(s["x1"], s["x2"], ("NOT_A_MODEL", W, H, params))


# ------------------------------------------------------------------------------------------------------
# Homography


def transfer_px(Hm, x1, x2):
    h = np.column_stack([x1, np.ones(len(x1))]) @ Hm.T
    return np.linalg.norm(h[:, :2] / h[:, 2:3] - x2, axis=1)


@pytest.mark.parametrize("seed", SEEDS)
def test_homography_matches_opencv(seed):
    s = two_view_scene(seed, n=400, planar=True)
    r = cairn.estimate_homography(s["x1"], s["x2"], max_error_px=THRESHOLD, confidence=CONF, seed=seed)
    assert r["success"]
    Hcv, mcv = cv2.findHomography(s["x1"], s["x2"], cv2.RANSAC, THRESHOLD, maxIters=10000, confidence=CONF)
    truth = s["inlier"]
    ours = np.median(transfer_px(r["H"], s["x1c"][truth], s["x2c"][truth]))
    theirs = np.median(transfer_px(Hcv, s["x1c"][truth], s["x2c"][truth]))
    assert ours < 0.5, ours
    assert ours <= 1.5 * theirs + 0.05, (ours, theirs)
    # The symmetric transfer error of a 0.5 px-noisy true inlier exceeds 2 px now and then (both images
    # are noisy): the recall, and so the F1, is below that of F and E.
    assert f1(r["inlier_mask"], truth) >= 0.93
    assert f1(r["inlier_mask"], truth) >= f1(mcv.ravel().astype(bool), truth) - 0.02


# ------------------------------------------------------------------------------------------------------
# Absolute pose


def pnp_scene(seed, n=400, outliers=0.3):
    rng = np.random.default_rng(seed)
    centre = rng.normal(size=3)
    centre = 6.0 * centre / np.linalg.norm(centre)
    R, t = look_at(centre, target=rng.normal(scale=0.3, size=3))
    X, px = [], []
    while sum(len(p) for p in X) < n:
        P = rng.uniform(-2, 2, size=(n, 3))
        p, z = project(R, t, P)
        ok = (z > 0) & np.all((p >= 0) & (p < [W, H]), axis=1)
        X.append(P[ok])
        px.append(p[ok])
    X, px = np.concatenate(X)[:n], np.concatenate(px)[:n]
    px = px + rng.normal(scale=0.5, size=px.shape)
    px, inlier = add_outliers(rng, px, outliers)
    return X, px, inlier, R, t


@pytest.mark.parametrize("seed", SEEDS)
def test_absolute_pose_matches_truth_and_opencv(seed):
    X, px, truth, R, t = pnp_scene(seed)
    r = cairn.estimate_absolute_pose(px, X, K, max_error_px=THRESHOLD, confidence=CONF, seed=seed)
    assert r["success"]
    pose = r["cam_from_world"]
    assert pose["rotation"].shape == (4,) and pose["rotation_matrix"].shape == (3, 3)
    assert pose["translation"].shape == (3,)
    np.testing.assert_allclose(quat_to_matrix(pose["rotation"]), pose["rotation_matrix"], atol=1e-9)
    err = rot_err_deg(pose["rotation_matrix"], R)
    centre_err = np.linalg.norm(-pose["rotation_matrix"].T @ pose["translation"] + R.T @ t)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        X, px, K, None, iterationsCount=10000, reprojectionError=THRESHOLD, confidence=CONF
    )
    err_cv = rot_err_deg(cv2.Rodrigues(rvec)[0], R)
    assert err < 0.2, err
    assert err <= 2.0 * err_cv + 0.05, (err, err_cv)
    assert centre_err < 0.05, centre_err  # the camera is 6 units away
    assert f1(r["inlier_mask"], truth) >= 0.95
    mcv = np.zeros(len(px), dtype=bool)
    mcv[inl.ravel()] = True
    assert f1(r["inlier_mask"], truth) >= f1(mcv, truth) - 0.02
    # The pose reprojects its inliers within the threshold.
    p, z = project(pose["rotation_matrix"], pose["translation"], X[r["inlier_mask"]])
    assert np.all(z > 0)
    assert np.all(np.linalg.norm(p - px[r["inlier_mask"]], axis=1) <= THRESHOLD + 1e-6)


def test_absolute_pose_without_refinement_and_too_few_points():
    X, px, truth, R, t = pnp_scene(4)
    r = cairn.estimate_absolute_pose(px, X, K, max_error_px=THRESHOLD, refine=False)
    assert r["success"] and rot_err_deg(r["cam_from_world"]["rotation_matrix"], R) < 0.5
    none = cairn.estimate_absolute_pose(px[:2], X[:2], K)
    assert none["success"] is False and none["cam_from_world"] is None
    assert none["num_inliers"] == 0 and not none["inlier_mask"].any()


# ------------------------------------------------------------------------------------------------------
# Triangulation


def test_triangulate_two_views_matches_opencv():
    s = two_view_scene(5, outliers=0.0)
    (R1, t1), (R2, t2) = s["poses"]
    P1 = K @ np.column_stack([R1, t1])
    P2 = K @ np.column_stack([R2, t2])
    Xh = cv2.triangulatePoints(P1, P2, s["x1"].T.copy(), s["x2"].T.copy())
    Xcv = (Xh[:3] / Xh[3]).T
    poses = [np.column_stack([R1, t1]), np.column_stack([R2, t2])]
    r = cairn.triangulate(poses, np.stack([s["x1"], s["x2"]]), K)
    X = r["points3D"]
    assert X.shape == (len(s["x1"]), 3) and r["valid"].all()
    ours = np.median(np.linalg.norm(X - s["X"], axis=1))
    theirs = np.median(np.linalg.norm(Xcv - s["X"], axis=1))
    assert ours < 0.02, ours  # 0.5 px noise on points 5 units away
    assert ours <= 1.2 * theirs + 1e-4, (ours, theirs)
    # The linear DLT alone (no refinement) agrees with OpenCV's linear triangulation.
    lin = cairn.triangulate(poses, [s["x1"], s["x2"]], [K, K], refine=False)["points3D"]
    assert np.median(np.linalg.norm(lin - Xcv, axis=1)) < 1e-3


def test_triangulate_many_views_and_normalised_coordinates():
    rng = np.random.default_rng(9)
    X = rng.uniform(-1, 1, size=(50, 3))
    poses, obs = [], []
    for a in np.linspace(0, np.pi / 2, 4):
        R, t = look_at(5.0 * np.array([np.cos(a), np.sin(a), 0.5]))
        Xc = X @ R.T + t
        poses.append({"rotation_matrix": R, "translation": t})
        obs.append(Xc[:, :2] / Xc[:, 2:3])  # exact, normalised
    r = cairn.triangulate(poses, np.stack(obs))
    np.testing.assert_allclose(r["points3D"], X, atol=1e-8)
    assert r["valid"].all()
    # A point behind the cameras is not valid.
    cams = [np.column_stack([np.eye(3), [0, 0, -1.0]]), np.column_stack([np.eye(3), [-1.0, 0, -1.0]])]
    obs = [np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]])]
    assert not cairn.triangulate(cams, obs)["valid"][0]


# ------------------------------------------------------------------------------------------------------
# Bad input


def test_bad_shapes_raise_value_error_naming_the_argument():
    x = np.zeros((20, 2))
    with pytest.raises(ValueError, match="points1"):
        cairn.estimate_fundamental(np.zeros((20, 3)), x)
    with pytest.raises(ValueError, match="points2"):
        cairn.estimate_homography(x, np.zeros(40))
    with pytest.raises(ValueError, match="points2"):
        cairn.estimate_fundamental(x, np.zeros((19, 2)))
    with pytest.raises(ValueError, match="points3D"):
        cairn.estimate_absolute_pose(x, np.zeros((20, 2)), K)
    with pytest.raises(ValueError, match="points1"):
        cairn.estimate_fundamental([["a", "b"]] * 20, x)
    with pytest.raises(ValueError, match="points1"):
        cairn.estimate_fundamental(np.full((20, 2), np.nan), x)
    with pytest.raises(ValueError, match="max_error_px"):
        cairn.estimate_fundamental(x, x, max_error_px=-1.0)
    with pytest.raises(ValueError, match="confidence"):
        cairn.estimate_homography(x, x, confidence=1.5)
    with pytest.raises(ValueError, match="method"):
        cairn.estimate_fundamental(x, x, method="9pt")
    with pytest.raises(ValueError, match="points2D"):
        cairn.triangulate([np.eye(3, 4), np.eye(3, 4)], np.zeros((3, 5, 2)))
    with pytest.raises(ValueError, match="cams_from_world"):
        cairn.triangulate([np.eye(3, 4)], np.zeros((1, 5, 2)))
    with pytest.raises(ValueError, match="cams_from_world"):
        cairn.triangulate([np.ones((3, 4)), np.eye(3, 4)], np.zeros((2, 5, 2)))


def test_no_model_is_a_report_not_an_exception():
    x = np.random.default_rng(0).uniform(0, 100, size=(5, 2))
    r = cairn.estimate_fundamental(x, x + 1)
    assert r["success"] is False and r["F"] is None
    assert r["num_inliers"] == 0 and r["inlier_mask"].shape == (5,)
    r = cairn.estimate_essential(x[:4], x[:4], K)
    assert r["success"] is False and r["E"] is None and r["cam2_from_cam1"] is None


def test_docstrings():
    for f in [cairn.estimate_fundamental, cairn.estimate_essential, cairn.estimate_homography,
              cairn.estimate_absolute_pose, cairn.triangulate]:
        assert f.__doc__ and ("inlier" in f.__doc__ or "Triangulates" in f.__doc__), f
        assert f.__text_signature__ and "seed" in f.__text_signature__ or f is cairn.triangulate
