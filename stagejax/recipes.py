"""Training recipes: how one training phase trains (`Recipe`, one frozen record), and the named
recipes a user picks with one flag (`RECIPES`, `--recipe NAME`: one literal each).

A `Recipe` holds everything `model.train.train` needs to know about *how* to train: the loss,
the trainable mask, AdamW's settings and the warmup + cosine schedule, the batch and the step
count, and the regularisation GR00T N1.6 applies in training (DiT dropout, attention dropout,
the random crop, colour jitter, state dropout through a learned mask token). `TrainConfig`
holds one per phase: `train.pretrain` (the source checkpoint), `train.progress` (the progress
model) and `train.finetune` (every fine-tune; its step count is each arrangement's budget,
`train.direct_steps`, ..., so the stored record's `steps` is 0). `--set
train.finetune.dropout=0.2` sets one field.

Each phase's cache key is its record (`key_fields`): the fields that existed before the
records keep the flat names they had (`train.lr`, `train.pretrain_steps`, ...: keys made
before the records stay valid), and every other field enters the key once it differs from
its phase's default (`PHASE_DEFAULTS`; the regularisation's "off" values), so a key names
every field either explicitly or as its default.

JAX-free and below `config` (which holds the records in `TrainConfig`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from stagejax.errors import ConfigError

PHASES = ("pretrain", "progress", "finetune")
LOSSES = ("flow", "progress")  # GR00T's flow matching (the policy), the progress regressor
MASKS = ("pretrain", "finetune", "progress")  # model.policy.trainable_mask's parts
JITTER = ("brightness", "contrast", "saturation", "hue")  # color_jitter's four strengths


@dataclass(frozen=True)
class Recipe:
    """How one phase trains (`model.train.train`'s record).

    Optimiser: AdamW (no decay on biases and norm parameters, as HF's Trainer that GR00T
    uses) after a global-norm clip; the learning rate warms up linearly over
    `warmup_ratio * steps` steps, then decays along a cosine to 0 at `steps`.
    Regularisation, in training only (never at evaluation or sampling):
      dropout            GR00T N1.6's DiT dropout (`diffusion_model_cfg.dropout`, 0.2): in
                         each DiT block on the attention output (twice: the attention's
                         output dropout and the block's `final_dropout`), on the
                         feed-forward's hidden units and on its output
      attention_dropout  on the DiT's attention weights (N1.6's `attn_dropout`, 0.2)
      crop_scale         a random crop of this fraction of each image side, resized back
                         (N1.6's `crop_fraction` 0.95); the model is then evaluated on the
                         centre crop of the same size (`model.augment`). 1: none
      color_jitter       brightness, contrast, saturation, hue strengths with torchvision's
                         ColorJitter semantics, drawn per example (0: that one off)
      state_dropout      the chance that an example's whole state token (z included) is
                         replaced by a learned mask token (`model.policy`; GR00T's
                         `state_dropout_prob`; the flow loss only)
    """

    loss: str = "flow"
    trainable: str = "finetune"
    lr: float = 1e-4
    warmup_ratio: float = 0.05
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    batch_size: int = 64
    steps: int = 0  # 0 only in TrainConfig.finetune: the arrangement's budget fills it in
    dropout: float = 0.0
    attention_dropout: float = 0.0
    crop_scale: float = 1.0
    color_jitter: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    state_dropout: float = 0.0

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"recipe field {name}={getattr(self, name)!r}: {why}")

        for name in ("lr", "warmup_ratio", "weight_decay", "grad_clip", "dropout",
                     "attention_dropout", "crop_scale", "state_dropout"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                bad(name, "must be a number")
        if self.loss not in LOSSES:
            bad("loss", f"choose one of {list(LOSSES)}")
        if self.trainable not in MASKS:
            bad("trainable", f"choose one of {list(MASKS)} (model.policy.trainable_mask)")
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) \
                or self.batch_size < 1:
            bad("batch_size", "must be a positive integer")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            bad("steps", "must be an integer >= 0")
        if not 0.0 <= self.warmup_ratio <= 1.0:
            bad("warmup_ratio", "must be in [0, 1]")
        if not self.weight_decay >= 0.0:  # (a NaN lr stays allowed: the fault tests use one)
            bad("weight_decay", "must be >= 0")
        if not self.grad_clip > 0.0:
            bad("grad_clip", "must be > 0")
        for name in ("dropout", "attention_dropout"):
            if not 0.0 <= getattr(self, name) < 1.0:
                bad(name, "must be in [0, 1)")
        if not 0.0 < self.crop_scale <= 1.0:
            bad("crop_scale", "must be in (0, 1] (1: no crop)")
        jitter = tuple(self.color_jitter) if isinstance(self.color_jitter, (tuple, list)) else ()
        if len(jitter) != len(JITTER) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                and v >= 0 for v in jitter):
            bad("color_jitter", f"expected four values >= 0 ({', '.join(JITTER)})")
        if jitter[3] > 0.5:
            bad("color_jitter", "hue must be <= 0.5 (torchvision's range)")
        object.__setattr__(self, "color_jitter", tuple(float(v) for v in jitter))
        if not 0.0 <= self.state_dropout <= 1.0:
            bad("state_dropout", "must be in [0, 1]")
        if self.state_dropout and self.loss != "flow":
            bad("state_dropout", "only the flow loss has GR00T's state dropout")

    @property
    def jitters(self) -> bool:
        return any(self.color_jitter)

    @property
    def augments(self) -> bool:
        """Whether the training images are changed (crop or jitter)."""
        return self.crop_scale < 1.0 or self.jitters


# ------------------------------------------------------------------------- phase defaults
# Today's recipes (before GR00T's regularisation; the `cpu` and `smoke` presets keep them).
PRETRAIN = Recipe(loss="flow", trainable="pretrain", lr=3e-4, steps=5000)
PROGRESS = Recipe(loss="progress", trainable="progress", lr=1e-4, steps=10000)
FINETUNE = Recipe(loss="flow", trainable="finetune", lr=1e-4, steps=0)
PHASE_DEFAULTS = MappingProxyType({"pretrain": PRETRAIN, "progress": PROGRESS,
                                   "finetune": FINETUNE})

# The regularisation fields and their "off" values (a key names them once they are on).
OFF = MappingProxyType({"dropout": 0.0, "attention_dropout": 0.0, "crop_scale": 1.0,
                        "color_jitter": (0.0, 0.0, 0.0, 0.0), "state_dropout": 0.0})

# The flat TrainConfig fields of before the records, and where each went (the CLI's `--set
# train.lr=...` and the configs saved before the records read through this): `lr` was the
# progress model's and the fine-tunes' rate, the optimiser fields and the batch every phase's.
LEGACY_FIELDS = MappingProxyType({
    "lr": (("progress", "lr"), ("finetune", "lr")),
    "pretrain_lr": (("pretrain", "lr"),),
    "weight_decay": tuple((p, "weight_decay") for p in PHASES),
    "warmup_ratio": tuple((p, "warmup_ratio") for p in PHASES),
    "grad_clip": tuple((p, "grad_clip") for p in PHASES),
    "batch_size": tuple((p, "batch_size") for p in PHASES),
    "pretrain_steps": (("pretrain", "steps"),),
    "progress_steps": (("progress", "steps"),),
    # (zeros then; a learned mask token now: a fine-tune key with it is not the old one)
    "state_dropout": (("finetune", "state_dropout"),),
})
# A phase's key names of the fields that existed before the records.
_KEY_NAMES = {"pretrain": {"lr": "pretrain_lr", "steps": "pretrain_steps"},
              "progress": {"lr": "lr", "steps": "progress_steps"},
              "finetune": {"lr": "lr"}}  # (the fine-tune's steps: the arrangement's budget)
_SHARED = ("weight_decay", "warmup_ratio", "grad_clip", "batch_size")
FIELDS = tuple(f.name for f in dataclasses.fields(Recipe))


def check_phase(phase: str) -> str:
    if phase not in PHASES:
        close = difflib.get_close_matches(phase, PHASES, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown training phase {phase!r}; choose from {list(PHASES)}.{hint}")
    return phase


def key_fields(phase: str, recipe: Recipe) -> dict:
    """The part of `phase`'s cache key that its recipe gives (module docstring): every field,
    the old ones by their old flat names, the others when they differ from the phase's
    default (JSON-ready)."""
    base = PHASE_DEFAULTS[check_phase(phase)]
    names = _KEY_NAMES[phase]
    out = {name: getattr(recipe, name) for name in _SHARED}
    out.update({key: getattr(recipe, f) for f, key in names.items()})
    for f in FIELDS:
        if f in _SHARED or f in names or (phase == "finetune" and f == "steps"):
            continue
        value, default = getattr(recipe, f), OFF.get(f, getattr(base, f))
        if value != default:
            out[f] = list(value) if isinstance(value, tuple) else value
    return out


# ------------------------------------------------------------------------- named recipes
# GR00T N1.6's fine-tuning defaults where the study is silent (gr00t/configs/model/
# gr00t_n1d6.py: diffusion_model_cfg dropout 0.2, attn_dropout 0.2, crop_fraction 0.95; no
# colour jitter; state_dropout_prob 0). Shared/reference/gr00t-recipes.md.
GR00T_DEFAULTS = MappingProxyType({"dropout": 0.2, "attention_dropout": 0.2, "crop_scale": 0.95})
# NVIDIA's LIBERO recipe (examples/LIBERO/finetune_libero_10.sh and README)
LIBERO10_JITTER = (0.3, 0.4, 0.5, 0.08)  # brightness, contrast, saturation, hue
NVIDIA_LIBERO_MAX_STEPS = 720  # its evaluation's max_episode_steps (LIBERO-10's own: 520)


@dataclass(frozen=True)
class NamedRecipe:
    """A named change to a preset: recipe fields per phase and rollout fields, applied before
    the command line's `--set` (`config.apply_recipe`)."""

    name: str
    about: str  # one line for --help: what it is and where its values come from
    phases: Mapping[str, Mapping] = field(default_factory=dict)  # phase -> {field: value}
    rollout: Mapping = field(default_factory=dict)  # RolloutConfig fields

    def __post_init__(self):
        for phase, changes in self.phases.items():
            check_phase(phase)
            unknown = sorted(set(changes) - set(FIELDS))
            if unknown:
                raise ConfigError(f"recipe {self.name!r}: train.{phase} has no field(s) {unknown}")


RECIPES = MappingProxyType({r.name: r for r in (
    NamedRecipe(
        "gr00t",
        "GR00T N1.6's training defaults where the study is silent, in every phase: DiT and "
        "attention dropout 0.2, a random 0.95 crop in training (centre crop at evaluation); "
        "no colour jitter, no state dropout (what the paper preset uses)",
        phases={p: GR00T_DEFAULTS for p in PHASES}),
    NamedRecipe(
        "libero10",
        "NVIDIA's LIBERO-10 recipe for GR00T N1.6 (examples/LIBERO/finetune_libero_10.sh) in "
        "the fine-tunes: GR00T's defaults plus batch 640, lr 1e-4, state dropout 0.8, colour "
        "jitter 0.3/0.4/0.5/0.08; evaluation over 720 control steps (the preset's step "
        "budgets, source checkpoint and progress model are kept)",
        phases={"finetune": {**GR00T_DEFAULTS, "batch_size": 640, "lr": 1e-4,
                             "state_dropout": 0.8, "color_jitter": LIBERO10_JITTER}},
        rollout={"max_steps": NVIDIA_LIBERO_MAX_STEPS}),
)})


MAX_STEPS_HELP = ("evaluation horizon in control steps (rollout.max_steps): a number, "
                  "'libero' (the suite's own, sim.max_episode_steps: 520 for LIBERO-10) or "
                  f"'nvidia' ({NVIDIA_LIBERO_MAX_STEPS}, NVIDIA's LIBERO evaluation of GR00T "
                  "N1.6). Checkpoints are reused (their keys do not hold it); evaluations over "
                  "another horizon than the suite's go beside the others, in eval-<N>/ "
                  "folders (cells; OUT/<arrangement>/eval-<N>/ for the CSV and report)")


def parse_max_steps(text: str, suite_steps: int) -> int:
    """`--max-steps`: a positive integer, 'libero' (the suite's `suite_steps`) or 'nvidia'."""
    named = {"libero": suite_steps, "nvidia": NVIDIA_LIBERO_MAX_STEPS}
    if text in named:
        return int(named[text])
    if text.strip().isdigit() and int(text) >= 1:
        return int(text)
    raise ConfigError(f"--max-steps {text!r}: give a positive number of control steps, "
                      "'libero' or 'nvidia'")


def get(name: str) -> NamedRecipe:
    if name not in RECIPES:
        close = difflib.get_close_matches(name, RECIPES, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown recipe {name!r}; choose from {sorted(RECIPES)}.{hint}")
    return RECIPES[name]


def help_text() -> str:
    """The `--recipe` option's help: every named recipe with its line."""
    return ("a named training recipe, applied to the preset before --set (default --out "
            "runs/<preset>-<recipe>; --set train.finetune.dropout=0.2 sets one field of a "
            "phase's recipe): " + "; ".join(f"{r.name}: {r.about}" for r in RECIPES.values()))
