"""Training: one jit'd chunk of `log_every` train steps (a `lax.scan`, batches sampled on
device from the `Dataset` with `fold_in(key, step)`), progress lines between chunks, a JSON
log and a loss-curve PNG.

What a run does is its `recipes.Recipe` (loss, trainable part, AdamW and its warmup + cosine
schedule, batch, steps, dropout, image augmentation, state dropout): `train(params, recipe,
cfg, data, seeds, interfaces, options)` takes it whole, for M members (one run is the group
of one; several are one vmapped program over a leading member axis); `TrainData` is what it trains on and
`TrainOptions` the host side (name, logs, snapshot, callback), which never changes results.

While it runs, training can append one JSON line per chunk to a `train_log.jsonl` (see
`TrainWatch`; `tail -f` it) and write TensorBoard event files (tensorboardX, the
`tensorboard` extra).

Loss names: "flow" (policy, GR00T flow matching through an interface) and "progress"
(Smooth L1 of the progress head). Frozen params (mask False) get `stop_gradient` in the loss
(so XLA drops their backward pass) and `optax.set_to_zero` updates in the optimizer: they stay
bit-identical. A killed run resumes from its snapshot (`model.snapshot`).
The augmentation draws from `fold_in(step key, AUGMENT_TAG)`, dropout from the loss key's own
tags (`model.policy`): with every regularisation off the program is the one of before.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stagejax._host import atomic_write_text, atomic_writer, fmt_seconds
from stagejax._optional import available
from stagejax.config import config_hash, to_dict
from stagejax.data.dataset import sample_batch
from stagejax.data.stages import K_MAX
from stagejax.errors import ConfigError, InputError, StagejaxError
from stagejax.model import augment, interfaces, policy, progress
from stagejax.model.snapshot import Snapshot, load_snapshot, save_snapshot
from stagejax.recipes import LOSSES, Recipe

AUGMENT_TAG = 0xA06  # fold_in tag of a step's augmentation key (see model.policy's tags)
# mask token init key: fold_in(PRNGKey(member seed), MASK_TOKEN_TAG)
MASK_TOKEN_TAG = 0x70C


class TrainData(NamedTuple):
    """What a run trains on: a `data.dataset.Dataset` (or a test's dict), the prompt table
    and `sample_fn(dataset, key, batch_size) -> Batch` (default `data.dataset.sample_batch`)."""

    dataset: Any
    prompts: Any
    sample_fn: Callable = sample_batch


class TrainOptions(NamedTuple):
    """The host side of a run (none of it changes results): its name in progress lines; the
    JSON log (with its loss-curve PNG and, by default, its .jsonl beside it), the live jsonl
    and TensorBoard folder (`TrainWatch`); the snapshot to keep and resume from
    (`Snapshot`); `on_chunk(steps_done, TrainState)` after every compiled chunk (host side;
    the state is donated to the next chunk, so copy what you keep); `devices` for a group of
    several members (the member axis split over them)."""

    name: str = "train"
    log_path: Any = None
    jsonl_path: Any = None
    tensorboard: Any = None
    snapshot: Snapshot | None = None
    on_chunk: Callable | None = None
    devices: Any = None


class TrainState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    step: jax.Array  # i32 scalar: optimizer steps taken in this run


class TrainWatch:
    """Live training logs, written after every compiled chunk of `cfg.train.log_every` steps.

    jsonl_path: one JSON line per chunk: `step` (the global step at the chunk's end), `steps`
    (steps in the chunk), `loss` and `grad_norm` (means over the chunk's steps; for
    several members one value each), `lr` (at the chunk's last step), `steps_per_s` (this
    chunk's rate, compile excluded) and `train_s` (this process's training seconds so far).
    The lines are kept in the log as `log["chunks"]`: at the start the file is rewritten from
    them (empty, or the lines up to the step a snapshot resumes from: what a killed run wrote
    after its last snapshot is dropped, because those steps are trained again), then each
    chunk appends one.
    tensorboard: a folder for TensorBoard event files (scalars `loss`, `grad_norm`, `lr`,
    `steps_per_s`; `loss/member_i` for several members); a resumed run purges the events after
    its resume step. Without tensorboardX this warns once and skips them.
    """

    def __init__(self, jsonl_path=None, tensorboard=None, *, chunks: list, resume_step: int,
                 members: int | None):
        self.members = members
        self.jsonl_path = None if jsonl_path is None else os.fspath(jsonl_path)
        self._jsonl = self._tb = None
        if self.jsonl_path is not None:
            _write_jsonl(self.jsonl_path, chunks)
            self._jsonl = open(self.jsonl_path, "a")
        if tensorboard is not None:
            try:
                from tensorboardX import SummaryWriter  # noqa: PLC0415
            except ImportError:
                if not _TB_WARNED:
                    _TB_WARNED.append(True)
                    print("warning: tensorboardX is not installed; skipping TensorBoard event "
                          "files (pip install 'stagejax[tensorboard]')", file=sys.stderr,
                          flush=True)
            else:
                os.makedirs(tensorboard, exist_ok=True)
                self._tb = SummaryWriter(os.fspath(tensorboard),
                                         purge_step=resume_step + 1 if resume_step else None)

    def chunk(self, record: dict) -> None:
        if self._jsonl is not None:
            self._jsonl.write(json.dumps(record) + "\n")
            self._jsonl.flush()
        if self._tb is not None:
            step = record["step"]
            for name in ("loss", "grad_norm"):
                value = record[name]
                if isinstance(value, list):
                    for i, v in enumerate(value):
                        self._tb.add_scalar(f"{name}/member_{i}", v, step)
                else:
                    self._tb.add_scalar(name, value, step)
            self._tb.add_scalar("lr", record["lr"], step)
            self._tb.add_scalar("steps_per_s", record["steps_per_s"], step)
            self._tb.flush()

    def close(self) -> None:
        if self._jsonl is not None:
            self._jsonl.close()
        if self._tb is not None:
            self._tb.close()


_TB_WARNED: list = []  # warn once per process that tensorboardX is missing


def _write_jsonl(path: str, chunks: list) -> None:
    """The whole jsonl from the log's chunk records, atomically."""
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in chunks))


