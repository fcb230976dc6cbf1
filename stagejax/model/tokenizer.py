"""Deterministic word-level tokenizer over the project's own vocabulary (nothing downloaded).

Text is read as GR00T N1.6 reads it (`stages.formalize_language`: lowercase, punctuation
removed), then split at whitespace (`split_words`), so "." and "," are not tokens.
Ids: 0 = pad, 1 = unk, then the base vocabulary (every word of the ten LIBERO-10 instructions
and of every annotation set's stage phrases, `stages.all_phrases()`, sorted), then words that
only occur in extra corpus strings (sorted). One vocabulary for every set, so a tokenizer
never depends on which set a run uses.
Base ids never depend on the corpus, so a tokenizer built with the pretraining instructions
and one built without them agree on every fine-tuning prompt.
A word list with "." in it is a tokenizer built before prompts were formalised (issue 31:
its base vocabulary always held "." and ","): it keeps reading text as it was trained to,
each punctuation mark a token (`legacy`), so older checkpoints evaluate as they trained.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

import re

from stagejax.data.stages import all_phrases, split_words  # split_words: re-exported
from stagejax.errors import InputError
from stagejax.sim.tasks import TASKS

PAD_ID = 0
UNK_ID = 1
_SPECIALS = ("<pad>", "<unk>")
_LEGACY_WORD = re.compile(r"[a-z0-9]+|[^\sa-z0-9]")  # before issue 31: punctuation marks as tokens


def task_languages() -> tuple[str, ...]:
    """The ten LIBERO-10 instructions, in task order (`sim.tasks.TASKS`)."""
    return tuple(t.language for t in TASKS)


@dataclass(frozen=True)
class Tokenizer:
    words: tuple[str, ...]  # id -> word, specials first

    @classmethod
    def build(cls, corpus: tuple[str, ...] | list[str] = ()) -> "Tokenizer":
        """Vocabulary from the LIBERO-10 instructions + every set's stage phrases, plus `corpus`."""
        base_text = list(task_languages()) + list(all_phrases())
        base = sorted({w for s in base_text for w in split_words(s)})
        extra = sorted({w for s in corpus for w in split_words(s)} - set(base))
        return cls(words=_SPECIALS + tuple(base) + tuple(extra))

    @property
    def vocab_size(self) -> int:
        return len(self.words)

    @property
    def legacy(self) -> bool:
        """Built before prompts were formalised: punctuation marks are its tokens."""
        return "." in self.words

    def words_of(self, text: str) -> list[str]:
        """The word sequence this tokenizer encodes `text` as."""
        return _LEGACY_WORD.findall(text.lower()) if self.legacy else split_words(text)

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256("\n".join(self.words).encode()).hexdigest()[:12]

    def _index(self) -> dict[str, int]:
        # cached per instance; frozen dataclass, so stash on the object dict
        idx = self.__dict__.get("_idx")
        if idx is None:
            idx = {w: i for i, w in enumerate(self.words)}
            object.__setattr__(self, "_idx", idx)
        return idx

    def encode(self, text: str, max_len: int) -> np.ndarray:
        """int32[max_len] ids, right-padded with 0. Raises InputError if the text is too long."""
        idx = self._index()
        ids = [idx.get(w, UNK_ID) for w in self.words_of(text)]
        if len(ids) > max_len:
            raise InputError(f"prompt {text!r} has {len(ids)} tokens > model.max_prompt_len="
                             f"{max_len}; raise max_prompt_len in the model config")
        out = np.zeros(max_len, np.int32)
        out[: len(ids)] = ids
        return out

    def decode(self, ids) -> str:
        return " ".join(self.words[int(i)] for i in ids if int(i) != PAD_ID)
