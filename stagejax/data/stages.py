"""Stage phrases per LIBERO-10 task, as named annotation sets (`ANNOTATION_SETS`).

The scripted experts (`data.experts`) tag every phase with a *fine* stage index (one-based,
`STAGE_PHRASES` / `NUM_STAGES` below): every pick apart from its place, so task 2 has four
fine stages and most tasks five. The demos record that fine index per frame
(`task{N}.npz["stage"]`), and an annotation set maps it onto its own stages: a set is a
grouping of each task's fine stages into consecutive runs, with one phrase per group. So the
experts and demos never change with the annotation, and any set can be derived from the
recorded demos (`AnnotationSet.stage_sequence`).

The phrases and groups are the task records' (`stagejax.task_registry`: each `TaskSpec` has
its `fine` and `subgoal` stages); this module makes sets of them (`annotation_sets(tasks)`,
`ANNOTATION_SETS` for the registry's tasks) and checks them. The per-task text below
describes those records.

Sets (`DataConfig.annotations`, the CLI's `--annotations NAME`):

* "study" (default): meets the paper's two facts about granularity. (1) Table 1: task 2's
  stages are "PressButton the stove", "Place the moka pot on the stove", "Retract arms",
  verbatim (its spelling "PressButton" included). (2) K_max = max_tau K_tau = 6 for
  LIBERO-10 (Sec. Stage-State), so some task has six stages. The paper gives no other task's
  stages, so the set is a *reconstruction*:

  - every task but 9 is "subgoal" below: "Adjacent low-level motions are grouped into
    semantic stages, so one stage can include approach, grasp, transport, and placement
    motions when they serve the same subgoal" (paper, Sec. Action Segmentation);
  - task 9 keeps its experts' six phases as six stages ("fine"'s task 9: pick up the mug,
    place it in the microwave, withdraw, move behind the door, push it shut, retract).
    Rule: a stage is a run of consecutive expert phases, so K_tau <= the task's phase
    count, and task 9 is the only task whose experts have six phases (every other task has
    at most five); K_max = 6 therefore forces task 9 to six stages, and only task 9.

  K_tau per task 0..9: 3 3 3 3 3 2 3 3 3 6.

* "subgoal": the grouping rule applied to every task (the default before issue 24): one
  stage per subgoal of the instruction, plus the final "Retract arms". Task 2 as Table 1; the
  other tasks' phrases in the same style ("Place the <object> <relation> <target>"). Per task:

  0-1, 4, 6-8  two objects, two subgoals: "Place A ...", "Place B ...", "Retract arms".
        Each "Place" stage is the fine pick + place (+ the back-off that releases it):
        approach, grasp, transport and placement of one object serve one subgoal.
        fine {1, 2} -> 1, {3, 4} -> 2, {5} -> 3.
  2     "PressButton the stove" (the knob push, fine 1), "Place the moka pot on the stove"
        (pick + place, fine {2, 3}), "Retract arms" (fine 4): the paper's Table 1.
  3     "Place the black bowl in the bottom drawer" (pick + place, fine {1, 2}), "Close the
        bottom drawer" (fine 3), "Retract arms" (fine 4): the instruction's two subgoals.
  5     "Place the book in the back compartment of the caddy" (pick + place, fine {1, 2}),
        "Retract arms" (fine 3): one subgoal, so two stages.
  9     "Place the yellow and white mug in the microwave" (pick, place and the withdrawal
        out of the microwave, fine {1, 2, 3}), "Close the microwave door" (over the door and
        push it shut, fine {4, 5}), "Retract arms" (fine 6). The withdrawal is the back-off
        that ends the placement in every other task (the hand leaving the placed object),
        so it closes the mug's stage; the door's stage begins when the hand heads for the
        door.

  Every task has K_tau <= 3, so this set alone breaks K_max = 6.

* "fine": the experts' own split (`STAGE_PHRASES`): "Pick up X" (approach, grasp, lift) ends
  with X held, "Place X ..." (transport, place, release) ends with X at its goal; task 9 also
  splits the door into withdraw / move behind / push. K_tau up to 6; task 2 has four stages,
  so this set alone breaks Table 1.

Whatever the set, z uses K_MAX = 6: the paper defines K_max = max_tau K_tau = 6 for LIBERO-10
(Sec. Stage-State), the normalisation constant of the Stage-State interface, which does not
change with the annotation.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from stagejax.errors import AnnotationError, ConfigError
from stagejax.task_registry import RETRACT, TASKS, Stage, TaskSpec

K_MAX = 6


_NOT_WORD = re.compile(r"[^\w\s]")


def formalize_language(text: str) -> str:
    """A prompt as GR00T N1.6 reads it (its `formalize_language`): lowercased, then every
    character that is neither a word character nor whitespace removed (`[^\\w\\s]` -> "").
    Every prompt the models read goes through it (`split_words`, hence the tokenizer and
    the corpus's word counts): the instructions, the TaskCtx / progress prompts and the
    corpus's prompts, so "." and "," are never tokens."""
    return _NOT_WORD.sub("", text.lower())


def stage_prompt(task: str, phrase: str) -> str:
    """TaskCtx / progress text: the task instruction followed by the active phrase (the
    ". " between them is for people; the models read `formalize_language` of it)."""
    return f"{task}. {phrase}"


def split_words(text: str) -> list[str]:
    """The words a model reads of `text`: `formalize_language`, split at whitespace (the
    tokenizer's words, `model.tokenizer`; here so that the data layer can count words too)."""
    return formalize_language(text).split()

# The experts' fine stages (also the "fine" annotation set). `stage_k` of `data.experts` is
# a one-based index into these; a demo may do two independent subgoals in the other order
# (`data.swap_prob`), each keeping its own fine index.
STAGE_PHRASES: tuple[tuple[str, ...], ...] = tuple(tuple(s.phrase for s in t.fine_stages)
                                                   for t in TASKS)
NUM_STAGES: tuple[int, ...] = tuple(len(p) for p in STAGE_PHRASES)  # fine stages per task

assert max(NUM_STAGES) == K_MAX and all(1 <= k <= K_MAX for k in NUM_STAGES)


@dataclass(frozen=True)
class AnnotationSet:
    """Named stage phrases per task, each stage a consecutive run of the experts' fine stages.

    `groups[t][j]` are the fine stage indices (one-based, ascending, consecutive) that make
    stage j+1 of task t; `phrases[t][j]` is its phrase, in the canonical (rollout) order."""

    name: str
    description: str
    phrases: tuple[tuple[str, ...], ...]
    groups: tuple[tuple[tuple[int, ...], ...], ...]

    def num_stages(self, task_id: int) -> int:
        return len(self.phrases[task_id])

    @property
    def stages_per_task(self) -> tuple[int, ...]:
        return tuple(len(p) for p in self.phrases)

    def num_fine(self, task_id: int) -> int:
        """The task's fine stage count (the groups cover 1..it, the retract last)."""
        return self.groups[task_id][-1][-1]

    def fine_to_stage(self, task_id: int) -> np.ndarray:
        """int32[NUM_STAGES[t] + 1]: entry f is the set's stage of fine stage f (entry 0 is 0)."""
        table = np.zeros(self.num_fine(task_id) + 1, np.int32)
        for j, group in enumerate(self.groups[task_id]):
            table[list(group)] = j + 1
        return table

    def stage_sequence(self, task_id: int, fine_per_frame) -> np.ndarray:
        """A demo's per-frame stage index in this set from its per-frame fine stage index."""
        fine = np.asarray(fine_per_frame, np.int64)
        n = self.num_fine(task_id)
        if fine.size and (fine.min() < 1 or fine.max() > n):
            raise AnnotationError(f"annotation set {self.name!r}, task {task_id}: fine stage "
                              f"indices must lie in 1..{n}, got "
                              f"{sorted(set(fine.tolist()))}")
        return self.fine_to_stage(task_id)[fine]


# The built-in sets: name -> description. Each task record has its "fine" and "subgoal"
# stages; "study" is a rule over them (the module docstring).
SET_DESCRIPTIONS = {
    "study": "subgoal stages, except task 9's six expert phases (Table 1 and K_max = 6; "
             "a reconstruction)",
    "subgoal": "one stage per subgoal plus Retract arms (Table 1's grouping, every task)",
    "fine": "the scripted experts' split: every pick apart from its place",
}
DEFAULT_ANNOTATION_SET = "study"


def set_stages(task: TaskSpec, set_name: str) -> tuple[Stage, ...]:
    """A task's stages (phrase, fine stages, oracle conditions) in a built-in set. "study"
    is "subgoal" but for a task with K_MAX fine stages, which keeps them: stages are runs of
    fine stages, so only such a task can have K_MAX stages, and K_max = 6 needs one."""
    if set_name == "fine" or (set_name == "study" and len(task.fine_stages) == K_MAX):
        return task.fine_stages
    if set_name in ("study", "subgoal"):
        return task.subgoal_stages
    raise ConfigError(f"{set_name!r} is not a built-in annotation set ({', '.join(SET_DESCRIPTIONS)})")


def annotation_sets(tasks: tuple[TaskSpec, ...] = TASKS) -> dict[str, AnnotationSet]:
    """The built-in sets of these task records (`ANNOTATION_SETS` is those of `TASKS`),
    checked (ValueError naming the set and task)."""
    out = {}
    for name, description in SET_DESCRIPTIONS.items():
        per_task = [set_stages(t, name) for t in tasks]
        out[name] = AnnotationSet(
            name=name, description=description,
            phrases=tuple(tuple(s.phrase for s in stages) for stages in per_task),
            groups=tuple(tuple(s.fine for s in stages) for stages in per_task))
        _check(out[name], [len(t.fine_stages) for t in tasks])
    return out


def _check(s: AnnotationSet, num_fine: list[int]) -> None:
    # Host, at import: a set that breaks these would only fail deep inside the demos step.
    if len(s.phrases) != len(num_fine) or len(s.groups) != len(num_fine):
        raise ValueError(f"annotation set {s.name!r}: needs phrases and groups for all "
                         f"{len(num_fine)} tasks")
    for t, (phrases, groups) in enumerate(zip(s.phrases, s.groups)):
        where = f"annotation set {s.name!r}, task {t}"
        if not 1 <= len(phrases) <= K_MAX or len(phrases) != len(groups):
            raise ValueError(f"{where}: {len(phrases)} phrases for {len(groups)} groups "
                             f"(K_tau must be 1..{K_MAX})")
        if len(set(phrases)) != len(phrases) or not all(p.strip() for p in phrases):
            raise ValueError(f"{where}: phrases must be non-empty and distinct: {phrases}")
        flat = [f for g in groups for f in g]
        # consecutive runs in order: a demo's fine runs then map onto one run per stage
        if flat != list(range(1, num_fine[t] + 1)) or any(
                list(g) != list(range(g[0], g[0] + len(g))) for g in groups if g):
            raise ValueError(f"{where}: groups {groups} must split fine stages "
                             f"1..{num_fine[t]} into consecutive runs, in order")
        if groups[-1] != (num_fine[t],) or phrases[-1] != RETRACT:
            raise ValueError(f"{where}: the last stage must be the fine retract alone, "
                             f"{RETRACT!r}")


ANNOTATION_SETS: dict[str, AnnotationSet] = annotation_sets(TASKS)
STUDY, SUBGOAL, FINE = (ANNOTATION_SETS[n] for n in ("study", "subgoal", "fine"))
SIX_STAGE_TASKS = tuple(t for t, n in enumerate(NUM_STAGES) if n == K_MAX)  # study keeps their phases


def annotation_set(name: str) -> AnnotationSet:
    """The named set; ConfigError naming the choices for an unknown name."""
    try:
        return ANNOTATION_SETS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown annotation set {name!r}; choose one of "
                          f"{', '.join(ANNOTATION_SETS)} (or pass an annotation file)") from None


def all_phrases() -> tuple[str, ...]:
    """Every phrase of every set (the tokenizer's vocabulary covers them all)."""
    return tuple(p for s in ANNOTATION_SETS.values() for phrases in s.phrases for p in phrases)
