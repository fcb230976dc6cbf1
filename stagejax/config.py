"""Every number of the protocol, as frozen dataclasses, and the named presets.

`get_preset(name)` returns a `StudyConfig`; `"auto"` picks `paper` when JAX sees a GPU and
`cpu` otherwise. Variants are made with `dataclasses.replace`, `override` (the CLI's `--set
section.field=value`, `--set train.finetune.dropout=0.2` for a recipe's field) and
`apply_recipe` (a named recipe of `recipes.RECIPES`, the CLI's `--recipe`). The training
section holds one `recipes.Recipe` per phase. `config_hash` fingerprints a config (or one
section of it) so that cached artifacts can be checked against the config that would make them.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
from dataclasses import dataclass, field

from stagejax import corpus_registry, interface_registry, recipes
from stagejax.errors import ConfigError
from stagejax.recipes import Recipe
from stagejax.task_registry import NUM_TASKS

# From the interface registry (one record per interface): INTERFACES is the order when this
# module is imported (a plain tuple: the default of StudyConfig.interfaces). The validation,
# the runner's cells, the CSV writer and the checkpoint reader call interface_registry.names(),
# so a record registered later reaches them too. The labels are a live view.
INTERFACES = interface_registry.names()
EVAL_GROUPS = ("cell", "seed", "all")
POINTERS = ("learned", "oracle")  # rollout.pointer: the stage pointer's source
INTERFACE_LABELS = interface_registry.LABELS


@dataclass(frozen=True)
class SimConfig:
    """LIBERO-10 on MJX."""

    # 10 ms steps, 4 line-search iterations and 32 contact points: 2.5-2.7x faster than 5 ms /
    # 8 / 64 with the same expert success and object poses within about 1.3 mm (task 4: 24 mm
    # settle error); benchmarks/RESULTS.md, sim variants. CG below 30 iterations lets objects slide.
    physics_dt: float = 0.01  # s
    control_hz: float = 20.0  # LIBERO's OSC_POSE runs at 20 Hz
    solver: str = "CG"  # Newton is pathological under vmap on CPU (mjx-notes)
    # Euler + sparse keeps LAPACK's Cholesky out of the step: implicitfast and the dense mass
    # matrix call jax.scipy cho_factor, whose batched CPU kernel deadlocks jaxlib 0.10's
    # thread pool once the vmapped batch is large (seen at 40 envs on 2 cores).
    integrator: str = "Euler"
    jacobian: str = "sparse"
    iterations: int = 30  # CG at 5 iterations lets resting 5-30 g boxes slide cm (measured)
    ls_iterations: int = 4
    max_geom_pairs: int = 32  # MJX collision caps per collision function (mjx-notes)
    max_contact_points: int = 32  # 8 resting boxes x 4 points need 32
    pos_scale: float = 0.05  # m per control step at |action| = 1 (OSC_POSE output limit)
    rot_scale: float = 0.5  # rad per control step at |action| = 1
    settle_steps: int = 10  # control steps of zero action after mapping an init state
    max_episode_steps: int = 520  # libero_10 evaluation horizon
    wait_steps: int = 10  # LIBERO evaluators' wait steps (gripper open, no motion)

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.physics_dt)))


@dataclass(frozen=True)
class CameraConfig:
    """Pure-JAX ray-cast cameras: agentview and robot0_eye_in_hand."""

    resolution: int = 64  # square images; 64 for `paper`
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")


@dataclass(frozen=True)
class DataConfig:
    """Scripted demonstrations, annotations and the training dataset."""

    demos_generated: int = 50  # successful demos generated per task
    demos_per_task: int = 30  # the study fine-tunes on the first 30
    max_demo_steps: int = 505  # longest LIBERO-10 demonstration
    demo_seed: int = 0  # key for sampled training init states and expert variety
    k_max: int = 6  # K_max = max_tau K_tau for LIBERO-10
    horizon: int = 16  # action chunk length H
    pretrain_demos_per_stage: int = 8  # single-stage sub-task episodes per (task, stage)
    max_attempts: int = 4  # regeneration rounds for failed demos before giving up
    expert_eval_episodes: int = 50  # init states per set (sampled, LIBERO's) for expert success
    corpus_seed: int = 1  # key for the pretraining corpus's sampled init states (not demo_seed)
    tasks: tuple[int, ...] = tuple(range(NUM_TASKS))  # tasks with demos (fewer in tiny presets)
    # Tasks whose experts step side by side in one batch (a killed run resumes per group). A
    # GPU is latency-bound, so ten tasks cost about one; a CPU is throughput-bound and a shared
    # batch runs until its longest task ends, so CPU presets take one task at a time.
    tasks_per_batch: int = 10
    # Chance that a demo of a two-subgoal task (0, 1, 4, 6, 7, 8) does its subgoals in the
    # other order. The study uses one ordered phrase list per task, which the rollout pointer
    # walks, so 0 by default; a swapped demo would teach the policy to act on object B while
    # the progress model is asked about object A.
    swap_prob: float = 0.0
    # Stage annotation set (`data.stages.ANNOTATION_SETS`): "study" (default: one stage per
    # subgoal plus "Retract arms", task 2 as the paper's Table 1, task 9 in its six expert
    # phases so that K_max = 6 as the paper says; a reconstruction), "subgoal" (one stage per
    # subgoal in every task, K_tau <= 3) or "fine" (the experts' split, every pick apart
    # from its place). The demos record the fine stages; the set only decides
    # annotations.json. z keeps k_max = 6 whatever the set.
    annotations: str = "study"
    # The scripted experts' pace (data.experts.machine.ExpertParams). LIBERO-10's 500 human
    # demos average 276 steps; the plans' tuned pace gives about 130, which makes the 520-step
    # horizon and the pointer's 15-frame minimum and 8-step stride a larger share of each
    # stage than in LIBERO. The study's pace is a teleoperator's: slower moves and rotation,
    # and longer dwells at grasps and releases (phase timeouts stretch with it).
    expert_speed_range: tuple[float, ...] = (0.22, 0.37)  # per-demo scale of the phase speeds
    expert_rot_speed: float = 0.3  # max |rotation action|
    expert_dwell_scale: float = 3.0  # x the grasp and release phases' waits
    # The source checkpoint's pretraining corpus (data.pretrain_corpus): "disjoint" (issue 31:
    # the corpus_registry's pick-and-place sub-tasks, whose (object, target) pairs are in no
    # study sub-task, so the source has never done one, as GR00T N1.6 had not) or
    # "in_domain" (the study's own tasks' demos cut into their stages, the corpus before).
    corpus: str = "disjoint"
    # The disjoint corpus's sub-tasks by name (corpus_registry.CORPUS_TASKS); () is all.
    corpus_tasks: tuple[str, ...] = ()

    def __post_init__(self):
        if self.corpus not in ("disjoint", "in_domain"):
            raise ConfigError(f"data.corpus {self.corpus!r}: choose disjoint or in_domain")
        try:
            corpus_registry.by_name(self.corpus_tasks)
        except ConfigError as e:  # the unknown names, the known ones and the closest
            raise ConfigError(f"data.corpus_tasks: {e}") from None
        lo_hi = self.expert_speed_range
        if len(lo_hi) != 2 or not 0.0 < lo_hi[0] <= lo_hi[1]:
            raise ConfigError(f"data.expert_speed_range {lo_hi!r}: expected two values lo,hi "
                              "with 0 < lo <= hi")
        if self.expert_rot_speed <= 0.0 or self.expert_dwell_scale <= 0.0:
            raise ConfigError("data.expert_rot_speed and data.expert_dwell_scale must be > 0")


# The plans' own fast pace (= ExpertParams' defaults; ~130-step demos, half LIBERO's): the CPU
# presets keep it, since a CPU pays for every control step of the demos and the corpus.
FAST_EXPERT_PACE = {"expert_speed_range": (0.5, 0.85), "expert_rot_speed": 0.6,
                    "expert_dwell_scale": 1.0}


@dataclass(frozen=True)
class ModelConfig:
    """GR00T-style VLA at a small width. Structure is the study's; widths are ours."""

    width: int = 128  # DiT / backbone width
    heads: int = 4
    encoder_layers: int = 2  # frozen encoder stub depth
    top_layers: int = 4  # trainable top language layers
    dit_layers: int = 32  # N1.6 DiT depth
    patch: int = 8  # image patch size (pixels)
    max_prompt_len: int = 32  # tokens; task + longest stage phrase is 30 for LIBERO-10
    vocab_size: int = 256  # token-embedding rows; the project's vocabulary is ~60 words + corpus
    num_cameras: int = 2  # agentview + robot0_eye_in_hand
    max_state_dim: int = 64  # zero-padded state input (ninth column exists everywhere)
    max_action_dim: int = 32
    state_dim: int = 8  # LIBERO state used by GR00T
    action_dim: int = 7
    horizon: int = 16
    num_inference_steps: int = 4  # Euler steps of the flow sampler
    timestep_buckets: int = 1000
    compute_dtype: str = "float32"  # "bfloat16" on GPU presets


