"""Stage annotations in the study's format: build, save (atomic), load (validated), targets.

The file (`annotations.json`) is an input to everything downstream and a user may replace it
(e.g. with a VLM's segmentation), so `load` checks every rule and names the file, task, demo
and field of the first violation:

    {"format": "stagejax-annotations/1", "k_max": 6, "fps": 20, "set": "study",
     "tasks": [{"task_id": 0, "task": "<instruction>",
                "phrases": [{"index": 1, "phrase": "..."}, ...],   # canonical (rollout) order
                "demos": [{"demo": 0, "length": T,
                           "stages": [{"index": 1, "phrase": "...", "frames": [b, e],
                                       "seconds": [b/fps, e/fps]}, ...]}]}]}

Rules: b_1 = 0, b_{k+1} = e_k, e_K = length, e_k > b_k; 1 <= K <= k_max; phrases non-empty;
indices one-based and consecutive; seconds = frames / fps (to half a frame). A demo may list
its stages in another order than the task's canonical phrases (independent subgoals are done
in random order); each demo stage keeps its own phrase and the phrase's canonical index.
"set" (optional) names the annotation set (`data.stages.ANNOTATION_SETS`) the file was built
from; a user's file may leave it out. `build_set` makes a set's annotations from the demos'
per-frame fine stage indices (what the experts record).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from stagejax import task_registry
from stagejax._host import atomic_write_text, read_json
from stagejax.data.stages import K_MAX, AnnotationSet, annotation_set
from stagejax.errors import AnnotationError

FORMAT = "stagejax-annotations/1"


@dataclass(frozen=True)
class StageSpan:
    """One stage of one demo: frames `begin <= t < end`."""

    index: int  # one-based position in this demo (the ordinal stage k)
    phrase: str
    canonical_index: int  # one-based index of `phrase` in the task's canonical phrases
    begin: int
    end: int


@dataclass(frozen=True)
class DemoAnnotation:
    demo: int
    length: int
    stages: tuple[StageSpan, ...]

    @property
    def num_stages(self) -> int:
        return len(self.stages)


@dataclass(frozen=True)
class TaskAnnotation:
    task_id: int
    task: str
    phrases: tuple[str, ...]  # canonical order, index i -> stage i+1
    demos: tuple[DemoAnnotation, ...]

    def demo(self, demo_id: int) -> DemoAnnotation:
        for d in self.demos:
            if d.demo == demo_id:
                return d
        raise AnnotationError(f"task {self.task_id}: no annotation for demo {demo_id}")


@dataclass(frozen=True)
class Annotations:
    k_max: int
    fps: float
    tasks: tuple[TaskAnnotation, ...]
    set_name: str | None = None  # the annotation set it was built from (None: not recorded)

    def task(self, task_id: int) -> TaskAnnotation:
        for t in self.tasks:
            if t.task_id == task_id:
                return t
        raise AnnotationError(f"annotations: no entry for task {task_id}")

    @property
    def task_ids(self) -> tuple[int, ...]:
        return tuple(t.task_id for t in self.tasks)


# ----------------------------------------------------------------------------- targets


def progress_targets(stages: Sequence[StageSpan], length: int) -> np.ndarray:
    """p_t = clip((t - b_k) / (e_k - b_k), 0, 1) for every frame t < length (float32)."""
    p = np.zeros(length, np.float32)
    for s in stages:
        t = np.arange(s.begin, s.end)
        p[s.begin:s.end] = np.clip((t - s.begin) / (s.end - s.begin), 0.0, 1.0)
    return p


def frame_stages(stages: Sequence[StageSpan], length: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (ordinal stage k, canonical phrase index), both one-based int32."""
    k = np.zeros(length, np.int32)
    c = np.zeros(length, np.int32)
    for s in stages:
        k[s.begin:s.end] = s.index
        c[s.begin:s.end] = s.canonical_index
    return k, c


# ----------------------------------------------------------------------------- build


