"""`dicc.devices.describe`: the one line a checkpoint records about where it was trained."""

from __future__ import annotations

import pytest
import torch

from dicc import devices


def test_cpu_description_names_model_threads_features_and_torch(monkeypatch):
    monkeypatch.setattr(devices, "_cpu_model_and_flags",
                        lambda: ("Some CPU 9000", {"fpu", "avx2", "avx512f", "amx_int8"}))
    monkeypatch.setattr(torch, "get_num_threads", lambda: 3)
    text = devices.describe(torch.device("cpu"))
    kernels = torch.backends.cpu.get_cpu_capability()
    assert text == (f"Some CPU 9000 CPU, 3 threads, avx2 avx512f amx_int8 (torch kernels "
                    f"{kernels}), torch {torch.__version__}")


@pytest.mark.parametrize(("flags", "shown"), [(set(), "features unknown"),
                                              ({"sse2", "fpu"}, "no AVX2")])
def test_cpu_without_the_listed_features_says_so(monkeypatch, flags, shown):
    monkeypatch.setattr(devices, "_cpu_model_and_flags", lambda: ("X", flags))
    assert f" threads, {shown} (torch kernels " in devices.describe(torch.device("cpu"))


def test_this_machines_cpu_is_read_from_the_system():
    name, flags = devices._cpu_model_and_flags()
    text = devices.describe(torch.device("cpu"))
    assert name and text.startswith(f"{name} CPU, {torch.get_num_threads()} threads, ")
    # Each feature named is one the system reports, in the listed order.
    named = text.split(" threads, ", 1)[1].split(" (torch kernels", 1)[0].split()
    assert [f for f in devices._CPU_FEATURES if f in named] == named or not flags
