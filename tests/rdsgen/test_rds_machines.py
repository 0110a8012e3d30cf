"""A seed gives the same frames on AVX2 and AVX-512 machines: nothing in a frame depends on
which SIMD paths numpy picks for the CPU at hand (AVX-512 machines once got other frames than
AVX2 ones: numpy's float32 power and float64 exp round differently there). OpenCV's blur still
differs on CPUs without AVX2 (README), which no test here can switch on."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

from rdsgen.photometric import _gamma_curve

# The first frames of the zoo's data/mix.h5 (camera differences and both textures): with
# numpy's float32 power its train frames 2 and 6 changed with the SIMD paths.
FRAMES = ["--n", "10", "--preset", "robust", "--texture", "dots,photo2", "--photometric",
          "0:0.6", "--max-objects", "2:8", "--max-slope", "0.2:0.8"]


def test_the_gamma_curve_is_libms_powf_pixel_by_pixel():
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    libm.powf.restype = ctypes.c_float
    libm.powf.argtypes = [ctypes.c_float, ctypes.c_float]
    value = np.random.default_rng(0).uniform(-5, 260, (24, 40)).astype(np.float32)
    for gamma in (0.7, 1.0, 1.37):
        level = np.clip(value, 0, 255) / np.float32(255)
        expected = np.array([libm.powf(float(x), gamma) for x in level.ravel()], np.float32)
        assert _gamma_curve(value, np.float32(gamma)).tobytes() == expected.tobytes()


def _generate(path, env_extra: dict[str, str]) -> dict[str, bytes]:
    env = {**os.environ, **env_extra}
    result = subprocess.run([sys.executable, "-m", "rdsgen.cli", *FRAMES, "--out", str(path)],
                            capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    frames: dict[str, bytes] = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, item: frames.update({name: item[()].tobytes()})
                     if isinstance(item, h5py.Dataset) else None)
    return frames


def test_frames_do_not_change_when_numpys_simd_paths_are_switched_off(tmp_path):
    """Each level of the CPU's paths switched off in turn (on an AVX-512 machine: AVX512_ICL,
    then X86_V4 as well, then X86_V3: an AVX2 machine's numpy, then the baseline's)."""
    found = [feature for feature in __cpu_dispatch__ if __cpu_features__.get(feature)]
    if not found:
        pytest.skip("NOT TESTED: this CPU has no SIMD paths beyond numpy's baseline to switch off")
    own = _generate(tmp_path / "own.h5", {})
    for first in reversed(range(len(found))):
        off = " ".join(found[first:])
        other = _generate(tmp_path / f"off{first}.h5", {"NPY_DISABLE_CPU_FEATURES": off})
        assert own.keys() == other.keys()
        differing = [name for name in own if own[name] != other[name]]
        assert not differing, f"{differing} change without numpy's {off} paths"