class TrainRun(NamedTuple):
    """What a run's host loop (`_run_loop`) works with besides its state: the compiled chunks
    (`chunk_fns`: {"make": n -> the jitted chunk of n steps}, filled with the compiled ones),
    their inputs (dataset, prompts, interface codes, base key), the step count, the steps per
    chunk (`cfg.train.log_every`), the lr schedule and the logs (`train`'s arguments)."""

    name: str
    chunk_fns: dict
    dataset: Any
    prompts: Any
    codes: Any
    base_key: Any
    steps: int
    chunk: int
    schedule: Callable
    cfg: Any
    start_step: int = 0
    log_path: Any = None
    snapshot: Snapshot | None = None
    on_chunk: Callable | None = None
    jsonl_path: Any = None
    tensorboard: Any = None
    members: int | None = None  # the member count of a vmapped group (None: one run)


class TrainResult(NamedTuple):
    params: dict
    opt_state: optax.OptState
    step: int
    log: dict  # host lists: step, loss, lr, grad_norm, plus timings


# ---------------------------------------------------------------- optimizer
def lr_schedule(lr: float, steps: int, warmup_ratio: float):
    """Linear warmup over `warmup_ratio * steps`, then cosine decay to 0 at `steps`."""
    warmup = max(1, int(round(warmup_ratio * steps)))
    return optax.warmup_cosine_decay_schedule(0.0, lr, warmup_steps=warmup,
                                              decay_steps=max(steps, warmup + 1), end_value=0.0)


def _decay_mask(params):
    # no weight decay on biases and norm gains/offsets (as HF Trainer, which GR00T uses)
    return jax.tree_util.tree_map_with_path(
        lambda path, _: path[-1].key not in ("b", "bias", "scale"), params)


