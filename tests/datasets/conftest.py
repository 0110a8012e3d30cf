"""Tiny fake copies of every dataset layout, written into tmp_path (nothing is downloaded)."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from dicc.datasets.io import write_image, write_kitti_png, write_pfm

RDS_MAX_DISP = 12.0


def write_rds_frames(
    path: Path, splits: dict[str, list[dict[str, np.ndarray]]], params: dict
) -> Path:
    """Write frames (dicts of the 8 (H, W) schema fields) in rdsgen's HDF5 schema."""
    with h5py.File(path, "w") as handle:
        handle.attrs["params"] = json.dumps(params)
        handle.attrs["seed"] = 3
        handle.attrs["version"] = "test"
        for split, frames in splits.items():
            group = handle.create_group(split)
            height, width = frames[0]["left"].shape
            for field in frames[0]:
                # One frame per chunk, compressed, as rdsgen writes.
                data = np.stack([frame[field] for frame in frames])
                group.create_dataset(
                    field, data=data, chunks=(1, height, width), compression="gzip"
                )
            group["frame_seed"] = np.arange(len(frames), dtype=np.int64)
    return path


def random_rds_frame(rng: np.random.Generator, height: int, width: int) -> dict[str, np.ndarray]:
    shape = (height, width)
    disp = rng.uniform(1, RDS_MAX_DISP, shape).astype(np.float32)
    disp[0, :3] = RDS_MAX_DISP  # exactly max_disp: excluded by the paper's rule
    frame = {
        "left": rng.integers(0, 256, shape, dtype=np.uint8),
        "right": rng.integers(0, 256, shape, dtype=np.uint8),
        "disp_left": disp,
        "disp_right": rng.uniform(1, RDS_MAX_DISP, shape).astype(np.float32),
    }
    for field in ("occ_left", "occ_right", "hole_left", "hole_right"):
        frame[field] = rng.random(shape) < 0.2
    return frame


def write_rds(
    path: Path, n_train: int = 3, n_test: int = 2, height: int = 8, width: int = 16
) -> Path:
    """An HDF5 file in rdsgen's schema with random content (see the rdsgen issue)."""
    rng = np.random.default_rng(7)
    splits = {
        "train": [random_rds_frame(rng, height, width) for _ in range(n_train)],
        "test": [random_rds_frame(rng, height, width) for _ in range(n_test)],
    }
    return write_rds_frames(
        path, splits, {"max_disp": RDS_MAX_DISP, "min_disp": 0.0, "dot_size": 1}
    )


@pytest.fixture
def rds_file(tmp_path: Path) -> Path:
    """3 train + 2 test frames of 8 x 16; ``params["max_disp"]`` = 12."""
    return write_rds(tmp_path / "rds.h5")


def random_image(
    rng: np.random.Generator, height: int, width: int, gray: bool = False
) -> np.ndarray:
    shape = (height, width) if gray else (height, width, 3)
    return rng.integers(0, 256, shape, dtype=np.uint8)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def sceneflow_frame(root: Path, image_pass: str, rel: str, stem: str, disp: np.ndarray) -> None:
    """One SceneFlow frame: ``root/frames_<pass>pass/<rel>/{left,right}/<stem>.png`` + PFM."""
    rng = np.random.default_rng(zlib.crc32(f"{rel}/{stem}".encode()))
    height, width = disp.shape
    for view in ("left", "right"):
        write_image(
            root / f"frames_{image_pass}pass" / rel / view / f"{stem}.png",
            random_image(rng, height, width),
        )
    write_pfm(root / "disparity" / rel / "left" / f"{stem}.pfm", disp)
    write_pfm(root / "disparity" / rel / "right" / f"{stem}.pfm", disp)


@pytest.fixture
def sceneflow_root(tmp_path: Path) -> Path:
    """FlyingThings3D (2 train + 1 test frames), Driving (1), Monkaa (1), clean and final."""
    root = tmp_path / "SceneFlow"
    disp = np.full((6, 10), 5.0, np.float32)
    disp[0, 0] = 200.0  # beyond SceneFlow's 192 limit
    frames = [
        ("FlyingThings3D", "TRAIN/A/0000", "0006"),
        ("FlyingThings3D", "TRAIN/B/0001", "0007"),
        ("FlyingThings3D", "TEST/A/0002", "0006"),
        ("Driving", "15mm_focallength/scene_forwards/fast", "0001"),
        ("Monkaa", "a_rain_of_stones_x2", "0000"),
    ]
    for subset, rel, stem in frames:
        for image_pass in ("clean", "final"):
            sceneflow_frame(root / subset, image_pass, rel, stem, disp)
    return root


