"""GR00T-style policy and progress model in pure JAX, with training, freezing and checkpoints.

Public API: `tokenizer.Tokenizer.build`, `interfaces.{PromptTable, policy_inputs,
progress_inputs, z_value}`, `policy.{init, trainable_mask, sample_actions, flow_loss}`,
`progress.{predict, loss}`, `train.{train, train_many, make_optimizer}`,
`checkpoint.{save, load}`; building blocks in `layers`, `encoder`, `dit`, `flow`.
"""

from stagejax.model import (  # noqa: F401
    checkpoint, dit, encoder, flow, interfaces, layers, policy, progress, tokenizer, train)