def make_optimizer(recipe: Recipe, mask):
    """AdamW + grad-norm clip on the trainable leaves, zero updates on the frozen ones, with
    the recipe's warmup + cosine schedule over its `steps`. Returns (tx, schedule)."""
    schedule = lr_schedule(recipe.lr, recipe.steps, recipe.warmup_ratio)
    labels = jax.tree_util.tree_map(lambda m: "train" if m else "frozen", mask)
    train_tx = optax.chain(
        optax.clip_by_global_norm(recipe.grad_clip),
        optax.adamw(schedule, weight_decay=recipe.weight_decay, mask=_decay_mask),
    )
    return optax.multi_transform({"train": train_tx, "frozen": optax.set_to_zero()}, labels), schedule


def stop_frozen(params, mask):
    return jax.tree_util.tree_map(lambda p, m: p if m else jax.lax.stop_gradient(p), params, mask)


# ---------------------------------------------------------------- losses
def batch_loss(params, model_cfg, recipe: Recipe, batch, prompts, interface, key):
    """Scalar loss of one Batch under `recipe` (its loss and regularisation; the images
    already augmented). interface: i32 scalar or (B,) codes (policy loss only)."""
    phrase_k = getattr(batch, "phrase_stage", batch.stage)
    reg = policy.Regularisation.of(recipe)
    if recipe.loss == "flow":
        tokens, state64 = interfaces.policy_inputs(
            interface, prompts, prompt_id=batch.prompt_id, k=batch.stage, state8=batch.state,
            k_max=K_MAX, max_state_dim=model_cfg.max_state_dim, phrase_k=phrase_k)
        return policy.flow_loss(params, model_cfg, images=batch.images, tokens=tokens,
                                state64=state64, actions=batch.actions,
                                action_mask=batch.action_mask, key=key, reg=reg)
    if recipe.loss == "progress":
        tokens, state64 = interfaces.progress_inputs(prompts, batch.prompt_id, phrase_k,
                                                     batch.state, model_cfg.max_state_dim)
        return progress.loss(params, model_cfg, batch.images, tokens, state64, batch.progress,
                             key, reg)
    raise ConfigError(f"unknown loss {recipe.loss!r}; choose from {list(LOSSES)}")


def make_step(model_cfg, recipe: Recipe, tx, mask, sample_fn=sample_batch):
    """One train step (un-jitted): (TrainState, dataset, prompts, codes, base_key) -> (state, metrics).

    codes: i32 (M,) interface codes; each example draws one uniformly (M = 1: a fixed interface).
    The batch's images are augmented by the recipe (`augment.train_view`, key
    `fold_in(step key, AUGMENT_TAG)`); dropout draws from the loss key's tags. So the
    batches, interfaces and flow noise are the same whatever the regularisation.
    """

    def step(state: TrainState, dataset, prompts, codes, base_key):
        key = jax.random.fold_in(base_key, state.step)
        k_batch, k_loss, k_iface = jax.random.split(key, 3)
        batch = sample_fn(dataset, k_batch, recipe.batch_size)
        if recipe.augments:
            batch = batch._replace(images=augment.train_view(
                jax.random.fold_in(key, AUGMENT_TAG), batch.images, recipe.crop_scale,
                recipe.color_jitter))
        iface = codes[jax.random.randint(k_iface, (recipe.batch_size,), 0, codes.shape[0])]

        def loss_fn(p):
            return batch_loss(stop_frozen(p, mask), model_cfg, recipe, batch, prompts, iface,
                              k_loss)

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads)}
        return TrainState(params, opt_state, state.step + 1), metrics

    return step


def _chunk_fn(step, n: int, many: bool, mesh=None):
    def run(state, dataset, prompts, codes, base_key):
        def body(s, _):
            return step(s, dataset, prompts, codes, base_key)

        return jax.lax.scan(body, state, None, length=n)

    if many:
        run = jax.vmap(run, in_axes=(0, None, None, 0, 0))
        if mesh is not None:
            # Members are independent: each device trains its slice of the member axis with
            # the same per-device program, data replicated; no collective is needed.
            from jax.sharding import PartitionSpec as P

            run = jax.shard_map(run, mesh=mesh, in_specs=(P("member"), P(), P(), P("member"),
                                                          P("member")),
                                out_specs=P("member"), check_vma=False)
    # donation is a no-op (with a warning) on CPU
    donate = (0,) if jax.default_backend() != "cpu" else ()
    return jax.jit(run, donate_argnums=donate)


