"""`dicc predict` through dicc.cli.main: outputs, models, warnings and refusals."""

from __future__ import annotations

import numpy as np
import pytest
import skimage.data
from PIL import Image

from dicc.cli import main
from dicc.datasets import read_pfm


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A folder with one real pair (a 120x200 crop of Motorcycle, disparities < 64 px) as
    im0.png / im1.png, and the same pair with the right view 3 rows lower."""
    folder = tmp_path_factory.mktemp("scene")
    left, right, _ = skimage.data.stereo_motorcycle()
    crop = (slice(180, 300), slice(350, 550))
    (folder / "ok").mkdir()
    (folder / "shifted").mkdir()
    for name, view in (("im0", left[crop]), ("im1", right[crop])):
        Image.fromarray(view).save(folder / "ok" / f"{name}.png")
    Image.fromarray(left[crop]).save(folder / "shifted" / "im0.png")
    Image.fromarray(np.roll(right, 3, axis=0)[crop]).save(folder / "shifted" / "im1.png")
    return folder


def test_one_pair_gives_picture_pfm_npy_and_entropy(scene, tmp_path, capsys):
    out = tmp_path / "disp.png"
    argv = ["predict", str(scene / "ok" / "im0.png"), str(scene / "ok" / "im1.png"),
            "--model", "ssd", "--max-disp", "96", "--out", str(out), "--pfm", "--npy",
            "--entropy", str(tmp_path / "conf.png"), "--device", "cpu"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "im0: 200x120" in captured.out and "rectified" not in captured.err
    np.testing.assert_array_equal(read_pfm(tmp_path / "disp.pfm"), np.load(tmp_path / "disp.npy"))
    for picture in (out, tmp_path / "conf.png"):
        with Image.open(picture) as image:
            assert image.format == "PNG"


def test_a_folder_of_pairs_goes_to_out_dir_and_a_shifted_pair_is_warned_about(scene, tmp_path,
                                                                                capsys):
    assert main(["predict", str(scene), "--model", "sgbm", "--max-disp", "64",
                 "--out-dir", str(tmp_path / "o"), "--npy"]) == 0
    for frame in ("ok/im0", "shifted/im0"):
        assert (tmp_path / "o" / f"{frame}.png").is_file()
        assert np.load(tmp_path / "o" / f"{frame}.npy").shape == (120, 200)
    err = capsys.readouterr().err
    assert err.count("warning") == 1 and "shifted/im0.png" in err
    assert "3.0 px lower in the right view" in err


def test_a_glob_without_out_dir_writes_into_predictions(scene, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["predict", str(scene / "*" / "im0.png"), "--model", "sgbm", "--no-check"]) == 0
    assert sorted(p.name for p in (tmp_path / "predictions").rglob("*.png")) == ["im0.png"] * 2


def test_refusals_are_one_line_and_exit_2(scene, tmp_path, capsys):
    left = str(scene / "ok" / "im0.png")
    small = tmp_path / "small.png"
    Image.fromarray(np.zeros((60, 200, 3), np.uint8)).save(small)
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    cases = [
        ([left, str(scene / "ok" / "im1.png"), "--model", "dicc-kitti"],
         "unknown model 'dicc-kitti'"),
        ([left, str(small), "--model", "sgbm"], "is 200x120 but"),
        ([left, str(broken), "--model", "sgbm"], "broken.png: corrupt or truncated image"),
        ([left, str(scene / "ok" / "im1.png"), "--model", "sgbm", "--entropy"], "no entropy"),
        ([left, str(scene / "ok" / "im1.png"), "--model", "sgbm", "--out", "d.jpg"],
         "--out d.jpg: the file must end in .png"),
    ]
    for argv, message in cases:
        assert main(["predict", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("dicc predict: error: ") and message in err, err
        assert err.count("\n") == 1
