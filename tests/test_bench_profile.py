"""bench/profile_step.py's pure helpers: kernels matched to the named scopes of the code."""

import pytest

from bench import profile_step


HLO = """
ENTRY %main {
  %fusion.7 = f32[8]{0} fusion(f32[8]{0} %p), kind=kLoop, calls=%fused, metadata={op_name="jit(train_step)/rollout/while/body/closed_call/policy/MLP/Dense_0/dot_general" source_file="x.py"}
  ROOT %gemm.2 = f32[8]{0} custom-call(f32[8]{0} %p), metadata={op_name="jit(train_step)/sgd/while/body/closed_call/while/body/critic_gradient/transpose(jvp(MLP))/Dense_1/dot_general"}
  %copy.1 = f32[8]{0} copy(f32[8]{0} %p)
}
"""


def test_op_names_reads_each_instructions_metadata():
    names = profile_step.op_names(HLO)
    assert names["fusion.7"].endswith("policy/MLP/Dense_0/dot_general")
    assert "critic_gradient" in names["gemm.2"]
    assert "copy.1" not in names  # no metadata


@pytest.mark.parametrize(
    "op_name, scope",
    [
        ("jit(train_step)/rollout/while/body/closed_call/env_step/vmap()/step/forward/solve", "rollout/env_step"),
        ("jit(train_step)/rollout/while/body/closed_call/policy/jit(_normal)/while", "rollout/policy"),
        ("jit(train_step)/rollout/while/body/add", "rollout"),
        ("jit(train_step)/sgd/while/body/closed_call/shuffle/gather", "sgd/shuffle"),
        ("jit(train_step)/sgd/while/body/critic_adam/mul", "sgd/critic_adam"),
        ("jit(train_step)/gae/MLP/Dense_1/dot_general", "gae"),
        ("jit(train_step)/select_n", "other"),
        ("", "other"),
    ],
)
def test_scope_of_takes_the_most_specific_named_scope(op_name, scope):
    assert profile_step.scope_of(op_name) == scope


def test_summarise_sums_kernel_time_per_scope_and_per_step():
    names = profile_step.op_names(HLO)
    # two traced steps: the policy fusion 3 ms + 1 ms, the critic gemm 4 ms twice, a copy 2 ms
    kernels = [
        ("loop_fusion_7", "fusion.7", 3e6),
        ("loop_fusion_7", "fusion.7", 1e6),
        ("sm90_gemm", "gemm.2", 4e6),
        ("sm90_gemm", "gemm.2", 4e6),
        ("copy", "copy.1", 2e6),
    ]
    summary = profile_step.summarise(kernels, names, steps=2)
    assert summary["kernels_per_step"] == 2.5
    assert summary["kernel_ms_per_step"] == pytest.approx(7.0)
    assert summary["by_scope"]["rollout/policy"] == pytest.approx(dict(ms=2.0, launches=1.0))
    assert summary["by_scope"]["sgd/critic_gradient"] == pytest.approx(dict(ms=4.0, launches=1.0))
    assert summary["by_scope"]["other"] == pytest.approx(dict(ms=1.0, launches=0.5))
    assert summary["top_kernels"][0]["kernel"] == "gemm.2"