# ---------------------------------------------------------------- host loop
def _codes(interface) -> np.ndarray:
    seq = interface if isinstance(interface, (list, tuple, np.ndarray)) else [interface]
    if len(seq) == 0:
        raise InputError("train: empty interface list")
    return np.asarray([interfaces.interface_code(i) for i in seq], np.int32)


def _run_loop(run: TrainRun, state, extra_log: dict):
    out = sys.stdout  # looked up now: the CLI may have replaced it
    log = {"step": [], "loss": [], "lr": [], "grad_norm": [], **extra_log}
    done, t_start = 0, time.perf_counter()
    if run.snapshot is not None:
        loaded = load_snapshot(run.snapshot, state, run.steps, out)
        if loaded is not None:
            state, done, log = loaded
    log.setdefault("chunks", [])  # (a snapshot from before the jsonl lacks it)
    jsonl_path = run.jsonl_path
    if jsonl_path is None and run.log_path is not None:
        jsonl_path = os.path.splitext(os.fspath(run.log_path))[0] + ".jsonl"
    watch = TrainWatch(jsonl_path, run.tensorboard, chunks=log["chunks"],
                       resume_step=run.start_step + done if done else 0, members=run.members)
    try:
        state, log = _train_chunks(run, state, log, done, t_start, out, watch)
    finally:
        watch.close()
    log["config_hash"] = config_hash(run.cfg)
    log["config"] = to_dict(run.cfg)
    if run.log_path is not None:
        write_log(run.log_path, log)
    return state, log


def _chunk_record(log: dict, n: int, rate: float, t_run: float, members: int | None) -> dict:
    """The jsonl line of the chunk whose n steps were just appended to `log`."""
    loss = np.asarray(log["loss"][-n:], np.float64)
    gnorm = np.asarray(log["grad_norm"][-n:], np.float64)
    if loss.ndim > 1:  # (n, members): one value per member, padding members dropped
        k = loss.shape[1] if members is None else members
        mean_loss, mean_gn = loss.mean(0)[:k].tolist(), gnorm.mean(0)[:k].tolist()
    else:
        mean_loss, mean_gn = float(loss.mean()), float(gnorm.mean())
    return {"step": log["step"][-1], "steps": n, "loss": mean_loss, "grad_norm": mean_gn,
            "lr": log["lr"][-1], "steps_per_s": rate, "train_s": t_run}


class TrainingDiverged(StagejaxError):
    """The loss or gradient became NaN or infinite: the run stops before anything of it is
    published or snapshotted, so the last snapshot on disk is still a good state."""


def _check_finite(name: str, loss_t, gn_t, first_step: int, snapshot) -> None:
    """Stop at the first non-finite step of a chunk (loss_t, gn_t: (members, n) host arrays
    of the steps first_step + 1 ... first_step + n). Checked on the values the chunk already
    brought to the host, so it costs no extra sync."""
    bad = ~(np.isfinite(loss_t) & np.isfinite(gn_t))
    if not bad.any():
        return
    member, i = (int(x[0]) for x in np.nonzero(bad))
    who = f" (member {member})" if loss_t.shape[0] > 1 else ""
    kept = ""
    if snapshot is not None:
        kept = (f"; the last good snapshot {snapshot.path} is kept" if os.path.exists(snapshot.path)
                else "; no snapshot had been written yet")
    raise TrainingDiverged(
        f"[{name}] loss {float(loss_t[member, i])} / grad norm {float(gn_t[member, i])} is not "
        f"finite at step {first_step + i + 1}{who}: training stopped and no checkpoint was "
        f"published{kept}. Check the data (NaN in actions or state?) or lower train.lr")