@dataclass(frozen=True)
class TrainConfig:
    """One training recipe per phase (`recipes.Recipe`: loss, mask, optimiser, schedule,
    batch, steps, regularisation), the fine-tunes' step budgets, seeds and grouping."""

    pretrain: Recipe = recipes.PRETRAIN  # the source checkpoint
    progress: Recipe = recipes.PROGRESS  # the progress model
    finetune: Recipe = recipes.FINETUNE  # every fine-tune; steps: the arrangement's budget
    direct_steps: int = 5000
    continuation_steps: int = 1000
    seeds: tuple[int, ...] = (101, 202, 303)
    pretrain_seed: int = 0
    progress_seed: int = 1
    log_every: int = 100  # steps per compiled training chunk / progress line
    # Fine-tunes trained together as one vmapped program: each (seed, interface) alone
    # ("cell"), the interfaces of a seed ("seed"), or every cell of the arrangement ("all").
    group: str = "cell"
    # At most this many members per vmapped fine-tune program (0: no cap): a group larger
    # than the device's memory holds (30 seeds x 3 interfaces) is cut into even consecutive
    # parts (experiment.groups.split_group). The members enter the checkpoint keys.
    group_size: int = 0
    # The same cap for the evaluation groups of `rollout.eval_group` (kept here, beside
    # group_size; a member costs n_envs envs of device memory).
    eval_group_size: int = 0

    def __post_init__(self):
        for phase in recipes.PHASES:
            rec = getattr(self, phase)
            if not isinstance(rec, Recipe):
                raise ConfigError(f"train.{phase} must be a recipe record, got {rec!r}")
            want = recipes.PHASE_DEFAULTS[phase]
            # the loss is what the phase is; the part trained may vary, but the progress
            # model's head must train
            if rec.loss != want.loss or (phase == "progress" and rec.trainable != "progress"):
                raise ConfigError(f"train.{phase}: loss {rec.loss!r}, trainable "
                                  f"{rec.trainable!r}; the {phase} phase trains the loss "
                                  f"{want.loss!r}" + (" on part 'progress'"
                                                      if phase == "progress" else ""))
        if self.finetune.steps != 0:
            raise ConfigError("train.finetune.steps: a fine-tune's steps are its arrangement's "
                              "budget; set train.direct_steps / train.continuation_steps")
        for phase in ("pretrain", "progress"):
            if getattr(self, phase).steps < 1:
                raise ConfigError(f"train.{phase}.steps must be >= 1")

    def recipe(self, phase: str, steps: int | None = None) -> Recipe:
        """The recipe of `phase`, with `steps` (a fine-tune's budget) filled in when given."""
        rec = getattr(self, recipes.check_phase(phase))
        return rec if steps is None else dataclasses.replace(rec, steps=int(steps))


