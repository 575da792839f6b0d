"""Write tiny datasets in each supported format for the tests (no shared data needed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

FOV = 0.6911112070083618


def look_at_c2w(eye: np.ndarray) -> np.ndarray:
    """An OpenGL camera-to-world matrix at ``eye`` looking at the origin with world z up."""
    forward = -eye / np.linalg.norm(eye)  # the camera looks along -z, so z_cam = -forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, up, -forward, eye
    return c2w


def rgba_image(width: int, height: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 256, size=(height, width, 4), dtype=np.uint8)
    pixels[: height // 3, :, 3] = 0
    pixels[: height // 3, :, :3] = 0  # transparent and black, as D-NeRF's background
    return pixels


def write_dnerf(
    root: Path, *, sizes: tuple[int, int, int] = (3, 2, 2), width: int = 8, height: int = 6, padded: bool = False
) -> Path:
    """A D-NeRF scene; file names ``r_0`` .. (unpadded) unless ``padded``."""
    root.mkdir(parents=True, exist_ok=True)
    seed = 0
    for split, n in zip(("train", "val", "test"), sizes, strict=True):
        (root / split).mkdir(exist_ok=True)
        frames = []
        for i in range(n):
            name = f"r_{i:03d}" if padded else f"r_{i}"
            Image.fromarray(rgba_image(width, height, seed)).save(root / split / f"{name}.png")
            seed += 1
            angle = 2 * math.pi * i / max(n, 1)
            eye = 4.0 * np.array([math.cos(angle), math.sin(angle), 0.5])
            frames.append(
                {
                    "file_path": f"./{split}/{name}",
                    "rotation": 0.1,
                    "time": i / (n - 1) if n > 1 else 0.0,
                    "transform_matrix": look_at_c2w(eye).tolist(),
                }
            )
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": FOV, "frames": frames}, indent=4))
    return root


def write_json(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2))


def hypernerf_camera(position: np.ndarray, *, width: int = 12, height: int = 8, distortion: bool = False) -> dict:
    """A Nerfies camera file looking at the origin (orientation rows: camera axes in world coordinates)."""
    c2w = look_at_c2w(position)
    rotation = (c2w[:3, :3] * np.array([1.0, -1.0, -1.0])).T  # OpenCV axes, world-to-camera
    return {
        "orientation": rotation.tolist(),
        "position": position.tolist(),
        "focal_length": 10.0,
        "principal_point": [width / 2 + 0.25, height / 2 - 0.5],
        "skew": 0.0,
        "pixel_aspect_ratio": 1.5,
        "radial_distortion": [0.01, 0.0, 0.0] if distortion else [0.0, 0.0, 0.0],
        "tangential_distortion": [0.0, 0.0],
        "image_size": [width, height],
    }


def write_hypernerf(
    root: Path, *, width: int = 12, height: int = 8, distortion: bool = False, prescaled: bool = False
) -> Path:
    """A HyperNeRF capture of 4 train and 2 val ids on 2 cameras, scale 0.5, centre (1, 2, 3)."""
    center = np.array([1.0, 2.0, 3.0])
    train, val = ["t0", "t1", "t2", "t3"], ["v0", "v1"]
    write_json(
        root / "dataset.json", {"count": 6, "num_exemplars": 4, "ids": train + val, "train_ids": train, "val_ids": val}
    )
    metadata = {}
    for i, item in enumerate(train + val):
        metadata[item] = {"warp_id": i % 4, "appearance_id": i % 4, "camera_id": i % 2, "time_id": i % 4}
        cam = hypernerf_camera(center + np.array([4.0 * (-1) ** i, 3.0, 1.0]), width=width, height=height,
                               distortion=distortion)  # fmt: skip
        write_json(root / "camera" / f"{item}.json", cam)
        pixels = rgba_image(width, height, i)[..., :3]
        (root / "rgb" / "1x").mkdir(parents=True, exist_ok=True)
        Image.fromarray(pixels).save(root / "rgb" / "1x" / f"{item}.png")
        if prescaled:
            (root / "rgb" / "2x").mkdir(parents=True, exist_ok=True)
            Image.fromarray(pixels[::2, ::2]).save(root / "rgb" / "2x" / f"{item}.png")
    write_json(root / "metadata.json", metadata)
    write_json(root / "scene.json", {"scale": 0.5, "center": center.tolist(), "near": 0.1, "far": 2.0})
    np.save(root / "points.npy", center + np.array([[0.0, 0.0, 0.0], [2.0, -2.0, 4.0], [1.0, 1.0, 1.0]]))
    return root


def panoptic_meta(steps: int, cams: list[int], width: int, height: int) -> dict:
    ks, w2cs, fns, ids = [], [], [], []
    for _ in range(steps):
        k_row, w_row, f_row, i_row = [], [], [], []
        for c in cams:
            K = [[20.0 + c, 0.0, width / 2], [0.0, 21.0 + c, height / 2], [0.0, 0.0, 1.0]]
            c2w = look_at_c2w(np.array([3.0 * math.cos(c), 3.0 * math.sin(c), 1.0]))
            w2c = np.linalg.inv(c2w * np.array([1.0, -1.0, -1.0, 1.0]))
            k_row.append(K)
            w_row.append(w2c.tolist())
            f_row.append(f"{c}/{len(fns):06d}.jpg")
            i_row.append(c)
        ks.append(k_row)
        w2cs.append(w_row)
        fns.append(f_row)
        ids.append(i_row)
    return {"w": width, "h": height, "k": ks, "w2c": w2cs, "fn": fns, "cam_id": ids}


def write_panoptic(root: Path, *, steps: int = 3, width: int = 10, height: int = 8, seg: bool = True) -> Path:
    """A sequence of ``steps`` times on train cameras 0, 1 and test camera 2, JPEG images, PNG masks."""
    train, test = panoptic_meta(steps, [0, 1], width, height), panoptic_meta(steps, [2], width, height)
    write_json(root / "train_meta.json", train)
    write_json(root / "test_meta.json", test)
    seed = 0
    for meta in (train, test):
        for row in meta["fn"]:
            for fn in row:
                seed += 1
                (root / "ims" / fn).parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(rgba_image(width, height, seed)[..., :3]).save(root / "ims" / fn, quality=95)
                if seg:
                    mask = np.zeros((height, width), dtype=np.uint8)
                    mask[height // 2 :, : width // 2] = 1  # Dynamic 3D Gaussians' segmentations hold 0 / 1
                    (root / "seg" / fn).parent.mkdir(parents=True, exist_ok=True)
                    Image.fromarray(mask).save((root / "seg" / fn).with_suffix(".png"))
    data = np.array([[0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 1.0], [1.0, 2.0, -1.0, 1.0, 0.5, 0.0, 0.0]])
    np.savez(root / "init_pt_cld.npz", data=data)
    return root


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray, *, binary: bool, float_colors: bool) -> Path:
    """A PLY vertex file with x y z, normals (ignored), red green blue, then a face element (ignored)."""
    ctype = "float" if float_colors else "uchar"
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by the kgs4d tests",
        f"element vertex {len(points)}",
        "property float x",
        "property float y",
        "property float z",
        "property float nx",
        "property float ny",
        "property float nz",
        f"property {ctype} red",
        f"property {ctype} green",
        f"property {ctype} blue",
        "element face 0",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    cdt = "<f4" if float_colors else "u1"
    dtype = np.dtype(
        [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz")] + [(n, cdt) for n in ("red", "green", "blue")]
    )
    table = np.zeros(len(points), dtype=dtype)
    for i, name in enumerate("xyz"):
        table[name] = points[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        table[name] = colors[:, i]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            f.write(table.tobytes())
        else:
            for row in table:
                f.write((" ".join(str(v) for v in row.tolist()) + "\n").encode("ascii"))
    return path