def spans_from_sequence(canonical_per_frame: Sequence[int], phrases: Sequence[str]) -> tuple[StageSpan, ...]:
    """Stages of one demo from its per-frame canonical stage index (one-based).

    Each maximal run of equal values is one stage, numbered in the order it happens.
    """
    seq = np.asarray(canonical_per_frame, np.int64).reshape(-1)
    if seq.size == 0:
        raise AnnotationError("stage sequence is empty")
    if seq.min() < 1 or seq.max() > len(phrases):
        raise AnnotationError(
            f"stage sequence has values outside 1..{len(phrases)}: {sorted(set(seq.tolist()))}")
    cuts = np.flatnonzero(np.diff(seq)) + 1
    begins = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [seq.size]])
    runs = seq[begins]
    if len(set(runs.tolist())) != len(runs):
        raise AnnotationError(f"stage sequence revisits a stage: runs {runs.tolist()}")
    return tuple(
        StageSpan(index=i + 1, phrase=phrases[c - 1], canonical_index=int(c), begin=int(b), end=int(e))
        for i, (c, b, e) in enumerate(zip(runs, begins, ends)))


def build(
    tasks: Mapping[int, tuple[str, Sequence[str], Sequence[Sequence[int]]]],
    fps: float = 20.0,
    k_max: int = K_MAX,
    set_name: str | None = None,
) -> Annotations:
    """Annotations from {task_id: (instruction, canonical phrases, [per-demo stage sequence])}.

    A demo's sequence is its per-frame canonical stage index (one-based); demo ids are
    0, 1, ... in list order.
    """
    out = []
    for task_id in sorted(tasks):
        task, phrases, sequences = tasks[task_id]
        demos = tuple(
            DemoAnnotation(demo=i, length=int(len(seq)), stages=spans_from_sequence(seq, phrases))
            for i, seq in enumerate(sequences))
        out.append(TaskAnnotation(int(task_id), task, tuple(phrases), demos))
    ann = Annotations(k_max=int(k_max), fps=float(fps), tasks=tuple(out), set_name=set_name)
    validate_dict(to_dict(ann), "<built annotations>", k_max=k_max)
    return ann


def build_set(
    tasks: Mapping[int, tuple[str, Sequence[Sequence[int]]]],
    stage_set: str | AnnotationSet,
    fps: float = 20.0,
    k_max: int = K_MAX,
) -> Annotations:
    """A named set's annotations from {task_id: (instruction, [per-demo fine stage sequence])}.

    The fine sequence is the experts' per-frame stage index (`task{N}.npz["stage"]`); the set
    maps each fine stage onto its own stage (`AnnotationSet.stage_sequence`), so a set stage's
    frames are the union of its fine stages' frames."""
    s = annotation_set(stage_set) if isinstance(stage_set, str) else stage_set
    return build({tid: (task, s.phrases[tid], [s.stage_sequence(tid, seq) for seq in seqs])
                  for tid, (task, seqs) in tasks.items()}, fps=fps, k_max=k_max, set_name=s.name)


def to_dict(ann: Annotations) -> dict:
    fps = ann.fps
    head = {"format": FORMAT, "k_max": ann.k_max, "fps": int(fps) if float(fps).is_integer() else fps}
    if ann.set_name is not None:
        head["set"] = ann.set_name
    return {
        **head,
        "tasks": [{
            "task_id": t.task_id,
            "task": t.task,
            "phrases": [{"index": i + 1, "phrase": p} for i, p in enumerate(t.phrases)],
            "demos": [{
                "demo": d.demo,
                "length": d.length,
                "stages": [{
                    "index": s.index,
                    "phrase": s.phrase,
                    "frames": [s.begin, s.end],
                    "seconds": [round(s.begin / fps, 4), round(s.end / fps, 4)],
                } for s in d.stages],
            } for d in t.demos],
        } for t in ann.tasks],
    }


def save(path: str | os.PathLike, ann: Annotations) -> None:
    """Write atomically (temp file in the same folder, then os.replace)."""
    atomic_write_text(path, json.dumps(to_dict(ann), indent=1))


# ----------------------------------------------------------------------------- load


def load(path: str | os.PathLike, k_max: int = K_MAX) -> Annotations:
    """Read and validate an annotation file; raises AnnotationError naming what is wrong."""
    path = os.fspath(path)
    raw = read_json(path, AnnotationError, "the annotation file")
    return validate_dict(raw, path, k_max=k_max)


