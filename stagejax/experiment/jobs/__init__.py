"""The study's real work, as functions of explicit inputs, one module per kind of job:
`sources` (`Sources`: the run's config, demos and annotation, which every job takes first, and
the `SourceCache` of what is built from them), `datasets` (scenes, demos, corpus, LeRobot
import / export), `training` (pretrain, progress, fine-tunes: M members as one program, one
the group of one), `source_check`, `evaluate` (M checkpoints as one program, one the group of
one; a cell's eval folder files, videos), `standalone` (one checkpoint folder on its own) and
`assemble` (an arrangement's episodes.csv).

Each job writes into the folder it is given (the runner's temp folder, published whole by
`artifacts.publish_step`) and knows nothing of the run's schedule or cache keys: which job
makes which step, from which inputs and under which key, is the step's record
(`experiment.steps`). The records call the jobs through this namespace.
"""

from stagejax.experiment.jobs.assemble import assemble
from stagejax.experiment.jobs.datasets import (export_demos, import_demos, make_corpus,
                                               make_demos, write_scenes)
from stagejax.experiment.files import ANNOTATION_INFO, RECORDS_FILE
from stagejax.experiment.jobs.evaluate import (EvalInputs, cell_inputs, checkpoint_views,
                                               eval_summary, load_records, run_eval,
                                               save_records, write_eval, write_videos)
from stagejax.experiment.jobs.source_check import check_source
from stagejax.experiment.jobs.sources import SourceCache, Sources, interface_spec
from stagejax.experiment.jobs.standalone import (choose_progress, eval_config,
                                                 standalone_inputs)
from stagejax.experiment.jobs.training import (PRETRAIN_SUMMARY, TRAIN_LOG, cells_name,
                                               corpus_coverage, finetune, load_params,
                                               load_tokenizer, save_cell, save_checkpoint,
                                               save_weights, train_figures, train_logs,
                                               train_pretrain, train_progress)

__all__ = [
    "ANNOTATION_INFO", "EvalInputs", "PRETRAIN_SUMMARY", "RECORDS_FILE", "SourceCache",
    "Sources", "TRAIN_LOG", "assemble", "cell_inputs", "cells_name", "check_source",
    "checkpoint_views", "choose_progress", "corpus_coverage", "eval_config", "eval_summary",
    "export_demos", "finetune", "import_demos", "interface_spec", "load_params",
    "load_records", "load_tokenizer", "make_corpus", "make_demos", "run_eval", "save_cell",
    "save_checkpoint", "save_records", "save_weights", "standalone_inputs", "train_figures",
    "train_logs", "train_pretrain", "train_progress", "write_eval", "write_scenes",
    "write_videos",
]
