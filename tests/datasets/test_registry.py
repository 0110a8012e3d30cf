from __future__ import annotations

import pytest

from dicc.datasets import DatasetError, get_dataset, list_datasets, parse_dataset_spec
from dicc.datasets.registry import DATASETS


def test_every_required_name_is_registered():
    required = {
        "rds",
        "sceneflow",
        "kitti2012",
        "kitti2015",
        "middlebury2014",
        "eth3d",
        "motorcycle",
        "pairs",
    }
    assert required <= set(list_datasets())
    assert all(cls.name == name for name, cls in DATASETS.items())


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(DatasetError, match="unknown dataset 'kitti'.*kitti2015.*pairs"):
        get_dataset("kitti")


def test_unknown_option_lists_the_accepted_ones(sceneflow_root):
    with pytest.raises(
        DatasetError, match="sceneflow: unknown options resolution.*image_pass, subsets"
    ):
        get_dataset("sceneflow", sceneflow_root, resolution="half")
    with pytest.raises(DatasetError, match="accepted: none"):
        get_dataset("kitti2015", sceneflow_root, image_pass="final")


def test_missing_root_is_a_usage_error_naming_the_layout():
    with pytest.raises(DatasetError, match="kitti2012: no root given.*colored_0"):
        get_dataset("kitti2012")


def test_options_and_split_reach_the_dataset(sceneflow_root, tmp_path, make_scene, scene_gt):
    ds = get_dataset(
        "sceneflow", str(sceneflow_root), split="test", max_disp=100, image_pass="final"
    )
    assert (ds.split, ds.max_disp, ds.image_pass) == ("test", 100.0, "final")
    disp, mask = scene_gt()
    make_scene(tmp_path / "trainingF/Pipes", disp, mask, ndisp=300)
    assert get_dataset("middlebury2014", tmp_path, resolution="full").max_disp == 864


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("kitti2015:/data/kitti", ("kitti2015", "/data/kitti")),
        ("KITTI2012:/data/k:with:colons", ("kitti2012", "/data/k:with:colons")),
        ("motorcycle", ("motorcycle", None)),
        ("eth3d:", ("eth3d", None)),
        ("/data/rds.h5", ("rds", "/data/rds.h5")),
        ("runs/train.hdf5", ("rds", "runs/train.hdf5")),
        ("rds:other.h5", ("rds", "other.h5")),
    ],
)
def test_parse_dataset_spec(spec, expected):
    assert parse_dataset_spec(spec) == expected


def test_bad_spec_names_the_choices():
    with pytest.raises(DatasetError, match="unknown dataset spec '/data/kitti'.*middlebury2014"):
        parse_dataset_spec("/data/kitti")
