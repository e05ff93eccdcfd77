"""The Python package against the CLI: same engine, same bytes."""

import json
import threading
import time

import numpy as np
import pytest
from PIL import Image

import sphere
from conftest import run_cli

SEQ = sphere.DEMO_SEQUENCE


def label_file(root, frame):
    return root / "sequences" / SEQ / "predictions" / f"{frame:06d}.label"


def test_demo_frame_equals_the_cli_byte_for_byte(engine, demo_root, cli_demo, tmp_path):
    # `sphere demo` runs stereo depth (camera-only), as load_frame does by default.
    frame = sphere.load_frame(demo_root, SEQ, 0)
    assert frame.sequence == SEQ and frame.frame == 0
    pred = engine.run(frame)
    assert pred.labels.shape == (256, 256, 32) and pred.labels.dtype == np.uint8
    ours = tmp_path / "000000.label"
    pred.save(ours)
    theirs = label_file(cli_demo, 0)
    assert ours.read_bytes() == theirs.read_bytes()
    # The labels array is the file's classes.
    raw = np.fromfile(theirs, dtype="<u2").reshape(256, 256, 32)
    occupied = pred.labels != 0
    assert occupied.sum() > 1000
    assert np.array_equal(raw != 0, occupied)


def test_a_sequence_through_the_loader_equals_sphere_complete(demo_root, tmp_path):
    # Velodyne depth this time, every frame of the sequence, one engine in order.
    out = tmp_path / "cli"
    run_cli(
        "complete", "--data", str(demo_root), "--sequences", SEQ,
        "--all-frames", "--depth", "velodyne", "--out", str(out),
    )
    loader = sphere.FrameLoader(demo_root, depth="velodyne")
    assert loader.depth == "velodyne" and loader.sequences == [SEQ]
    frames = loader.frames(SEQ, all_frames=True)
    assert frames == [0, 1, 2]
    assert loader.frames(SEQ) == [0]  # the frames with voxel ground truth
    engine = sphere.Engine()
    for f in frames:
        pred = engine.run(loader.load(SEQ, f))
        mine = tmp_path / "py" / f"{f:06d}.label"
        pred.save(mine)
        assert mine.read_bytes() == label_file(out, f).read_bytes(), f"frame {f}"


def test_arrays_in_equal_the_loaded_frame(engine, demo_root):
    frame = sphere.load_frame(demo_root, SEQ, 1, depth="velodyne")
    from_frame = engine.run(frame)
    images, calib, points = frame.images, frame.calib, frame.points
    assert images[0].shape == (370, 1220, 3) or images[0].shape[2] == 3
    assert points.dtype == np.float32 and points.shape[1] == 4
    from_arrays = engine.run(images=images, calib=calib, points=points)
    assert np.array_equal(from_arrays.labels, from_frame.labels)
    # calib as the file's path, the image alone instead of a list.
    calib_txt = demo_root / "sequences" / SEQ / "calib.txt"
    again = engine.run(images=images[0], calib=str(calib_txt), points=points)
    assert np.array_equal(again.labels, from_frame.labels)
    assert np.array_equal(again.anchors, from_frame.anchors)
    for key in ("mean", "scale", "rotation", "opacity", "class"):
        assert np.array_equal(again.gaussians[key], from_frame.gaussians[key]), key


def test_depth_and_right_arrays_equal_the_loader_sources(engine, demo_root):
    seq = demo_root / "sequences" / SEQ
    frame = sphere.load_frame(demo_root, SEQ, 0, depth=str(demo_root))  # depth/NNNNNN.png
    by_folder = engine.run(frame)
    png = np.array(Image.open(seq / "depth" / "000000.png")).astype(np.uint16)
    by_array = engine.run(images=frame.images, calib=frame.calib, depth=png)
    assert np.array_equal(by_array.labels, by_folder.labels)
    metres = (png.astype(np.float32) / np.float32(256.0))
    by_metres = engine.run(images=frame.images, calib=frame.calib, depth=metres)
    assert np.array_equal(by_metres.labels, by_folder.labels)

    stereo_frame = sphere.load_frame(demo_root, SEQ, 0, depth="stereo")
    by_stereo = engine.run(stereo_frame)
    right = np.array(Image.open(seq / "image_3" / "000000.png").convert("RGB"))
    by_right = engine.run(images=frame.images, calib=frame.calib, right=right)
    assert np.array_equal(by_right.labels, by_stereo.labels)
    assert not np.array_equal(by_right.labels, by_folder.labels)


