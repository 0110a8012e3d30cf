"""The shipped checkpoints (``pytest -m matching``): they load by name and still reach the
accuracy measured when they were shipped, on fresh rdsgen frames they never saw (another seed
than the training set's)."""

import functools

import pytest
import torch

import dicc
from dicc.evaluation.scoring import metrics
from dicc.hub.checkpoint import available_pretrained
from dicc.hub.shipped import SHIPPED
from rdsgen import RDSParams, frame_seed, generate_frame

pytestmark = pytest.mark.matching

# Default rdsgen frames (256 x 512, 3-px dots, disparity 4..64), seed 2026 (training used 0),
# and the same scenes in the photo-texture domain.
DOMAINS = {"rds": RDSParams(seed=2026), "photo": RDSParams(seed=2026, texture="photo")}
FRAMES = 4

# Measured on these 4 frames when each checkpoint was shipped (pooled, non-hole pixels,
# fp16 weights, fp32 inference). The margin absorbs BLAS/thread differences only; a change
# that breaks a model moves these by far more.
MEASURED = {
    ("baseline3d-photo", "photo"): {"epe": 1.616, "bad_3": 12.607},
    ("baseline3d-photo", "rds"): {"epe": 1.703, "bad_3": 8.837},
    ("baseline3d-rds", "rds"): {"epe": 0.875, "bad_3": 4.590},
    ("dicc-photo2", "rds"): {"epe": 2.108, "bad_3": 14.602},
    ("dicc-photo2", "photo"): {"epe": 1.960, "bad_3": 14.829},
    ("dicc-photo", "rds"): {"epe": 4.139, "bad_3": 39.272},
    ("dicc-photo", "photo"): {"epe": 1.921, "bad_3": 13.912},
    ("dicc-mix", "rds"): {"epe": 1.061, "bad_3": 5.808},
    ("dicc-mix", "photo"): {"epe": 1.706, "bad_3": 10.854},
    ("dicc-rds", "rds"): {"epe": 0.559, "bad_3": 2.736},
    ("dicc-rds-random", "rds"): {"epe": 0.479, "bad_3": 2.277},
    ("dicc-rds-random", "photo"): {"epe": 6.824, "bad_3": 50.687},
    ("regression-photo", "rds"): {"epe": 10.275, "bad_3": 86.615},
    ("regression-photo", "photo"): {"epe": 5.824, "bad_3": 60.751},
    ("regression-rds", "rds"): {"epe": 2.105, "bad_3": 16.478},
    ("zoo-dispnetc", "rds"): {"epe": 6.274, "bad_3": 30.858},
    ("zoo-dispnetc", "photo"): {"epe": 8.678, "bad_3": 50.926},
    ("zoo-regression", "rds"): {"epe": 6.843, "bad_3": 73.658},
    ("zoo-regression", "photo"): {"epe": 6.892, "bad_3": 70.620},
    ("zoo-raft-stereo", "rds"): {"epe": 0.841, "bad_3": 4.249},
    ("zoo-raft-stereo", "photo"): {"epe": 1.100, "bad_3": 6.712},
    ("zoo-stereonet", "rds"): {"epe": 1.027, "bad_3": 6.361},
    ("zoo-stereonet", "photo"): {"epe": 1.312, "bad_3": 9.497},
    ("zoo-gwcnet", "rds"): {"epe": 0.509, "bad_3": 2.772},
    ("zoo-gwcnet", "photo"): {"epe": 0.762, "bad_3": 4.360},
    ("zoo-dicc", "rds"): {"epe": 1.054, "bad_3": 5.786},
    ("zoo-dicc", "photo"): {"epe": 1.625, "bad_3": 12.038},
    ("zoo-psmnet", "rds"): {"epe": 0.629, "bad_3": 3.196},
    ("zoo-psmnet", "photo"): {"epe": 0.792, "bad_3": 4.847},
    ("zoo-baseline3d", "rds"): {"epe": 1.356, "bad_3": 9.794},
    ("zoo-baseline3d", "photo"): {"epe": 2.336, "bad_3": 23.198},
}
MARGIN = {"epe": 0.05, "bad_3": 0.5}


@functools.cache
def _score(name: str, domain: str) -> dict[str, float]:
    """Pooled metrics of shipped model `name` on the FRAMES frames of `domain` (computed once
    per test process: the tests below ask for dicc-rds on random dots twice)."""
    model = dicc.load_pretrained(name).eval()
    params = DOMAINS[domain]
    pooled = metrics.PooledMetrics()
    for i in range(FRAMES):
        frame = generate_frame(params, frame_seed(params.seed, i))
        left, right = (
            torch.from_numpy(frame[k]).float().div(255)[None, None] for k in ("left", "right")
        )
        with torch.no_grad():
            disp = model(left, right)["disp"][0]
        pooled.update(disp, frame["disp_left"], ~frame["hole_left"], max_disp=model.config.max_disp)
    return pooled.result()


def test_every_measured_checkpoint_is_shipped():
    assert {name for name, _ in MEASURED} == set(available_pretrained())


# The zoo's eight networks (issue 40: the 3D ones take 20 s a domain) would push the default
# suite past its 15 minutes: they are slow, and CI runs them after it (.ci/run).
@pytest.mark.parametrize(("name", "domain"), [
    pytest.param(name, domain, marks=[pytest.mark.slow] if SHIPPED[name].budget == "zoo" else [])
    for name, domain in sorted(MEASURED)])
def test_shipped_checkpoint_keeps_its_measured_accuracy(name, domain):
    result = _score(name, domain)
    for key, value in MEASURED[name, domain].items():
        assert abs(result[key] - value) <= MARGIN[key], (key, result[key], value)


def test_dicc_rds_matches_fresh_random_dots():
    assert _score("dicc-rds", "rds")["bad_3"] < 10.0


def test_unknown_pretrained_name_lists_the_shipped_ones():
    with pytest.raises(ValueError, match="dicc-rds"):
        dicc.load_pretrained("dicc-kitti")
