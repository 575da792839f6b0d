import torch

from kgs4d.data import BuiltinSceneConfig, frame_pixels, load_dnerf, load_scene, make_builtin_scene


def test_builtin_scene_reads_back_through_the_dnerf_loader(tmp_path):
    config = BuiltinSceneConfig(resolution=16, n_train=4, n_val=1, n_test=2, supersample=1)
    root = make_builtin_scene(tmp_path / "scene", config)
    scene = load_dnerf(root)
    assert (len(scene.train), len(scene.val), len(scene.test)) == (4, 1, 2)
    assert [f.time for f in scene.train] == [0.0, 1 / 3, 2 / 3, 1.0]
    frame = scene.train[0]
    assert (frame.width, frame.height) == (16, 16)
    assert frame_pixels(frame).shape == (16, 16, 4)
    torch.testing.assert_close(frame.K[0, 0], torch.tensor(config.focal()))
    # The cameras look at the origin: it projects to the image centre.
    origin = frame.viewmat @ torch.tensor([0.0, 0.0, 0.0, 1.0])
    uv = frame.K @ origin[:3]
    torch.testing.assert_close(uv[:2] / uv[2], torch.tensor([8.0, 8.0]), atol=1e-3, rtol=0)
    assert load_scene(root).train[0].time == 0.0
