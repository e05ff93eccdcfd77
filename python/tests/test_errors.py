"""Bad input raises ValueError naming the argument; engine errors carry the Rust message."""

import numpy as np
import pytest

import sphere

SEQ = sphere.DEMO_SEQUENCE


@pytest.fixture(scope="module")
def frame(demo_root):
    return sphere.load_frame(demo_root, SEQ, 0, depth="velodyne")


def run(engine, frame, **overrides):
    args = dict(images=frame.images, calib=frame.calib, points=frame.points)
    args.update(overrides)
    return engine.run(**args)


def test_wrong_image_dtype(engine, frame):
    with pytest.raises(ValueError, match=r"images\[0\]: expected dtype uint8, got float32"):
        run(engine, frame, images=[frame.images[0].astype(np.float32)])


def test_wrong_image_shape(engine, frame):
    with pytest.raises(ValueError, match=r"images\[0\]: expected shape \(H, W, 3\), got \[\d+, \d+\]"):
        run(engine, frame, images=[frame.images[0][:, :, 0].copy()])


def test_non_contiguous_image(engine, frame):
    strided = frame.images[0][:, ::-1]
    with pytest.raises(ValueError, match=r"images\[0\]: the array is not C-contiguous"):
        run(engine, frame, images=[strided])


def test_too_few_images_for_the_model(engine, frame):
    with pytest.raises(ValueError, match=r"images: 2 images given; the model reads 1"):
        run(engine, frame, images=[frame.images[0], frame.images[0]])


def test_image_smaller_than_the_crop(engine, frame):
    with pytest.raises(sphere.SphereError, match=r"image is 100x50 pixels"):
        run(engine, frame, images=[np.zeros((50, 100, 3), np.uint8)])


def test_nan_points(engine, frame):
    points = frame.points.copy()
    points[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"points: point 7 has a non-finite value \(NaN\) in column 2"):
        run(engine, frame, points=points)


def test_points_dtype_and_shape(engine, frame):
    with pytest.raises(ValueError, match=r"points: expected dtype float32, got float64"):
        run(engine, frame, points=frame.points.astype(np.float64))
    with pytest.raises(ValueError, match=r"points: expected shape \(N, 4\)"):
        run(engine, frame, points=frame.points[:, :3].copy())
    with pytest.raises(ValueError, match=r"points: expected a numpy array, got list"):
        run(engine, frame, points=[[0.0, 0.0, 0.0, 0.0]])


def test_calib_without_tr(engine, frame, tmp_path):
    no_tr = {k: v for k, v in frame.calib.items() if k != "Tr"}
    with pytest.raises(ValueError, match=r"calib: calib \(dict\): no Tr"):
        run(engine, frame, calib=no_tr)
    txt = tmp_path / "calib.txt"
    txt.write_text(
        "".join(f"{k}: " + " ".join(map(str, v.ravel())) + "\n" for k, v in no_tr.items())
    )
    with pytest.raises(ValueError, match=r"calib: .*calib.txt: no Tr"):
        run(engine, frame, calib=txt)


def test_bad_calib_values(engine, frame):
    calib = dict(frame.calib)
    calib["P2"] = np.zeros((2, 4))
    with pytest.raises(ValueError, match=r"calib\[\"P2\"\]: expected shape \(3, 4\)"):
        run(engine, frame, calib=calib)
    calib = dict(frame.calib)
    calib["P9"] = calib["P2"]
    with pytest.raises(ValueError, match=r"calib: unknown key \"P9\""):
        run(engine, frame, calib=calib)


def test_two_depth_sources(engine, frame):
    with pytest.raises(ValueError, match=r"at most one depth source"):
        run(engine, frame, depth=np.zeros((370, 1220), np.uint16))


def test_depth_dtype(engine, frame):
    with pytest.raises(ValueError, match=r"depth: expected dtype uint16 or float32, got int32"):
        run(engine, frame, points=None, depth=np.zeros((370, 1220), np.int32))


def test_frame_and_arrays_together(engine, frame):
    with pytest.raises(ValueError, match=r"give either a Frame or images="):
        engine.run(frame, images=frame.images)


def test_unknown_backend_and_precision():
    with pytest.raises(ValueError, match=r"backend: \"tpu\" is not one of auto, gpu, cpu"):
        sphere.Engine(backend="tpu")
    with pytest.raises(ValueError, match=r"precision: \"f8\" is not one of f32, f16"):
        sphere.Engine(precision="f8")


def test_missing_weights_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope.safetensors"):
        sphere.Engine(weights=tmp_path / "nope.safetensors")


def test_dataset_root_in_neither_layout(tmp_path):
    with pytest.raises(sphere.SphereError, match=r"a dataset root in neither layout"):
        sphere.load_frame(tmp_path, "00", 0)
    with pytest.raises(FileNotFoundError, match=r"absent: no such dataset directory"):
        sphere.evaluate(tmp_path / "absent")


def test_unknown_sequence(demo_root):
    loader = sphere.FrameLoader(demo_root, depth="none")
    with pytest.raises(ValueError, match=r"sequence: .*sequences/07: no such sequence \(this root has: 00\)"):
        loader.load("07", 0)