def kitti_tree(root: Path, year: int, frames: int = 5, height: int = 6, width: int = 12) -> Path:
    """KITTI 2012/2015 training + testing folders; disparity = 3.5 px on the right half."""
    names = {
        2012: ("colored_0", "colored_1", "disp_occ", "disp_noc"),
        2015: ("image_2", "image_3", "disp_occ_0", "disp_noc_0"),
    }[year]
    rng = np.random.default_rng(year)
    disp = np.zeros((height, width), np.float32)
    disp[:, width // 2 :] = 3.5
    noc = disp.copy()
    noc[:, -1] = 0  # occluded at the border: in disp_occ, not in disp_noc
    obj = np.zeros((height, width), np.uint8)
    obj[:, -3:] = 2
    for i in range(frames):
        for folder in ("training", "testing"):
            for view in names[:2]:
                for t in ("10", "11"):
                    write_image(
                        root / folder / view / f"{i:06d}_{t}.png", random_image(rng, height, width)
                    )
        write_kitti_png(root / "training" / names[2] / f"{i:06d}_10.png", disp, disp > 0)
        write_kitti_png(root / "training" / names[3] / f"{i:06d}_10.png", noc, noc > 0)
        if year == 2015:
            write_image(root / "training" / "obj_map" / f"{i:06d}_10.png", obj)
    return root


def middlebury_scene(
    folder: Path, disp: np.ndarray, mask: np.ndarray | None, ndisp: int, gt: bool = True
) -> None:
    """A scene folder: im0/im1 RGB, calib.txt, and (with ``gt``) disp0GT.pfm, mask0nocc.png."""
    rng = np.random.default_rng(zlib.crc32(folder.name.encode()))
    height, width = disp.shape
    write_image(folder / "im0.png", random_image(rng, height, width))
    write_image(folder / "im1.png", random_image(rng, height, width))
    folder.joinpath("calib.txt").write_text(
        f"cam0=[1 0 0; 0 1 0; 0 0 1]\nwidth={width}\nheight={height}\nndisp={ndisp}\n"
    )
    if gt:
        write_pfm(folder / "disp0GT.pfm", disp)
        if mask is not None:
            write_image(folder / "mask0nocc.png", mask)


def middlebury_gt(height: int = 8, width: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A two-plane disparity (10 px left half, 20 px right half), inf at one corner; its mask."""
    disp = np.full((height, width), 10.0, np.float32)
    disp[:, width // 2 :] = 20.0
    disp[:2, :2] = np.inf
    mask = np.full((height, width), 255, np.uint8)
    mask[:, width // 2 : width // 2 + 2] = 128
    mask[:2, :2] = 0
    return disp, mask


@pytest.fixture
def make_kitti():
    return kitti_tree


@pytest.fixture
def make_scene():
    return middlebury_scene


@pytest.fixture
def scene_gt():
    return middlebury_gt


@pytest.fixture
def make_rds():
    return write_rds_frames


def mean_warp_error(sample: dict, sign: int, mask: str = "noc") -> float:
    """Mean |left(y, x) - right(y, x - sign * d)| over ``sample[mask]`` pixels whose source
    lies inside the image (right view sampled linearly along x, channels averaged)."""
    left, right = sample["left"].mean(0).numpy(), sample["right"].mean(0).numpy()
    disp, width = sample["disp"].numpy(), left.shape[1]
    ys, xs = np.nonzero(sample[mask].numpy())
    source = xs - sign * disp[ys, xs]
    inside = (source >= 0) & (source <= width - 1)
    ys, xs, source = ys[inside], xs[inside], source[inside]
    x0 = np.floor(source).astype(int)
    frac = source - x0
    x1 = np.minimum(x0 + 1, width - 1)
    warped = right[ys, x0] * (1 - frac) + right[ys, x1] * frac
    return float(np.abs(left[ys, xs] - warped).mean())


@pytest.fixture
def warp_error():
    return mean_warp_error
