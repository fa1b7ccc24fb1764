"""What a run records about the machine it ran on (exotherm.rundir.versions)."""

from __future__ import annotations

from exotherm.rundir.versions import ISA_FLAGS, cpu_info, machine, run_meta

CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 sse4_2 avx avx2 fma bmi2

processor\t: 1
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 sse4_2 avx avx2 fma bmi2 avx512f
"""


def test_cpu_info_reads_the_model_and_the_isa_flags_xla_compiles_for(tmp_path):
    f = tmp_path / "cpuinfo"
    f.write_text(CPUINFO)
    # the first processor's lines; the flags in ISA_FLAGS order, others (fpu, bmi2) left out
    assert cpu_info(f) == {"model": "AMD EPYC 7B13", "isa": ["sse4_2", "avx", "avx2", "fma"]}
    assert set(cpu_info(f)["isa"]) <= set(ISA_FLAGS)


def test_cpu_info_without_proc_cpuinfo_says_so(tmp_path):
    info = cpu_info(tmp_path / "missing")
    assert set(info) == {"model", "isa"} and info["isa"] is None


def test_a_runs_meta_records_the_cpu():
    meta = run_meta("PPO", 0, [0, 1])
    assert meta["cpu"] == cpu_info() and meta["job_seeds"] == [0, 1]
    assert {k: meta[k] for k in machine()} == machine()