def task_phrases(path, set_name: str, k_max: int = K_MAX) -> list:
    """Every LIBERO-10 task's stage phrases: the annotation file's at `path` (which may be a
    user's), the set `set_name`'s (`stages.ANNOTATION_SETS`) for the tasks it leaves out."""
    fallback = annotation_set(set_name).phrases
    ann = load(path, k_max=k_max)
    have = set(ann.task_ids)
    return [ann.task(t).phrases if t in have else fallback[t] for t in range(len(fallback))]


def annotation_info(path, set_name: str, k_max: int = K_MAX, user_file=None) -> dict:
    """Which stage annotation a run used, for its report: the set's name, or the user's file
    (`user_file`: then `set` is None), with the file in use at `path` (when it exists) giving
    its sha256, the set named inside it (`file_set`) and the stages per task."""
    info = {"set": set_name, "file": None, "file_set": None, "sha256": None, "k_max": k_max,
            "stages_per_task": {str(t): k for t, k in
                                enumerate(annotation_set(set_name).stages_per_task)}}
    if user_file:
        info.update(set=None, file=str(Path(user_file).resolve()))
    if Path(path).is_file():  # the file in use (always there after a real run)
        ann = load(path, k_max=k_max)
        info.update(file_set=ann.set_name,
                    sha256=hashlib.sha256(Path(path).read_bytes()).hexdigest(),
                    stages_per_task={str(t.task_id): len(t.phrases) for t in ann.tasks})
    return info


def _known_instructions() -> tuple[str, ...] | None:
    # LIBERO's instruction strings, from the task records (JAX-free, like this module)
    return tuple(t.language for t in task_registry.TASKS)


