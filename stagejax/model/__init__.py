"""GR00T-style policy and progress model in pure JAX, with training, freezing and checkpoints.

Public API: `tokenizer.Tokenizer.build`, `interfaces.{PromptTable, policy_inputs,
progress_inputs, z_value}`, `policy.{init, trainable_mask, sample_actions, flow_loss,
Regularisation, add_mask_token}`, `progress.{predict, loss}`, `train.{train (M members, one
run the group of one), member, TrainData, TrainOptions, make_optimizer}` (a phase's
`recipes.Recipe` says how),
`augment.{train_view, eval_view}` (the recipe's crop and colour jitter),
`checkpoint.{save, load, load_pretrained, view_crop}`; building blocks in `layers`,
`encoder`, `dit`, `flow`.
"""

from stagejax.model import (  # noqa: F401
    augment, checkpoint, dit, encoder, flow, interfaces, layers, policy, progress, tokenizer,
    train)