def _train_chunks(run: TrainRun, state, log: dict, done: int, t_start: float, out, watch):
    name, chunk_fns, steps, schedule = run.name, run.chunk_fns, run.steps, run.schedule
    start_step, snapshot, members = run.start_step, run.snapshot, run.members
    inputs = (run.dataset, run.prompts, run.codes, run.base_key)
    t_run = 0.0
    resumed_at, last_save = done, time.perf_counter()
    compile_s = {}
    while done < steps:
        n = min(run.chunk, steps - done)
        if n not in chunk_fns:
            t0 = time.perf_counter()
            chunk_fns[n] = chunk_fns["make"](n).lower(state, *inputs).compile()
            compile_s[n] = time.perf_counter() - t0
        t0 = time.perf_counter()
        state, metrics = chunk_fns[n](state, *inputs)
        loss = np.asarray(metrics["loss"])  # (n,) or (members, n): the one host sync per chunk
        gnorm = np.asarray(metrics["grad_norm"])
        t_chunk = time.perf_counter() - t0
        t_run += t_chunk
        loss_t = loss.reshape(-1, n) if loss.ndim > 1 else loss[None]
        gn_t = gnorm.reshape(-1, n) if gnorm.ndim > 1 else gnorm[None]
        _check_finite(name, loss_t, gn_t, start_step + done, snapshot)
        done += n
        for i in range(n):
            g = start_step + done - n + i + 1
            log["step"].append(g)
            log["loss"].append(loss_t[:, i].tolist() if loss.ndim > 1 else float(loss_t[0, i]))
            log["grad_norm"].append(gn_t[:, i].tolist() if loss.ndim > 1 else float(gn_t[0, i]))
            log["lr"].append(float(schedule(done - n + i)))
        rate = (done - resumed_at) / max(t_run, 1e-9)
        record = _chunk_record(log, n, n / max(t_chunk, 1e-9), t_run, members)
        log["chunks"].append(record)
        watch.chunk(record)
        print(f"[{name}] step {start_step + done}/{start_step + steps} loss {loss_t[:, -1].mean():.5f}"
              f" lr {float(schedule(done - 1)):.2e} {rate:.1f} steps/s"
              f" ETA {fmt_seconds((steps - done) / rate)}", file=out, flush=True)
        if run.on_chunk is not None:  # e.g. intermediate checkpoints of a learning curve
            run.on_chunk(done, state)
        if snapshot is not None and done < steps and time.perf_counter() - last_save >= snapshot.every_s:
            save_snapshot(snapshot, state, done, steps, log)
            last_save = time.perf_counter()
    log["compile_s"] = {str(k): v for k, v in compile_s.items()}
    log["train_s"] = t_run
    log["wall_s"] = time.perf_counter() - t_start
    log["steps_per_s"] = (steps - resumed_at) / max(t_run, 1e-9)
    log["resumed_at_step"] = resumed_at
    return state, log


def _prep(params, recipe: Recipe, cfg, seed_keys):
    """Checked inputs of a run: (params with the state mask token when the recipe's state
    dropout needs one, the trainable mask, tx, schedule). seed_keys: one key per member
    (a leading axis when params are stacked) for a new mask token."""
    if not isinstance(recipe, Recipe):
        raise InputError(f"train: recipe must be a stagejax.recipes.Recipe, got "
                         f"{type(recipe).__name__}")
    if recipe.steps < 1:
        raise InputError(f"train: recipe steps must be >= 1, got {recipe.steps} (a fine-tune "
                         "recipe's steps are its arrangement's budget: TrainConfig.recipe)")
    if recipe.state_dropout > 0 and policy.MASK_TOKEN not in params:
        keys = jax.vmap(lambda k: jax.random.fold_in(k, MASK_TOKEN_TAG))(seed_keys)
        tokens = jax.vmap(lambda k: policy.add_mask_token({}, k, cfg.model)[policy.MASK_TOKEN])(keys)
        params = {**params, policy.MASK_TOKEN: tokens if _is_stacked(params, cfg)
                  else tokens[0]}
    mask = policy.trainable_mask(params, recipe.trainable)
    tx, schedule = make_optimizer(recipe, mask)
    return params, mask, tx, schedule


