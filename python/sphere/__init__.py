"""sphere: SPHERE camera-based 3D semantic scene completion, from Python.

The engine runs the SPHERE network (ACM MM 2025) as WGSL compute shaders on any GPU
wgpu reaches (Vulkan, Metal, DX12; llvmpipe in software) or on its plain Rust CPU
references, with no CUDA and no PyTorch. Arrays go in and come out as numpy arrays.

Quick start (the embedded ``small`` model on the embedded demo sequence)::

    import sphere

    root = sphere.write_demo("sphere-demo-data")
    engine = sphere.Engine()                     # weights=None: the embedded model
    frame = sphere.load_frame(root, "00", 0)     # as `sphere complete` reads it
    pred = engine.run(frame)
    pred.labels.shape                            # (256, 256, 32), uint8 classes
    picture = sphere.render(pred, view="bev")    # uint8 (H, W, 3)

Or from your own arrays::

    pred = engine.run(images=[left], calib={"P2": p2, "Tr": tr}, points=scan)

Errors from the engine raise :class:`SphereError` (a ``RuntimeError``) with the
engine's message; bad arguments raise ``ValueError`` naming the argument; missing
files raise ``FileNotFoundError``. The GIL is released while the engine, the stereo
matcher, the loader, the metrics and the renderer work.
"""

from ._sphere import (
    DEMO_SEQUENCE,
    HAS_EMBEDDED_MODEL,
    Engine,
    Frame,
    FrameLoader,
    Prediction,
    SphereError,
    classes,
    evaluate,
    load_frame,
    palette,
    render,
    stereo,
    write_demo,
)

__all__ = [
    "DEMO_SEQUENCE",
    "HAS_EMBEDDED_MODEL",
    "Engine",
    "Frame",
    "FrameLoader",
    "Prediction",
    "SphereError",
    "classes",
    "evaluate",
    "load_frame",
    "palette",
    "render",
    "stereo",
    "write_demo",
]
