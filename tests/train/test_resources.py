from __future__ import annotations

import dataclasses
import platform
import warnings

import pytest
import torch

from kgs4d.train import Trainer
from kgs4d.train import trainer as trainer_module
from kgs4d.train.resources import machine_info, slow_bfloat16_reason

_CPUINFO = """processor\t: 0
model name\t: Example CPU @ 3.00GHz
flags\t\t: fpu sse2 avx2 fma avx512f amx_tile amx_bf16

processor\t: 1
model name\t: Another CPU
flags\t\t: fpu
"""


def test_machine_info_reads_the_first_cpu_model_and_its_matmul_flags(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(_CPUINFO)
    info = machine_info(torch.device("cpu"), cpuinfo=cpuinfo)
    assert info["processor"] == "Example CPU @ 3.00GHz"
    assert info["cpu_flags"] == ["avx2", "fma", "avx512f", "amx_tile", "amx_bf16"]
    assert info["torch_threads"] == torch.get_num_threads()
    assert info["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert "cuda_device" not in info


def test_machine_info_without_cpuinfo_falls_back_to_the_platform(tmp_path):
    info = machine_info(cpuinfo=tmp_path / "missing")
    assert info["processor"] == (platform.processor() or platform.machine())
    assert info["cpu_flags"] == []


def test_slow_bfloat16_reason_flags_a_cpu_without_bf16_units(tmp_path):
    with_amx, without = tmp_path / "amx", tmp_path / "plain"
    with_amx.write_text(_CPUINFO)
    without.write_text(_CPUINFO.replace(" amx_tile amx_bf16", ""))
    reason = slow_bfloat16_reason(torch.device("cpu"), cpuinfo=without)
    assert reason is not None and "no AMX" in reason and "avx512f" in reason
    assert slow_bfloat16_reason(torch.device("cpu"), cpuinfo=with_amx) is None
    assert slow_bfloat16_reason(torch.device("cuda"), cpuinfo=without) is None
    assert slow_bfloat16_reason(torch.device("cpu"), cpuinfo=tmp_path / "missing") is None


def test_trainer_warns_when_bfloat16_would_be_emulated(monkeypatch, tiny_scene, tiny_config, injected):
    monkeypatch.setattr(trainer_module, "slow_bfloat16_reason", lambda device: "no bf16 units here")
    with pytest.warns(UserWarning, match="no bf16 units here"):
        Trainer(tiny_scene, dataclasses.replace(tiny_config, field_precision="bfloat16"), None, **injected)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Trainer(tiny_scene, tiny_config, None, **injected)  # float32: no warning
