"""Radiance fields from Python on the NeRF synthetic lego scene (../shared/data/nerf-synthetic-lego) at 1/8
resolution (100 x 100): a short training run whose validation PSNR rises, a resumed run, renders of the
right size, held-out scores, and a progress callback that stops training with an exception after the
checkpoint is written. About 50 s on 2 cores, most of it the two short runs of the shared fixture.

Measured (2 cores, seed 0, 8192 samples per step): validation PSNR 9.8 dB at step 10, 16.8 dB at step 100.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import cairn
from conftest import dataset
from cairn import nerf

# The 100 x 100 training views: a short run shows the field learning in seconds.
FAST = dict(downscale=8, samples_per_step=8192, ckpt_every=1000, seed=0, threads=2)

@pytest.fixture(scope="module")
def lego():
    return dataset("nerf-synthetic-lego")


@pytest.fixture(scope="module")
def trained(lego, tmp_path_factory):
    """Ten steps, then resumed to a hundred, each ending with a validation render."""
    out = tmp_path_factory.mktemp("lego")
    early = nerf.train(lego, out, steps=10, val_every=10, **FAST)
    late = nerf.train(lego, out, steps=100, val_every=100, resume=True, **FAST)
    return out, early, late


def look_at(centre):
    z = -centre / np.linalg.norm(centre)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return np.column_stack([R, -R @ centre])


def test_training_raises_the_validation_psnr(trained):
    out, early, late = trained
    assert early["steps"] == 10 and late["steps"] == 100
    assert not early["interrupted"] and not late["interrupted"]
    assert late["resumed_from_step"] == 10 and early["resumed_from_step"] is None
    assert late["trained_seconds"] > early["trained_seconds"] > 0
    assert Path(late["checkpoint"]) == out / "checkpoint.bin" and Path(late["checkpoint"]).is_file()
    for f in ["config.json", "progress.csv", "val/step_000010.png", "val/step_000100.png", "report/index.html"]:
        assert (out / f).is_file(), f
    # The held-out view: 9.8 dB after 10 steps, 16.8 dB after 100 (measured); floors below those.
    assert early["validation_psnr"] is not None and late["validation_psnr"] is not None
    assert late["validation_psnr"] > 14.0, late
    assert late["validation_psnr"] > early["validation_psnr"] + 4.0, (early, late)
    assert late["psnr"] > early["psnr"]
    config = json.loads((out / "config.json").read_text())
    assert config  # the run's model config, as `cairn nerf train` writes it


def test_render_returns_images_of_the_camera_size(trained):
    out, _, late = trained
    K = np.array([[60.0, 0.0, 40.0], [0.0, 60.0, 30.0], [0.0, 0.0, 1.0]])  # 80 x 60
    pose = look_at(np.array([3.5, 0.5, 2.0]))
    image = nerf.render(late["checkpoint"], (K, pose))
    assert isinstance(image, np.ndarray)
    assert image.shape == (60, 80, 3) and image.dtype == np.float32
    assert np.all((image >= 0) & (image <= 1))
    # The object is in the middle; the border is the white background.
    assert image[25:35, 35:45].mean() < image[:5].mean()
    # Several pairs give a list; the same view renders the same.
    images = nerf.render(late["checkpoint"], [(K, pose), (("SIMPLE_PINHOLE", 20, 10, [15.0, 10.0, 5.0]), pose)])
    assert [im.shape for im in images] == [(60, 80, 3), (10, 20, 3)]
    np.testing.assert_array_equal(images[0], image)


def test_evaluate_scores_held_out_views(trained, lego, tmp_path):
    out, _, late = trained
    # Three of the test views (with images), through a transforms file naming them by absolute path.
    test = json.loads((lego / "transforms_test.json").read_text())
    frames = [f for f in test["frames"] if f["file_path"] in ("./test/r_0", "./test/r_8", "./test/r_16")]
    for f in frames:
        f["file_path"] = str(lego / f["file_path"][2:])
    cams = tmp_path / "transforms_three.json"
    cams.write_text(json.dumps({"camera_angle_x": test["camera_angle_x"], "frames": frames}))
    scores = nerf.evaluate(late["checkpoint"], cameras=cams)
    assert [f["name"] for f in scores["frames"]] == ["r_0", "r_8", "r_16"]
    # A field trained for 100 steps is far from converged but well above an untrained one (about 10 dB).
    assert 13.0 < scores["mean_psnr"] < 40.0
    assert 0.0 < scores["mean_ssim"] <= 1.0
    images = nerf.render(late["checkpoint"], cams)
    assert len(images) == 3 and images[0].shape == (100, 100, 3)  # the training downscale


def test_a_callback_exception_stops_training_after_the_checkpoint(lego, tmp_path):
    seen = []

    def progress(stage, done, total, message):
        if stage == "training" and message is None:
            seen.append(done)
            if done >= 3:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        nerf.train(lego, tmp_path, steps=1000, val_every=0, progress=progress, **FAST)
    assert 3 in seen and max(seen) < 10  # it stopped within a few steps, not at 1000
    ckpt = tmp_path / "checkpoint.bin"
    assert ckpt.is_file()
    # The checkpoint is complete: it renders.
    image = nerf.render(ckpt, (np.array([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]), look_at(np.array([4.0, 0, 2]))))
    assert image.shape == (16, 16, 3)


def test_bad_arguments():
    with pytest.raises(ValueError, match="model"):
        nerf.train("/nonexistent", "/tmp/unused", model="bogus")
    with pytest.raises(ValueError, match="time_budget_min"):
        nerf.train("/nonexistent", "/tmp/unused", time_budget_min=-1.0)
    with pytest.raises(FileNotFoundError):
        nerf.render("/nonexistent/checkpoint.bin", (np.eye(3), np.eye(3, 4)))
    assert callable(cairn._cairn.nerf_train) and "cairn nerf train" in cairn._cairn.nerf_train.__doc__
