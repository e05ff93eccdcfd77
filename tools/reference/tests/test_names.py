"""state_dict keys == the safetensors names of SPEC section 5."""
import pytest

from sphere_ref import SPHERE, load_config

BN = ("weight", "bias", "running_mean", "running_var")


def spec_names(cfg):
    n = []
    bn = lambda p: [f"{p}.{s}" for s in BN]  # noqa: E731
    n += ["image.stem.conv.weight"] + bn("image.stem.bn")
    for li, blocks in zip((1, 2, 3), cfg.backbone_blocks):
        for i in range(blocks):
            for k in (1, 2, 3):
                n += [f"image.layer{li}.{i}.conv{k}.weight"] + bn(f"image.layer{li}.{i}.bn{k}")
        n += [f"image.layer{li}.0.downsample.conv.weight"] + bn(f"image.layer{li}.0.downsample.bn")
    n += ["image.fpn.lateral.weight", "image.fpn.lateral.bias",
          "image.fpn.out.weight", "image.fpn.out.bias"]
    for k in (1, 2):
        n += [f"depth.conv{k}.weight"] + bn(f"depth.bn{k}")
    n += ["lift.fuse.weight", "lift.fuse.bias"]
    for k in (1, 2):
        n += [f"voxel.block1.conv{k}.weight"] + bn(f"voxel.block1.bn{k}")
    for d in (1, 2):
        for k in (1, 2):
            n += [f"voxel.down{d}.conv{k}.weight"] + bn(f"voxel.down{d}.bn{k}")
        n += [f"voxel.down{d}.shortcut.conv.weight"] + bn(f"voxel.down{d}.shortcut.bn")
    for k in (0, 1, 2):
        n += [f"voxel.lateral{k}.weight", f"voxel.lateral{k}.bias"]
    n += ["voxel.out.conv.weight"] + bn("voxel.out.bn")
    for p in ("xy", "yz", "zx"):
        for k in (1, 2):
            n += [f"tpv.{p}.conv{k}.weight"] + bn(f"tpv.{p}.bn{k}")
    n += ["tpv.weight.weight", "tpv.weight.bias"]
    n += ["gs.fc1.weight", "gs.fc1.bias", "gs.fc2.weight", "gs.fc2.bias"]
    n += ["ssh.expand.weight", "ssh.expand.bias"]
    n += ["head.norm.weight", "head.norm.bias", "head.linear.weight", "head.linear.bias"]
    return n


@pytest.mark.parametrize("name", ["tiny", "small", "full"])
def test_state_dict_names_equal_spec(name):
    cfg = load_config(name)
    model = SPHERE(cfg)
    keys = list(model.state_dict().keys())
    expected = spec_names(cfg)
    assert len(keys) == len(set(keys))
    assert sorted(keys) == sorted(expected)


def test_shapes_follow_spec():
    cfg = load_config("tiny")
    sd = SPHERE(cfg).state_dict()
    C, N, w = cfg.channels, cfg.classes, cfg.backbone_width
    assert sd["image.stem.conv.weight"].shape == (w, 3, 7, 7)
    assert sd["image.fpn.lateral.weight"].shape == (C, 16 * w, 1, 1)
    assert sd["image.fpn.out.weight"].shape == (C, C, 3, 3)
    assert sd["depth.conv1.weight"].shape == (8, 1, 3, 3, 3)
    assert sd["lift.fuse.weight"].shape == (C, C + 8, 1, 1, 1)
    assert sd["voxel.down1.shortcut.conv.weight"].shape == (C, C, 1, 1, 1)
    assert sd["tpv.xy.conv1.weight"].shape == (C, C, 3, 3)
    assert sd["tpv.weight.weight"].shape == (3, C, 1, 1, 1)
    assert sd["gs.fc2.weight"].shape == (11, C)
    assert sd["ssh.expand.weight"].shape == (N * (cfg.sh_degree + 1) ** 2, C)
    assert sd["head.linear.weight"].shape == (N, C)


def test_strict_reload_roundtrip(tmp_path):
    from sphere_ref import st
    from sphere_ref.init import build
    cfg = load_config("tiny")
    m = build(cfg, 3)
    p = tmp_path / "w.safetensors"
    st.save({k: v.float() for k, v in m.state_dict().items()}, str(p), {"sphere.config": cfg.to_json(), "sphere.format": "1"})
    t, meta = st.load(str(p))
    m2 = SPHERE(cfg)
    m2.load_state_dict(t, strict=True)
    for k, v in m.state_dict().items():
        assert torch_equal(v, m2.state_dict()[k])
    assert meta["sphere.format"] == "1"


def torch_equal(a, b):
    import torch
    return torch.equal(a, b)
