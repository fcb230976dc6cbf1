"""Provenance records what a rerun must match (issue 27 item 3): the CPU's model, the
feature flags XLA's CPU code generator chooses instructions by, the core count, XLA flags and
the JAX settings that change numerics."""

import json

from stagejax._host import cpu_info, provenance

# two lines of a real Linux /proc/cpuinfo (one core of an Intel Xeon Platinum 8480+)
SAPPHIRE_RAPIDS = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480+
stepping\t: 8
flags\t\t: fpu sse4_2 avx avx2 fma f16c avx512f avx512bw avx512vl avx512_bf16 avx512_fp16 amx_tile amx_bf16 amx_int8 avx_vnni
processor\t: 1
model name\t: something else that must not win
"""


def test_cpu_info_reads_the_model_and_the_xla_features_of_the_first_core():
    info = cpu_info(SAPPHIRE_RAPIDS)
    assert info["cpu_model"] == "Intel(R) Xeon(R) Platinum 8480+"
    assert info["cpu_family_model"] == "6/143/8"
    assert "amx_bf16" in info["cpu_features_xla"] and "avx512_fp16" in info["cpu_features_xla"]
    assert "fpu" not in info["cpu_features_xla"]  # not one XLA picks instructions by


def test_hosts_with_other_flags_get_other_digests():
    zen2 = SAPPHIRE_RAPIDS.replace(" avx512f avx512bw avx512vl avx512_bf16 avx512_fp16 amx_tile"
                                   " amx_bf16 amx_int8", "")
    a, b = cpu_info(SAPPHIRE_RAPIDS), cpu_info(zen2)
    assert a["cpu_flags_sha256"] != b["cpu_flags_sha256"]
    assert "avx512f" not in b["cpu_features_xla"] and "avx2" in b["cpu_features_xla"]


def test_provenance_of_this_host_names_cpu_os_backend_and_numerics_settings():
    rec = json.loads(json.dumps(provenance("abc")))  # JSON-ready
    for key in ("cpu_model", "cpu_features_xla", "cpu_count_usable", "xla_flags", "os",
                "jax_enable_x64", "jax_default_matmul_precision", "backend_version"):
        assert key in rec, key
    assert rec["platform"] in ("cpu", "gpu", "cuda", "rocm", "tpu")  # the JAX backend
    assert rec["cpu_count_usable"] >= 1