def _is_stacked(params, cfg) -> bool:
    ref = jax.eval_shape(lambda: policy.init(jax.random.PRNGKey(0), cfg.model))
    return (jax.tree_util.tree_leaves(ref)[0].ndim
            < np.ndim(jax.tree_util.tree_leaves(params)[0]))


def _log_extra(recipe: Recipe) -> dict:
    """What the JSON log records of the recipe (its loss and batch under the names of before,
    and the whole record)."""
    return {"loss_name": recipe.loss, "batch_size": recipe.batch_size,
            "state_dropout": recipe.state_dropout, "recipe": to_dict(recipe)}


def train(params, recipe: Recipe, cfg, data: TrainData, seeds: Sequence[int],
          interfaces: Sequence, options: TrainOptions = TrainOptions()) -> TrainResult:
    """Train M = len(seeds) members `recipe.steps` steps from `params` as `recipe` says (AdamW
    with warmup + cosine over those steps, its part trainable, its regularisation in training
    only). One run is the group of one.

    cfg: the StudyConfig (its model, `train.log_every` steps per compiled chunk, and the log's
    config record). data: `TrainData`. seeds[i]: member i's key (`PRNGKey(seed)`; step t
    draws from `fold_in(key, t)`); interfaces[i]: its interface, a name/code or a list of them
    (each example draws one uniformly). params: one tree (every member starts from it) or a
    tree stacked on a leading M axis. options: `TrainOptions` (logs, snapshot, callback,
    devices; never the results). With state dropout the params get GR00T's mask token if they
    have none (`policy.add_mask_token`, member i's key `fold_in(PRNGKey(seeds[i]),
    MASK_TOKEN_TAG)`); each member draws its own dropout and augmentation from its own seed.

    Returns params / opt_state stacked on a leading M axis (`member(tree, i)`). M > 1 is one
    vmapped program, whose member i equals the group of one with its seed and interface up
    to float reassociation; the group of one trains without the member axis (a vmapped
    program of one member may round differently), so one run's weights do not depend on how
    others are grouped. `on_chunk` sees the state with the member axis too.
    options.devices: with several (and M > 1), the member axis is split over them
    (`shard_map` on a 1-D mesh); M is padded to a multiple of the device count with copies of
    the last member, which are dropped again. The parameters equal the one-device run's up
    to float rounding only (XLA's kernels round differently for another per-device member
    count or thread split). Logs: per-member values in each line when M > 1.
    """
    n = _check_members(params, cfg, seeds, interfaces)
    one = n == 1
    seed_keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    if one:  # the group of one, without the member axis
        params = member(params, 0) if _is_stacked(params, cfg) else params
    elif not _is_stacked(params, cfg):
        params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), params)
    params, mask, tx, schedule = _prep(params, recipe, cfg, seed_keys)
    step = make_step(cfg.model, recipe, tx, mask, data.sample_fn)
    devices = list(options.devices) if options.devices is not None and not one else []
    mesh, pad = None, 0
    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("member",))
        pad = -n % len(devices)
    idx = np.minimum(np.arange(n + pad), n - 1)  # padding repeats the last member
    codes = np.stack([_codes(interfaces[i]) for i in idx])  # (M + pad, codes per member)
    if one:
        params = jax.tree_util.tree_map(jnp.array, params)  # own copy: the chunk donates it
        state = TrainState(params, tx.init(params), jnp.zeros((), jnp.int32))
        codes, keys = jnp.asarray(codes[0]), seed_keys[0]
    else:
        params = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[idx], params)
        state = TrainState(params, jax.vmap(tx.init)(params), jnp.zeros((n + pad,), jnp.int32))
        codes, keys = jnp.asarray(codes), seed_keys[idx]
    dataset, prompts = data.dataset, data.prompts
    if mesh is not None:
        shard = NamedSharding(mesh, PartitionSpec("member"))
        state, codes, keys = jax.device_put((state, codes, keys), shard)
        dataset, prompts = jax.device_put((dataset, prompts), NamedSharding(mesh, PartitionSpec()))
    on_chunk = options.on_chunk
    if one and on_chunk is not None:
        on_chunk = _with_member_axis_for(on_chunk)
    fns = {"make": lambda m: _chunk_fn(step, m, many=not one, mesh=mesh)}
    run = TrainRun(options.name, fns, dataset, prompts, codes, keys, recipe.steps,
                   cfg.train.log_every, schedule, cfg, log_path=options.log_path,
                   snapshot=options.snapshot, on_chunk=on_chunk, jsonl_path=options.jsonl_path,
                   tensorboard=options.tensorboard, members=None if one else n)
    # (the log of a group of one is a single run's: its seed, codes and per-step floats)
    extra = ({"seed": seeds[0], "interface": codes.tolist()} if one else
             {"seeds": list(seeds), "interfaces": codes[:n, 0].tolist(),
              "devices": max(1, len(devices))})
    state, log = _run_loop(run, state, {**_log_extra(recipe), **extra})
    if one:
        state = _with_member_axis(state)
    elif pad:
        state = jax.tree_util.tree_map(lambda x: x[:n], state)
        for name_ in ("loss", "grad_norm"):
            log[name_] = [v[:n] for v in log[name_]]
        if options.log_path is not None:
            write_log(options.log_path, log)
    return TrainResult(state.params, state.opt_state, recipe.steps, log)


