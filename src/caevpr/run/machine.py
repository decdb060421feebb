"""What machine ran a stage: CPU model, its bf16 hardware and vector ISA, threads, GPU. CPUs that share a
model name differ here (an "AMD EPYC" with AVX2 only, another with AVX512-BF16), and bf16 results and speed
differ with them, so provenance, publications and benchmarks name all of it, through `describe` and `label`.
torch is imported where it is asked (3 s): the stage runner reads this module without needing it."""
from __future__ import annotations

import platform


def cpu_model() -> str:
    try:
        return next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def bf16_hardware() -> str:
    """AMX, AVX512-BF16 or 'no native bf16': torch's own probes, the ones the fast paths decide by."""
    import torch

    try:  # a private torch probe, guarded as machine.bf16_supported guards it
        amx = bool(getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())
    except Exception:
        amx = False
    return "AMX" if amx else "AVX512-BF16" if bf16_supported() else "no native bf16"


def describe() -> dict:
    """This machine, as the provenance keys `cpu`, `isa`, `torch threads` and `cuda device` record it."""
    import torch

    return {"cpu": cpu_model(), "isa": f"{bf16_hardware()}, {torch.backends.cpu.get_cpu_capability()}",
            "torch threads": torch.get_num_threads(),
            "cuda device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def label(prov: dict) -> str:
    """One line for a machine recorded by `describe` (older provenance files have no `isa`)."""
    parts = [prov.get("cpu", "?")] + ([prov["isa"]] if prov.get("isa") else [])
    parts.append(f"{prov.get('torch threads', '?')} threads")
    if prov.get("cuda device"):
        parts.append(prov["cuda device"])
    return ", ".join(parts)


def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 natively (AVX512-BF16 or AMX); elsewhere bf16 autocast is slow."""
    import torch

    for probe in (getattr(torch.cpu, "_is_avx512_bf16_supported", None), getattr(torch.cpu, "_is_amx_tile_supported", None)):
        try:
            if probe is not None and probe():
                return True
        except Exception:
            pass
    return False
