"""The machine a run trains on: the device the config asks for, and the description of the
machine that run records name (results differ between CPUs and GPUs)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

from .config import Config
from .run_folder import TrainError


def select_device(cfg: Config, local_rank: int = 0) -> torch.device:
    """The device ``cfg.device`` names ("cpu", "cuda", "cuda:N"; otherwise CUDA where there
    is one, this process's ``local_rank`` under torchrun, else the CPU)."""
    if cfg.device == "cpu":
        return torch.device("cpu")
    if cfg.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"config asks for device {cfg.device!r} but CUDA is not available")
        return torch.device(cfg.device if ":" in cfg.device else f"cuda:{local_rank}")
    if torch.cuda.is_available():
        return torch.device(f"cuda:{local_rank}")
    return torch.device("cpu")


def cpu_model() -> str:
    """The CPU's model name ("AMD EPYC", "Intel(R) Xeon(R) ..."): results differ between
    CPUs (bf16 hardware, vector widths), so run records name it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # not Linux
        pass
    return platform.processor() or platform.machine()


def machine_description(device: torch.device) -> str:
    s = f"{platform.system()} {cpu_model()}, {os.cpu_count()} CPU cores, torch {torch.__version__}"
    if device.type == "cuda":
        s += f", {torch.cuda.get_device_name(device)}"
    else:
        s += f", {torch.get_num_threads()} threads, no GPU"
    return s