def _check_members(params, cfg, seeds, interfaces) -> int:
    """M, the member count, after checking seeds, interfaces and stacked params agree."""
    n = len(seeds)
    if isinstance(interfaces, str) or n < 1 or len(interfaces) != n:
        raise InputError(f"train: {n} seed(s) but interfaces {interfaces!r}; give one interface "
                         "(a name, or a list of names) per seed, e.g. [101], ['original']")
    lead = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree_util.tree_leaves(params)}
    if _is_stacked(params, cfg) and lead != {n}:
        raise InputError(f"train: stacked params must have leading axis {n}")
    return n


def _with_member_axis(tree):
    """A group of one's tree as the members' (a leading axis of 1)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], tree)


def _with_member_axis_for(on_chunk):
    """`on_chunk` called with a group of one's state as the members' (`_with_member_axis`)."""
    return lambda done, state: on_chunk(done, _with_member_axis(state))


def member(tree, i: int):
    """Member i of a tree stacked on the member axis (`train`'s results)."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


# ---------------------------------------------------------------- log files
def write_log(log_path, log: dict) -> None:
    """JSON log, its per-chunk lines (same name, .jsonl; see `TrainWatch`) and a loss-curve
    PNG beside it, all written atomically."""
    log_path = os.fspath(log_path)
    atomic_write_text(log_path, json.dumps(log))
    if "chunks" in log:
        _write_jsonl(os.path.splitext(log_path)[0] + ".jsonl", log["chunks"])
    plot_loss(log, os.path.splitext(log_path)[0] + ".png")


def plot_loss(log: dict, png_path: str) -> None:
    if not available("matplotlib", "loss plots"):
        return
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    steps = np.asarray(log["step"])
    loss = np.asarray(log["loss"], np.float64)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    curves = loss[:, None] if loss.ndim == 1 else loss
    for j in range(curves.shape[1]):
        ax.plot(steps, curves[:, j], lw=0.6, alpha=0.35)
        w = max(1, len(steps) // 50)
        if len(steps) >= w:
            smooth = np.convolve(curves[:, j], np.ones(w) / w, mode="valid")
            ax.plot(steps[w - 1:], smooth, lw=1.5, label=f"member {j}" if curves.shape[1] > 1 else None)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel(f"{log.get('loss_name', '')} loss")
    if curves.shape[1] > 1:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_writer(png_path, "wb") as f:
        fig.savefig(f, format="png")
    plt.close(fig)