def replace_train(train: TrainConfig, **changes) -> TrainConfig:
    """`dataclasses.replace` of a TrainConfig that also takes the flat field names of before
    the recipe records (`recipes.LEGACY_FIELDS`: `lr` sets the progress model's and the
    fine-tunes' rate, `batch_size` every phase's, ...), applied after the records given."""
    own = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(changes) - own - set(recipes.LEGACY_FIELDS))
    if unknown:
        raise ConfigError(f"train has no field(s) {unknown}")
    train = dataclasses.replace(train, **{k: v for k, v in changes.items() if k in own})
    per_phase: dict = {}
    for name, value in changes.items():
        for phase, target in recipes.LEGACY_FIELDS.get(name, ()):
            per_phase.setdefault(phase, {})[target] = value
    return dataclasses.replace(train, **{p: dataclasses.replace(getattr(train, p), **kw)
                                         for p, kw in per_phase.items()})


@dataclass(frozen=True)
class RolloutConfig:
    """Closed-loop evaluation with the shared stage pointer."""

    action_stride: int = 8  # actions executed per 16-step chunk
    progress_stride: int = 8  # control steps between progress queries
    progress_threshold: float = 0.8
    min_stage_frames: int = 15
    # The evaluation horizon (control steps after the wait steps). LIBERO-10's is 520
    # (sim.max_episode_steps); NVIDIA evaluates GR00T N1.6 on LIBERO over 720 (`--max-steps
    # nvidia`, the libero10 recipe). Checkpoint keys do not hold it; an evaluation over
    # another horizon than the suite's goes in its own eval-<N>/ folders (experiment.artifacts).
    max_steps: int = 520
    rollout_seed: int = 7001
    n_envs: int = 10  # envs stepped together; results do not depend on it
    episodes_per_task: int = 50
    tasks: tuple[int, ...] = tuple(range(NUM_TASKS))
    # Envs computed side by side in one compiled step (n_envs is rounded up to a multiple,
    # per device). XLA rounds a matmul row differently for different batch widths, so records
    # are bitwise independent of n_envs and device count only for a fixed `lanes`; 0 vmaps
    # the whole batch (fastest, identical only up to float rounding). Results depend on it.
    lanes: int = 10
    # Checkpoints evaluated together as one vmapped program (as train.group): each (seed,
    # interface) alone ("cell"), the interfaces of a seed ("seed"), or every cell of the
    # arrangement ("all"). A group's records equal its cells' alone up to float rounding.
    eval_group: str = "cell"
    # Which stage pointer the interfaces see: "learned" (the progress model, the study's) or
    # "oracle" (the simulator's stage predicates, rollout/oracle.py: same min_stage_frames and
    # progress_stride). Learned runs also record the oracle's stage beside each request.
    pointer: str = "learned"
    # The source check (experiment/source_quality.py): the source checkpoint as the direct
    # fine-tune's step 0, every interface, whole task and first subgoal, with this run's
    # evaluation settings from LIBERO's first this-many states of each task (0: skipped).
    # The cells' batch is padded to n_envs, so up to n_envs / len(tasks) costs one batch.
    source_check_episodes: int = 50

    def __post_init__(self):
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) \
                or self.max_steps < 1:
            raise ConfigError(f"rollout.max_steps {self.max_steps!r}: a positive number of "
                              "control steps (520: LIBERO-10's horizon; 720: NVIDIA's)")
        if self.eval_group not in EVAL_GROUPS:
            raise ConfigError(f"rollout.eval_group {self.eval_group!r}: choose one of "
                              f"{', '.join(EVAL_GROUPS)}")
        if self.pointer not in POINTERS:
            raise ConfigError(f"rollout.pointer {self.pointer!r}: choose one of "
                              f"{', '.join(POINTERS)}")