def validate_dict(raw, path: str, k_max: int = K_MAX) -> Annotations:
    """Check every rule of the format on a parsed JSON object and build `Annotations`."""

    def fail(where: str, field: str, msg: str):
        raise AnnotationError(f"{path}: {where}field {field!r}: {msg}")

    def need(obj, key, typ, where, field_name=None):
        name = field_name or key
        if not isinstance(obj, dict):
            fail(where, name, f"expected an object holding {key!r}, got {type(obj).__name__}")
        if key not in obj:
            fail(where, name, "missing")
        v = obj[key]
        if typ is int:
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif typ is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        else:
            ok = isinstance(v, typ)
        if not ok:
            fail(where, name, f"expected {getattr(typ, '__name__', typ)}, got {v!r}")
        return v

    if not isinstance(raw, dict):
        fail("", "<root>", f"expected a JSON object, got {type(raw).__name__}")
    fmt = need(raw, "format", str, "")
    if fmt != FORMAT:
        fail("", "format", f"expected {FORMAT!r}, got {fmt!r}")
    file_k_max = need(raw, "k_max", int, "")
    if file_k_max != k_max:
        fail("", "k_max", f"file says {file_k_max}, the study uses K_max = {k_max}")
    fps = need(raw, "fps", float, "")
    if fps <= 0:
        fail("", "fps", f"must be positive, got {fps}")
    set_name = None
    if "set" in raw:
        set_name = need(raw, "set", str, "")
        if not set_name.strip():
            fail("", "set", "is empty (leave the field out of a file that no set made)")
    tasks_raw = need(raw, "tasks", list, "")
    if not tasks_raw:
        fail("", "tasks", "is empty")

    known = _known_instructions()
    tasks, seen_tasks = [], set()
    for ti, t in enumerate(tasks_raw):
        where = f"tasks[{ti}]: "
        task_id = need(t, "task_id", int, where)
        if not 0 <= task_id < task_registry.NUM_TASKS:
            fail(where, "task_id", f"unknown task id {task_id}; LIBERO-10 ids are "
                 f"0..{task_registry.NUM_TASKS - 1}")
        if task_id in seen_tasks:
            fail(where, "task_id", f"task {task_id} appears twice")
        seen_tasks.add(task_id)
        where = f"task {task_id}: "
        task = need(t, "task", str, where)
        if not task.strip():
            fail(where, "task", "instruction is empty")
        if known is not None and task.strip().lower() != known[task_id].strip().lower():
            fail(where, "task", f"{task!r} is not task {task_id}'s instruction {known[task_id]!r}")
        phrases_raw = need(t, "phrases", list, where)
        if not phrases_raw:
            fail(where, "phrases", "is empty (K_tau must be >= 1)")
        if len(phrases_raw) > k_max:
            fail(where, "phrases", f"K_tau = {len(phrases_raw)} stages exceeds K_max = {k_max}")
        phrases = []
        for pi, p in enumerate(phrases_raw):
            pw = f"task {task_id}: phrases[{pi}]: "
            idx = need(p, "index", int, pw, "phrases.index")
            if idx != pi + 1:
                fail(pw, "phrases.index", f"expected {pi + 1} (one-based, consecutive), got {idx}")
            text = need(p, "phrase", str, pw, "phrases.phrase")
            if not text.strip():
                fail(pw, "phrases.phrase", "phrase is empty")
            if text in phrases:
                fail(pw, "phrases.phrase", f"{text!r} appears twice")
            phrases.append(text)
        canon = {p: i + 1 for i, p in enumerate(phrases)}

        demos_raw = need(t, "demos", list, where)
        demos, seen_demos = [], set()
        for di, d in enumerate(demos_raw):
            dw = f"task {task_id}: demos[{di}]: "
            demo_id = need(d, "demo", int, dw)
            if demo_id < 0 or demo_id in seen_demos:
                fail(dw, "demo", f"demo id {demo_id} is negative or repeated")
            seen_demos.add(demo_id)
            dw = f"task {task_id}, demo {demo_id}: "
            length = need(d, "length", int, dw)
            if length < 1:
                fail(dw, "length", f"must be >= 1, got {length}")
            stages_raw = need(d, "stages", list, dw)
            if not stages_raw:
                fail(dw, "stages", "is empty (K_tau must be >= 1)")
            if len(stages_raw) > k_max:
                fail(dw, "stages", f"K = {len(stages_raw)} stages exceeds K_max = {k_max}")
            spans, prev_end = [], 0
            for si, s in enumerate(stages_raw):
                sw = f"task {task_id}, demo {demo_id}, stages[{si}]: "
                idx = need(s, "index", int, sw, "stages.index")
                if idx != si + 1:
                    fail(sw, "stages.index", f"expected {si + 1} (one-based, consecutive), got {idx}")
                text = need(s, "phrase", str, sw, "stages.phrase")
                if not text.strip():
                    fail(sw, "stages.phrase", "phrase is empty")
                if text not in canon:
                    fail(sw, "stages.phrase", f"{text!r} is not one of the task's phrases {phrases}")
                frames = need(s, "frames", list, sw, "stages.frames")
                if len(frames) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) for x in frames):
                    fail(sw, "stages.frames", f"expected [b, e] integers, got {frames!r}")
                b, e = frames
                if si == 0 and b != 0:
                    fail(sw, "stages.frames", f"the first stage must begin at frame 0 (b_1 = 0), got {b}")
                if si > 0 and b != prev_end:
                    fail(sw, "stages.frames",
                         f"b_{si + 1} = {b} must equal e_{si} = {prev_end} (contiguous ranges)")
                if e <= b:
                    fail(sw, "stages.frames", f"e_k = {e} must exceed b_k = {b} (non-empty stage)")
                if si == len(stages_raw) - 1 and e != length:
                    fail(sw, "stages.frames", f"the last stage must end at the demo length {length} (e_K), got {e}")
                secs = need(s, "seconds", list, sw, "stages.seconds")
                if len(secs) != 2 or not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in secs):
                    fail(sw, "stages.seconds", f"expected [b/fps, e/fps] numbers, got {secs!r}")
                tol = 0.5 / fps  # seconds must name the same frame
                if abs(secs[0] - b / fps) > tol or abs(secs[1] - e / fps) > tol:
                    fail(sw, "stages.seconds",
                         f"{secs} disagrees with frames {frames} at fps {fps} (expected "
                         f"[{b / fps:.4f}, {e / fps:.4f}])")
                spans.append(StageSpan(idx, text, canon[text], b, e))
                prev_end = e
            demos.append(DemoAnnotation(demo_id, length, tuple(spans)))
        tasks.append(TaskAnnotation(task_id, task, tuple(phrases), tuple(demos)))
    return Annotations(k_max=file_k_max, fps=float(fps), tasks=tuple(tasks), set_name=set_name)