def test_prediction_fields(engine, demo_root):
    pred = engine.run(sphere.load_frame(demo_root, SEQ, 0))
    cfg = engine.config
    k = cfg["anchors"]
    assert pred.anchors.shape == (k,) and pred.anchors.dtype == np.uint32
    assert pred.anchor_scores.shape == (k,)
    # By descending similarity.
    assert np.all(np.diff(pred.anchor_scores) <= 0)
    g = pred.gaussians
    assert g["mean"].shape == (k, 3) and g["rotation"].shape == (k, 4)
    assert g["class"].dtype == np.uint8 and g["class"].max() < cfg["classes"]
    assert np.all(g["opacity"] >= 0) and np.all(g["opacity"] <= 1)
    assert pred.fov_mask.shape == tuple(cfg["feature_grid"])
    assert 0 < pred.fov_mask.mean() < 1
    assert pred.logits is None
    assert set(pred.timings) >= {"image encoder", "voxel branch", "total"}
    assert pred.timings["total"] > 0


def test_logits_argmax_is_the_labels(demo_root):
    # Small's logits are 2 x 167 MB: over llvmpipe's 128 MiB binding limit, so on the
    # cpu backend (no limit).
    engine = sphere.Engine(backend="cpu", logits=True)
    pred = engine.run(sphere.load_frame(demo_root, SEQ, 0, depth="velodyne"))
    cfg = engine.config
    assert pred.logits.shape == (cfg["classes"], *cfg["output_grid"])
    assert pred.logits.dtype == np.float32
    assert np.array_equal(pred.logits.argmax(axis=0).astype(np.uint8), pred.labels)


def test_evaluate_equals_sphere_eval(demo_root, cli_demo, tmp_path):
    run_cli(
        "eval", "--gt", str(cli_demo / "input"), "--pred", str(cli_demo),
        "--sequences", SEQ, "--out", str(tmp_path),
    )
    cli = json.loads((tmp_path / "scores.json").read_text())
    ours = sphere.evaluate(cli_demo / "input", cli_demo, sequences=[SEQ])
    assert ours == cli
    assert ours["depth_source"] == "stereo" and ours["frames"] == 1
    assert 0 < ours["miou"] < 1 and 0 < ours["sc_iou"] < 1


def test_stereo_equals_sphere_stereo(demo_root, tmp_path):
    seq = demo_root / "sequences" / SEQ
    left = np.array(Image.open(seq / "image_2" / "000000.png").convert("RGB"))
    right = np.array(Image.open(seq / "image_3" / "000000.png").convert("RGB"))
    depth = sphere.stereo(left, right, seq / "calib.txt")
    assert depth.shape == left.shape[:2] and depth.dtype == np.float32
    assert 0.3 < (depth > 0).mean() < 1.0
    run_cli(
        "stereo", "--data", str(demo_root), "--sequences", SEQ, "--out", str(tmp_path),
        "--frames", "0", "--write", "depth",
    )
    png = np.array(Image.open(tmp_path / "sequences" / SEQ / "depth" / "000000.png"))
    # The PNG stores metres x 256 rounded half away from zero.
    ours = np.clip(np.floor(depth * np.float32(256.0) + 0.5), 0, 65535).astype(np.uint16)
    assert np.array_equal(ours, png.astype(np.uint16))


def test_render_pictures(engine, demo_root):
    pred = engine.run(sphere.load_frame(demo_root, SEQ, 0))
    colours = sphere.palette()
    assert colours.shape == (20, 3) and sphere.classes()[0] == "empty"
    bev = sphere.render(pred, view="bev")
    assert bev.dtype == np.uint8 and bev.shape == (512, 512, 3)
    # Columns with a voxel are drawn in their class colour shaded by height (the
    # prediction covers nearly every column with ground), the rest in the background.
    background = np.all(bev == [24, 24, 28], axis=2)  # the empty columns' colour
    assert 1 - background.mean() > 0.5
    assert len(np.unique(bev.reshape(-1, 3), axis=0)) > 10
    gt = demo_root / "sequences" / SEQ / "voxels" / "000000.label"
    both = sphere.render(pred, view="bev", mode="side-by-side", gt=gt)
    assert both.shape == (512, 512 * 2 + 16, 3)
    overlay = sphere.render(pred, view="image")
    assert overlay.shape == (370, 1220, 3) or overlay.shape[2] == 3
    scene = sphere.render(pred, view="scene", width=320, height=200, flat=True)
    assert scene.shape == (200, 320, 3)
    # Flat shading draws the palette's colours exactly: the road's among them.
    road = colours[sphere.classes().index("road")]
    assert np.all(scene.reshape(-1, 3) == road, axis=1).mean() > 0.01
    with_gaussians = sphere.render(pred, view="scene", width=320, height=200, gaussians=True)
    assert not np.array_equal(with_gaussians, scene)
    # A plain label grid draws the same top view.
    assert np.array_equal(sphere.render(pred.labels, view="bev"), bev)


def test_the_gil_is_released_while_the_engine_runs(engine, demo_root):
    frame = sphere.load_frame(demo_root, SEQ, 0, depth="velodyne")
    ticks = 0
    done = threading.Event()

    def run():
        engine.run(frame)
        done.set()

    t = threading.Thread(target=run)
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    elapsed = time.perf_counter() - start
    # With the GIL held for the whole run this loop would not tick at all meanwhile.
    assert elapsed > 0.05 and ticks > 20, (elapsed, ticks)
