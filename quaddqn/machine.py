"""The machine at hand and the compute choices made for it.

Training runs in bfloat16 only where the CPU computes it in hardware (AMX or AVX512-BF16):
elsewhere torch emulates it, and a batch-32 update is about 10x slower than in float32
(measured on an AVX2-only AMD EPYC: 462 ms against 40 ms). :func:`resolve` turns the config's
``"auto"`` settings into what this machine runs best:

- **precision**: ``bf16`` where ``/proc/cpuinfo`` lists ``amx_bf16`` or ``avx512_bf16``,
  ``fp32`` on any other x86 CPU; where the flags cannot tell (another architecture, no
  ``/proc/cpuinfo``) a short timed probe of both updates decides, and its answer is cached in
  ``~/.cache/quaddqn/probe.json`` (per CPU model and torch version). On CUDA: ``bf16`` where
  the GPU supports it.
- **channels-last** (NHWC convolutions, the first run on the space-to-depth frames): on where
  torch has oneDNN (faster on every CPU kind measured), off on CUDA.
- **torch threads**: every core this process may run on (its CPU affinity). The env and the
  learner take turns, never run at once, so each may use all cores while the other waits.
- **Numba threads**: the same count, at most Numba's own limit.

:class:`Compute` is the resolved choice; the trainer prints it when it starts and records it in
the run folder's ``config.toml``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

#: CPU flags of hardware bfloat16 arithmetic (``/proc/cpuinfo``).
BF16_FLAGS = ("amx_bf16", "avx512_bf16")
PRECISIONS = ("auto", "fp32", "bf16")
#: Where the probe's answers are kept (``QUADDQN_CACHE`` overrides the folder).
CACHE_ENV = "QUADDQN_CACHE"


@dataclass(frozen=True)
class CPU:
    """What the CPU says of itself: ``model`` name, ``arch``, ``flags`` (``None`` when the
    operating system does not list them) and ``cores`` this process may use."""

    model: str
    arch: str
    flags: frozenset[str] | None
    cores: int

    @property
    def native_bf16(self) -> bool | None:
        """Whether bfloat16 runs in hardware: from the flags on x86, else ``None`` (unknown)."""
        if self.flags is None or self.arch not in ("x86_64", "AMD64", "i686", "x86"):
            return None
        return any(flag in self.flags for flag in BF16_FLAGS)

    @property
    def kind(self) -> str:
        """A short label for figures: e.g. ``AMD EPYC (avx2)`` or ``Intel Xeon (amx)``."""
        flags = self.flags or frozenset()
        if "amx_bf16" in flags:
            isa = "amx"
        elif "avx512_bf16" in flags:
            isa = "avx512-bf16"
        elif "avx512f" in flags:
            isa = "avx512"
        elif "avx2" in flags:
            isa = "avx2"
        else:
            isa = self.arch
        return f"{self.model} ({isa})"


def usable_cores() -> int:
    """Cores this process may run on (its affinity where the OS has one)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)


def detect(cpuinfo: str | Path = "/proc/cpuinfo") -> CPU:
    """The CPU of this machine, read from ``cpuinfo`` where it exists."""
    model, flags = platform.processor() or platform.machine(), None
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key == "model name" and model in ("", platform.machine(), platform.processor()):
            model = value.strip()
        elif key in ("flags", "features") and flags is None:
            flags = frozenset(value.split())
    return CPU(
        model=_short_model(model), arch=platform.machine(), flags=flags, cores=usable_cores()
    )


def _short_model(name: str) -> str:
    """``AMD EPYC 7B13 64-Core Processor`` -> ``AMD EPYC 7B13``; other names as they are."""
    words = [w for w in name.replace("(R)", "").replace("(TM)", "").split() if w != "CPU"]
    kept = []
    for word in words:
        if word.endswith("-Core") or word in ("Processor", "@"):
            break
        kept.append(word)
    return " ".join(kept) or name or "unknown CPU"