@dataclass(frozen=True)
class StudyConfig:
    name: str = "paper"
    sim: SimConfig = field(default_factory=SimConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    interfaces: tuple[str, ...] = INTERFACES

    def __post_init__(self):
        known = interface_registry.names()  # live: a record registered after import counts
        bad = [i for i in self.interfaces if i not in known]
        if bad:
            raise ConfigError(f"unknown interface(s) {bad}; choose from {list(known)}")
        if self.model.horizon != self.data.horizon:
            raise ConfigError("model.horizon must equal data.horizon")
        if self.rollout.action_stride > self.model.horizon:
            raise ConfigError("rollout.action_stride cannot exceed the chunk horizon")
        if self.model.state_dim + 1 > self.model.max_state_dim:
            raise ConfigError("model.max_state_dim must leave room for the ninth state value")


_with = dataclasses.replace  # a phase's default recipe with some fields changed


def _paper() -> StudyConfig:
    # GPU-sized: an evaluation step's 500 episodes as one vmapped batch, an arrangement's
    # fine-tunes as one vmapped program and their evaluations as one (the GPU is
    # latency-bound at these widths). lr 3e-4 (GR00T's 1e-4 is for a 3B model): 5k steps of
    # 64 examples are a few passes over the 300 demos. The source (GR00T's pretraining,
    # outside the study's budget) gets 24 demos a corpus sub-task and longer training.
    # Every phase trains with GR00T N1.6's defaults where the study is silent (DiT and
    # attention dropout 0.2, the 0.95 random crop: recipes.GR00T_DEFAULTS): the model's and
    # processor's settings, so GR00T's pretraining had them too. No jitter, no state dropout.
    gr00t = recipes.GR00T_DEFAULTS
    return StudyConfig(name="paper",
                       data=DataConfig(pretrain_demos_per_stage=24),
                       model=ModelConfig(compute_dtype="bfloat16"),
                       train=TrainConfig(
                           group="all",
                           pretrain=_with(recipes.PRETRAIN, steps=8000, **gr00t),
                           progress=_with(recipes.PROGRESS, lr=3e-4, **gr00t),
                           finetune=_with(recipes.FINETUNE, lr=3e-4, **gr00t)),
                       rollout=RolloutConfig(n_envs=500, lanes=500, eval_group="all"))


def _cpu() -> StudyConfig:
    """The protocol's shape (3 seeds x 3 interfaces, every arrangement) on 2 tasks, sized so
    that a 2-core CPU runs `direct` in about 45 minutes and Original learns something.

    Not the study's scale (see PRESET_ABOUT): tasks 2 and 5 only, 32x32 cameras, width 64, a
    4-block DiT (the `paper` preset keeps the design's 32), 5 episodes per task and cell, and
    the experts' fast pace (FAST_EXPERT_PACE: demos about half as long as `paper`'s).
    Fewer tasks with more steps each: 10 demos a task, a 3,000-step source checkpoint and
    1,200 fine-tune steps at lr 3e-4 (150 steps over ten tasks learned nothing: every cell 0/10).
    Its 28-episode pretraining corpus cannot hold every study word and token position in 20
    episodes, as `paper`'s does (README, "What the source checkpoint's corpus teaches ...").
    """
    return StudyConfig(
        name="cpu",
        camera=CameraConfig(resolution=32),
        data=DataConfig(demos_generated=12, demos_per_task=10, pretrain_demos_per_stage=4,
                        tasks=(2, 5), tasks_per_batch=1, expert_eval_episodes=12, **FAST_EXPERT_PACE,
                        # the corpus's sub-tasks in the fine-tuning tasks' two scenes: 12
                        # demos share one 24-env batch of the demos' recorder (one round)
                        corpus_tasks=("s2_frying_pan_on_stove", "s5_book_in_right_compartment",
                                      "s5_mug_in_left_compartment")),
        model=ModelConfig(width=64, heads=4, encoder_layers=1, dit_layers=4, patch=8),
        # Today's recipes, without GR00T's dropout and crop (`--recipe gr00t` adds them): the
        # published CPU runs stay reproducible and their checkpoints valid, and 1,200 steps
        # barely learn as it is; they would cost ~8% per step here
        # (benchmarks/results/recipe_cost_cpu.json).
        train=TrainConfig(
            pretrain=_with(recipes.PRETRAIN, batch_size=32, steps=3000),
            progress=_with(recipes.PROGRESS, batch_size=32, lr=3e-4, steps=200),
            finetune=_with(recipes.FINETUNE, batch_size=32, lr=3e-4),
            direct_steps=1200, continuation_steps=240, log_every=50,
        ),
        # Both tasks' episodes side by side in one vmapped lane group of 10. The source
        # check runs the cells' program on the same 10 episodes (one batch per interface).
        rollout=RolloutConfig(episodes_per_task=5, n_envs=10, lanes=10, tasks=(2, 5),
                              source_check_episodes=5),
    )


def _smoke() -> StudyConfig:
    """CI-sized: every stage of the pipeline, tiny everything (the experts' fast pace)."""
    return StudyConfig(
        name="smoke",
        sim=SimConfig(max_episode_steps=48),
        camera=CameraConfig(resolution=16),
        data=DataConfig(demos_generated=2, demos_per_task=2, pretrain_demos_per_stage=1, tasks=(0, 2),
                        tasks_per_batch=1, expert_eval_episodes=2, **FAST_EXPERT_PACE,
                        corpus_tasks=("s0_ketchup_in_basket", "s2_frying_pan_on_stove")),
        model=ModelConfig(width=32, heads=2, encoder_layers=1, top_layers=4, dit_layers=4,
                          patch=8, max_prompt_len=32),
        train=TrainConfig(pretrain=_with(recipes.PRETRAIN, batch_size=8, steps=6),
                          progress=_with(recipes.PROGRESS, batch_size=8, steps=4),
                          finetune=_with(recipes.FINETUNE, batch_size=8),
                          direct_steps=4, continuation_steps=2, seeds=(101, 202), log_every=2),
        rollout=RolloutConfig(episodes_per_task=2, n_envs=4, max_steps=48, tasks=(0, 2), lanes=1,
                              source_check_episodes=2),
    )


PRESETS = {"smoke": _smoke, "cpu": _cpu, "paper": _paper}
# What each preset is, for the tables' headers: only `paper` is the study's protocol.
PRESET_ABOUT = {
    "smoke": "a CI-sized pass through every step (2 tasks, tiny model, a few training steps, "
             "the experts' fast pace); its numbers mean nothing",
    "cpu": "a 2-core-CPU check of the whole protocol on tasks 2 and 5 only, with 32x32 "
           "cameras, width 64, a 4-block DiT and the experts' fast pace (demos about half "
           "LIBERO's length); not the study's scale (the `paper` preset is: 10 tasks, 64x64, "
           "the 32-block DiT, teleoperator-paced demos, 500 episodes per cell)",
    "paper": "the study's protocol: 10 tasks, 50 episodes per task, 3 seeds",
}


def has_gpu() -> bool:
    import jax

    try:
        return any(d.platform == "gpu" for d in jax.devices())
    except RuntimeError:
        return False


def get_preset(name: str = "auto") -> StudyConfig:
    """The named preset; `auto` is `paper` on a GPU, `cpu` otherwise."""
    if name == "auto":
        name = "paper" if has_gpu() else "cpu"
    if name not in PRESETS:
        close = difflib.get_close_matches(name, PRESETS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}.{hint}")
    return PRESETS[name]()


def to_dict(cfg) -> dict:
    """A JSON-ready dict of a config (or a section of one)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def config_hash(cfg) -> str:
    """Stable 12-hex fingerprint of a config or section (field order independent)."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


# Fields that older code wrote and this code no longer has: dropped when a config is read,
# so that the checkpoints and run folders written before their removal still load.
RETIRED_FIELDS = {"rollout": ("source_check_steps",)}  # the old sub-task check's budget


def from_dict(d: dict) -> StudyConfig:
    """Inverse of `to_dict` for a whole StudyConfig (tuples restored; `RETIRED_FIELDS`
    dropped)."""
    sections = {
        "sim": SimConfig, "camera": CameraConfig, "data": DataConfig,
        "model": ModelConfig, "train": TrainConfig, "rollout": RolloutConfig,
    }
    kw = {}
    for key, value in d.items():
        if key in sections:
            cls = sections[key]
            if cls is TrainConfig:  # (also a train section of before the recipe records)
                kw[key] = _train_from_dict(value)
                continue
            names = {f.name for f in dataclasses.fields(cls)}
            if isinstance(value, dict):
                value = {k: v for k, v in value.items() if k not in RETIRED_FIELDS.get(key, ())}
            unknown = set(value) - names
            if unknown:
                raise ConfigError(f"config section {key!r} has unknown field(s) {sorted(unknown)}")
            kw[key] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        elif key == "interfaces":
            kw[key] = tuple(value)
        elif key == "name":
            kw[key] = value
        else:
            raise ConfigError(f"config has unknown field {key!r}")
    return StudyConfig(**kw)


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def _train_from_dict(d: dict) -> TrainConfig:
    """The train section of `to_dict`, or of a config saved before the recipe records (its
    flat fields go where `recipes.LEGACY_FIELDS` says, onto the default records)."""
    if not isinstance(d, dict):
        raise ConfigError(f"config section 'train' must be an object, got {type(d).__name__}")
    phases, flat = {}, {}
    for key, value in d.items():
        if key in recipes.PHASES:
            if not isinstance(value, dict):
                raise ConfigError(f"config field train.{key} must be an object (a recipe)")
            unknown = sorted(set(value) - set(recipes.FIELDS))
            if unknown:
                raise ConfigError(f"config section 'train.{key}' has unknown field(s) {unknown}")
            phases[key] = Recipe(**_tuples(value))
        else:
            flat[key] = value
    try:
        return replace_train(TrainConfig(**phases), **_tuples(flat))
    except ConfigError as e:
        raise ConfigError(f"config section 'train': {e}") from None


def _override_train(train: TrainConfig, name: str, text: str, where: str) -> TrainConfig:
    """One `--set train.NAME=VALUE`: a recipe field (`train.finetune.dropout`), a field of
    the section (`train.direct_steps`) or a flat name of before the records (`train.lr`:
    `recipes.LEGACY_FIELDS`)."""
    own = [f.name for f in dataclasses.fields(TrainConfig)]
    phase, dot, field_name = name.partition(".")
    try:
        if dot:
            recipes.check_phase(phase)
            rec = getattr(train, phase)
            if field_name not in recipes.FIELDS:
                close = difflib.get_close_matches(field_name, recipes.FIELDS, n=1)
                hint = f" Did you mean train.{phase}.{close[0]}?" if close else ""
                raise ConfigError(f"a recipe has no field {field_name!r}.{hint}")
            value = _parse_value(text, getattr(rec, field_name), where)
            return dataclasses.replace(train, **{phase: dataclasses.replace(
                rec, **{field_name: value})})
        if name in recipes.PHASES:
            raise ConfigError(f"train.{name} is a recipe: set one of its fields, e.g. "
                              f"train.{name}.lr=1e-4 (fields: {', '.join(recipes.FIELDS)})")
        if name in own:
            return dataclasses.replace(train, **{name: _parse_value(text, getattr(train, name),
                                                                    where)})
        if name in recipes.LEGACY_FIELDS:
            p, target = recipes.LEGACY_FIELDS[name][0]
            value = _parse_value(text, getattr(getattr(train, p), target), where)
            return replace_train(train, **{name: value})
    except ConfigError as e:
        if str(e).startswith("--set"):
            raise
        raise ConfigError(f"--set {where}: {e}") from None
    names = own + list(recipes.LEGACY_FIELDS) + [f"{p}.{f}" for p in recipes.PHASES
                                                 for f in recipes.FIELDS]
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" Did you mean train.{close[0]}?" if close else ""
    raise ConfigError(f"--set {where}: train has no field {name!r}.{hint}")


def apply_recipe(cfg: StudyConfig, name: str | None) -> StudyConfig:
    """`cfg` with the named recipe's changes (`recipes.RECIPES`; None: unchanged)."""
    if name is None:
        return cfg
    rec = recipes.get(name)
    train = dataclasses.replace(cfg.train, **{
        p: dataclasses.replace(getattr(cfg.train, p), **changes)
        for p, changes in rec.phases.items()})
    return dataclasses.replace(cfg, train=train,
                               rollout=dataclasses.replace(cfg.rollout, **rec.rollout))


def recipe_tag(preset: str, name: str | None) -> str | None:
    """`name` when the named recipe changes the preset (its runs get their own default
    folder), else None (no recipe, or one the preset already is: paper and gr00t)."""
    base = get_preset(preset) if name else None
    return name if name and apply_recipe(base, name) != base else None


def _parse_value(text: str, current, where: str):
    """`text` parsed as the type of the field's current value."""
    try:
        if isinstance(current, bool):
            low = text.strip().lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return low in ("true", "1", "yes")
        if isinstance(current, tuple):
            items = [t.strip() for t in text.split(",") if t.strip()]
            kind = type(current[0]) if current else str
            return tuple(kind(t) for t in items)
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        return text
    except ValueError:
        raise ConfigError(f"--set {where}={text}: expected a value of type "
                          f"{type(current).__name__} (now {current!r})") from None


def override(cfg: StudyConfig, assignments) -> StudyConfig:
    """Apply `section.field=value` assignments (the CLI's `--set`), validated by name and type."""
    for item in assignments or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.field=value, e.g. "
                              "train.direct_steps=2000")
        where, text = item.split("=", 1)
        where = where.strip()
        if where == "interfaces":
            cfg = dataclasses.replace(cfg, interfaces=_parse_value(text, cfg.interfaces, where))
            continue
        section, _, name = where.partition(".")
        sections = {f.name for f in dataclasses.fields(cfg)} - {"name", "interfaces"}
        if section not in sections:
            close = difflib.get_close_matches(section, sorted(sections), n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"--set {where}: unknown config section {section!r}; sections are "
                              f"{sorted(sections)}.{hint}")
        sub = getattr(cfg, section)
        if section == "train":
            cfg = dataclasses.replace(cfg, train=_override_train(sub, name, text, where))
            continue
        names = [f.name for f in dataclasses.fields(sub)]
        if name not in names:
            close = difflib.get_close_matches(name, names, n=1)
            hint = f" Did you mean {section}.{close[0]}?" if close else ""
            raise ConfigError(f"--set {where}: {section} has no field {name!r}.{hint}")
        value = _parse_value(text, getattr(sub, name), where)
        cfg = dataclasses.replace(cfg, **{section: dataclasses.replace(sub, **{name: value})})
    return cfg
