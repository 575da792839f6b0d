from __future__ import annotations

import pytest
import torch
from kornia.core.exceptions import DeviceError, ShapeError, TypeCheckError, ValueCheckError

from kgs4d.rasterize import rasterization

from .conftest import random_scene


def _scene(**edits):
    s = random_scene(0, n=6, c=2)
    s.update(edits)
    return s


def _run(scene, **options):
    return rasterization(**scene, width=23, height=19, **options)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("means", torch.zeros(6, 2)),
        ("quats", torch.zeros(6, 3)),
        ("scales", torch.zeros(6, 3, 1)),
        ("opacities", torch.zeros(6, 1)),
        ("viewmats", torch.zeros(2, 3, 4)),
        ("Ks", torch.zeros(2, 4, 4)),
        ("colors", torch.zeros(6)),
    ],
)
def test_wrong_shapes(name, value):
    with pytest.raises(ShapeError, match=name):
        _run(_scene(**{name: value.double()}))


def test_mismatched_n_c_and_batch():
    s = _scene()
    with pytest.raises(ShapeError, match="quats"):
        _run(_scene(quats=s["quats"][:5]))
    with pytest.raises(ShapeError, match="Ks"):
        _run(_scene(Ks=s["Ks"][:1]))
    with pytest.raises(ShapeError, match="colors"):
        _run(_scene(colors=s["colors"][:4]))
    with pytest.raises(ShapeError, match="colors"):
        _run(_scene(colors=s["colors"][None].expand(3, -1, -1)))
    with pytest.raises(ShapeError, match="backgrounds"):
        _run(_scene(), backgrounds=torch.zeros(3, 3, dtype=torch.float64))
    with pytest.raises(ShapeError, match="batch"):
        _run(_scene(viewmats=s["viewmats"][None]))
    with pytest.raises(ShapeError, match="SH bases"):
        _run(_scene(colors=torch.zeros(6, 4, 3, dtype=torch.float64)), sh_degree=2)


def test_wrong_dtypes_and_types():
    s = _scene()
    with pytest.raises(TypeCheckError, match="means"):
        _run(_scene(means=s["means"].long()))
    with pytest.raises(TypeCheckError, match="opacities"):
        _run(_scene(opacities=s["opacities"].float()))
    with pytest.raises(TypeCheckError, match="quats"):
        _run(_scene(quats=s["quats"].tolist()))


def test_devices():
    s = _scene()
    with pytest.raises(DeviceError, match="scales"):
        _run(_scene(scales=s["scales"].to("meta")))


@pytest.mark.parametrize(
    "options",
    [
        {"width": 0},
        {"height": 2.5},
        {"tile_size": -1},
        {"render_mode": "RGBD"},
        {"rasterize_mode": "aa"},
        {"radius_mode": "5sigma"},
        {"sh_degree": 4},
    ],
)
def test_bad_options(options):
    size = {"width": options.pop("width", 23), "height": options.pop("height", 19)}
    with pytest.raises(ValueCheckError):
        rasterization(**_scene(), **size, **options)


@pytest.mark.parametrize(
    "options",
    [
        {"packed": True},
        {"sparse_grad": True},
        {"absgrad": True},
        {"distributed": True},
        {"camera_model": "fisheye"},
        {"channel_chunk": 8},
        {"segmented": True},
        {"with_ut": True},
        {"with_eval3d": True},
        {"covars": torch.zeros(6, 3, 3)},
        {"radial_coeffs": torch.zeros(2, 6)},
    ],
)
def test_unsupported_options(options):
    with pytest.raises(NotImplementedError, match=next(iter(options))):
        _run(_scene(), **options)


def test_keyword_only():
    s = _scene()
    with pytest.raises(TypeError):
        rasterization(*s.values(), 23, 19, 0.01)
