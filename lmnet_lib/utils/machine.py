"""What a timing was measured on: the CPU, its cores, whether it has native bfloat16, and the date."""

from __future__ import annotations

import datetime
import os
import platform


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def native_bfloat16() -> bool:
    """True where the CPU does bfloat16 natively (AMX or AVX512-BF16), as ``train.training_dtype`` decides."""
    import torch

    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def describe() -> dict:
    """{"machine": "<CPU>, <n> cores, native bfloat16: yes/no", "date": "YYYY-MM-DD", "load": the 1-minute load
    average when the measurement started (how busy the machine was; None where the OS does not say)}."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    bf16 = "yes" if native_bfloat16() else "no"
    load = round(os.getloadavg()[0], 1) if hasattr(os, "getloadavg") else None
    return {
        "machine": f"{cpu_name()}, {cores} cores, native bfloat16: {bf16}",
        "date": datetime.date.today().isoformat(),
        "load": load,
    }
