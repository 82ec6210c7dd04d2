"""The compute choices made for the machine at hand: precision by CPU capability (mocked both
ways), the probe where the flags cannot tell (cached), threads, and what a run folder records."""

from __future__ import annotations

import tomllib

import pytest

from quaddqn import machine
from quaddqn.dqn import DQNConfig
from quaddqn.machine import CPU, detect, resolve


def _cpu(flags, arch="x86_64", cores=2):
    flags = None if flags is None else frozenset(flags)
    return CPU(model="Test CPU", arch=arch, flags=flags, cores=cores)


def _no_probe(cpu):
    raise AssertionError("the flags decide: no probe")


@pytest.mark.parametrize(
    ("flags", "precision"),
    [
        ({"avx2", "fma"}, "fp32"),  # AMD EPYC, laptops: bf16 would be emulated
        ({"avx512f", "avx512bw"}, "fp32"),  # AVX-512 without its bf16 extension
        ({"avx512f", "avx512_bf16"}, "bf16"),
        ({"avx512f", "amx_bf16", "amx_tile"}, "bf16"),  # Sapphire Rapids and later
    ],
)
def test_precision_follows_the_cpu_capability(flags, precision):
    compute = resolve(cpu=_cpu(flags), probe=_no_probe)
    assert compute.precision == precision
    assert compute.channels_last  # oneDNN is in the CPU build
    assert compute.reason.startswith("no ") == (precision == "fp32")


def test_a_configured_precision_is_kept_whatever_the_cpu():
    assert resolve("bf16", cpu=_cpu({"avx2"}), probe=_no_probe).precision == "bf16"
    assert resolve("fp32", cpu=_cpu({"amx_bf16"}), probe=_no_probe).precision == "fp32"
    assert not resolve(channels_last=False, cpu=_cpu({"avx2"})).channels_last


@pytest.mark.parametrize(("flags", "arch"), [(None, "x86_64"), ({"asimd", "bf16"}, "aarch64")])
def test_where_the_flags_cannot_tell_a_probe_decides(flags, arch):
    asked = []

    def probe(cpu):
        asked.append(cpu)
        return "bf16"

    compute = resolve(cpu=_cpu(flags, arch), probe=probe)
    assert compute.precision == "bf16" and compute.reason == "a timed probe" and len(asked) == 1


def test_the_probe_is_timed_once_then_read_from_its_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(machine.CACHE_ENV, str(tmp_path))
    timings = []

    def fake_times():
        timings.append(1)
        return {"fp32": 0.040, "bf16": 0.462}  # what an AVX2-only CPU measures

    monkeypatch.setattr(machine, "time_precisions", fake_times)
    cpu = _cpu(None, "aarch64")
    assert machine.cached_probe(cpu) == "fp32"
    assert machine.cached_probe(cpu) == "fp32"
    assert len(timings) == 1
    other = CPU(model="Other", arch="aarch64", flags=None, cores=2)
    monkeypatch.setattr(machine, "time_precisions", lambda: {"fp32": 0.04, "bf16": 0.01})
    assert machine.cached_probe(other) == "bf16"  # another CPU: its own entry
    (tmp_path / "probe.json").write_text("not json")
    assert machine.cached_probe(other) == "bf16"  # a broken cache is probed again


def test_the_real_probe_times_both_precisions():
    times = machine.time_precisions(repeats=1)
    assert set(times) == {"fp32", "bf16"} and all(t > 0 for t in times.values())


def test_threads_are_the_usable_cores_unless_configured():
    assert resolve(cpu=_cpu({"avx2"}, cores=2)).torch_threads == 2
    assert resolve(cpu=_cpu({"avx2"}, cores=1)).torch_threads == 1
    compute = resolve(threads=3, cpu=_cpu({"avx2"}, cores=2))
    assert compute.torch_threads == 3 and compute.numba_threads >= 1


def test_detect_reads_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: AMD EPYC 7B13 64-Core Processor\n"
        "flags\t\t: fpu sse avx2 fma\n\nprocessor\t: 1\nflags\t\t: fpu sse avx2 fma\n"
    )
    cpu = detect(info)
    assert cpu.model == "AMD EPYC 7B13" and cpu.flags == {"fpu", "sse", "avx2", "fma"}
    assert cpu.cores >= 1
    if cpu.arch == "x86_64":
        assert cpu.native_bf16 is False and cpu.kind == "AMD EPYC 7B13 (avx2)"
    assert detect(tmp_path / "missing").flags is None


def test_configs_written_before_precision_keep_their_bf16_setting():
    assert DQNConfig.from_dict({"bf16": True}).precision == "bf16"
    assert DQNConfig.from_dict({"bf16": False}).precision == "fp32"
    assert DQNConfig.from_dict({}).precision == "auto"
    with pytest.raises(Exception, match="precision"):
        DQNConfig.from_dict({"precision": "fp16"})


def test_a_run_folder_records_the_resolved_choice(tmp_path):
    from dataclasses import replace

    from conftest import tiny_config

    from quaddqn.train import Trainer

    config = tiny_config(40)
    config = replace(config, dqn=replace(config.dqn, precision="auto", channels_last=None))
    trainer = Trainer(config, tmp_path / "run", seed=0)
    trainer.start()
    written = tomllib.loads((tmp_path / "run" / "config.toml").read_text())
    assert written["dqn"]["precision"] in ("fp32", "bf16")
    assert written["dqn"]["channels_last"] is trainer.config.dqn.channels_last
    assert written["machine"]["precision"] == written["dqn"]["precision"]
    assert written["machine"]["torch_threads"] == 1  # the config asks for one thread
    assert written["dqn"]["precision"] == resolve(cpu=detect()).precision