@dataclass(frozen=True)
class Compute:
    """The resolved compute choices of a run, and why each was made."""

    device: str
    precision: str  # fp32 | bf16
    channels_last: bool
    torch_threads: int
    numba_threads: int
    cpu: str  # CPU.kind, or the GPU's name
    reason: str  # how the precision was chosen

    def describe(self) -> str:
        """One line for the start of training."""
        layout = "channels-last + space-to-depth" if self.channels_last else "NCHW"
        return (
            f"compute: {self.precision} ({self.reason}), {layout}, "
            f"torch threads {self.torch_threads}, numba threads {self.numba_threads}; "
            f"{self.device} {self.cpu}"
        )

    def to_dict(self) -> dict:
        return asdict(self)


def resolve(
    precision: str = "auto",
    channels_last: bool | None = None,
    threads: int = 0,
    device: str = "cpu",
    cpu: CPU | None = None,
    probe=None,
) -> Compute:
    """The choices for ``device`` on this machine (``cpu`` mocks it): ``precision`` ``"auto"``,
    ``channels_last`` ``None`` and ``threads`` 0 are decided here, anything else is kept.
    ``probe`` (a callable returning ``"fp32"`` or ``"bf16"``) replaces the timed probe."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    import numba
    import torch

    cpu = cpu or detect()
    name = cpu.kind
    if device.startswith("cuda"):
        name = torch.cuda.get_device_name(0)
        if precision == "auto":
            precision = "bf16" if torch.cuda.is_bf16_supported() else "fp32"
            reason = "the GPU computes bf16" if precision == "bf16" else "no bf16 on this GPU"
        else:
            reason = "configured"
        layout = False if channels_last is None else channels_last
    else:
        if precision != "auto":
            reason = "configured"
        elif cpu.native_bf16 is True:
            precision, reason = "bf16", "the CPU computes bf16 in hardware"
        elif cpu.native_bf16 is False:
            precision, reason = "fp32", "no hardware bf16 on this CPU"
        else:
            precision = (probe or cached_probe)(cpu)
            reason = "a timed probe"
        layout = torch.backends.mkldnn.is_available() if channels_last is None else channels_last
    n = threads if threads > 0 else cpu.cores
    return Compute(
        device=device,
        precision=precision,
        channels_last=bool(layout),
        torch_threads=n,
        numba_threads=min(n, numba.config.NUMBA_NUM_THREADS),
        cpu=name,
        reason=reason,
    )


def cache_path() -> Path:
    root = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "quaddqn"
    return Path(root) / "probe.json"


def cached_probe(cpu: CPU) -> str:
    """The faster precision of this CPU: a cached answer, else :func:`time_precisions` (about
    two seconds), whose answer is then cached. A cache that cannot be read or written is
    ignored (the probe just runs again next time)."""
    import torch

    key = f"{cpu.model}|{cpu.arch}|{cpu.cores}|torch {torch.__version__}"
    path = cache_path()
    try:
        cache = json.loads(path.read_text())
    except (OSError, ValueError):
        cache = {}
    if not isinstance(cache, dict):
        cache = {}
    if cache.get(key) in ("fp32", "bf16"):
        return cache[key]
    times = time_precisions()
    answer = "bf16" if times["bf16"] < 0.9 * times["fp32"] else "fp32"
    cache[key] = answer
    from quaddqn.errors import QuaddqnError
    from quaddqn.files import write_text

    try:
        write_text(path, json.dumps(cache, indent=1))
    except QuaddqnError:
        pass
    return answer


def time_precisions(repeats: int = 3) -> dict[str, float]:
    """Median seconds of a batch-32 update in each precision (channels-last), interleaved."""
    import numpy as np

    from quaddqn.dqn import DQNConfig, DQNLearner, synthetic_batch

    runs = {}
    for precision in ("fp32", "bf16"):
        config = DQNConfig(precision=precision, channels_last=True)
        learner = DQNLearner(5, config)
        batch = synthetic_batch(32, 5, config)
        learner.update(batch)  # oneDNN picks its kernels on first use
        runs[precision] = (learner, batch, [])
    for _ in range(repeats):
        for learner, batch, times in runs.values():
            start = time.perf_counter()
            learner.update(batch)
            times.append(time.perf_counter() - start)
    return {name: float(np.median(times)) for name, (_, _, times) in runs.items()}
