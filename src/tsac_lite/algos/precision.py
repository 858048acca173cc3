"""Numeric precision of the gradient updates: fp32, or bf16 matmuls with fp32 master weights.

Under ``"bf16"`` an update's forward passes run inside ``torch.autocast`` (a CPU with AMX or AVX512-bf16, or CUDA): the
hidden layers' matrix products take bfloat16 inputs and accumulate in fp32, their activations are stored in bf16, while

* parameters, gradients and optimiser state stay fp32 (autocast casts a copy of each weight per forward pass);
* every network's output layer runs in fp32 on an fp32 copy of its input (:class:`OutputLinear`), so Q-values, the
  policies' means and log-std, log-densities, TD targets, losses and reductions are all computed in fp32: a Q of a
  few hundred in bf16 would carry an error of about 1, the size of a reward;
* the optimiser steps run outside autocast.

Acting (a few rows per call) and evaluation always run in fp32: casting the weights costs more there than the
products save (``benchmarks/throughput.py`` times both).
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F
from torch import nn

PRECISIONS = ("fp32", "bf16")
"""The values ``TrainConfig.precision`` takes (its ``validate`` checks them)."""


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager:
    """The context an update's forward passes run in: bf16 autocast on ``device``, or nothing for fp32.

    Use one context per loss, closed before its gradient is taken: autocast keeps its bf16 copy of a weight until
    the outermost context exits, so a context spanning an optimiser step would read stale weights after it.
    """
    if precision != "bf16":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


def supports_bf16(device: torch.device) -> bool:
    """Whether ``device`` runs bf16 matmuls natively: CUDA with bf16 support, or a CPU with AMX-bf16 or AVX512-bf16."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return _cpu_flags_have_bf16()
    return False


def _cpu_flags_have_bf16() -> bool:
    """Linux's /proc/cpuinfo lists amx_bf16 or avx512_bf16 (False where the file is missing). These are the flags'
    names on Intel and AMD alike: AMD's Zen 4 and later list avx512_bf16 (and no AMX); other processors and
    operating systems count as without native bf16."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool({"amx_bf16", "avx512_bf16"} & flags)
    except OSError:
        pass
    return False


def in_fp32(fn, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
    """``fn(x, *params)`` in fp32 (``x`` cast up, autocast off), whatever autocast is doing around it: how every
    network's output layer runs."""
    if torch.is_autocast_enabled(x.device.type):
        with torch.autocast(x.device.type, enabled=False):
            return fn(x.float(), *params)
    return fn(x, *params)


class OutputLinear(nn.Linear):
    """A network's last linear layer, computed in fp32 even under bf16 autocast (see the module docstring)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return in_fp32(F.linear, x, self.weight, self.bias)
