import pytest

import kgs4d.data
from kgs4d.data import FORMATS, detect_format, load_dnerf, load_scene
from tests.data.dataset_writers import write_dnerf, write_hypernerf, write_panoptic


def test_load_scene_detects_each_format(tmp_path):
    writers = {"dnerf": write_dnerf, "hypernerf": write_hypernerf, "panoptic": write_panoptic}
    for name, write in writers.items():
        root = write(tmp_path / name)
        assert detect_format(root) == name
        scene = load_scene(root, cache=False, downscale=2)
        assert scene.root == root and len(scene.train) > 0 and scene.train[0].image is None
        assert scene.train[0].downscale == 2 or scene.train[0].image_path.parent.name == "2x"


def test_load_scene_with_explicit_format_and_options(tmp_path):
    root = write_dnerf(tmp_path / "scene")
    scene = load_scene(root, format="dnerf", background="random")
    assert scene.background == "random" and len(scene.train) == 3
    with pytest.raises(ValueError, match="unknown dataset format 'blender'"):
        load_scene(root, format="blender")
    with pytest.raises(TypeError):
        load_scene(root, no_such_option=1)


def test_registry_accepts_a_new_format(tmp_path, monkeypatch):
    root = write_dnerf(tmp_path / "scene")
    (root / "transforms_train.json").rename(root / "marker.json")
    monkeypatch.setitem(FORMATS, "custom", (lambda r: (r / "marker.json").is_file(), lambda r, **kw: "loaded"))
    assert detect_format(root) == "custom" and load_scene(root) == "loaded"
    assert callable(FORMATS["dnerf"][0]) and FORMATS["dnerf"][1] is load_dnerf
    assert kgs4d.data.formats.FORMATS is FORMATS
