"""`io.machine`: the machine facts a float result depends on, recorded with every result."""

from __future__ import annotations

import json

import torch

from cgisnet.io.machine import cpu_model, machine_info


def test_machine_info_names_the_cpu_kernels_and_threads():
    info = machine_info()
    assert set(info) == {"cpu", "cpu_vendor", "cpu_count", "torch", "torch_cpu_capability",
                         "mkl_cbwr", "torch_threads", "python"}  # fmt: skip
    assert info["cpu"] == cpu_model() and info["cpu"].strip()
    assert info["torch"] == torch.__version__
    assert info["torch_threads"] == torch.get_num_threads()
    assert json.loads(json.dumps(info)) == info  # JSON-able as results.json stores it
