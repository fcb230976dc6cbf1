"""The study's real work, as functions of explicit inputs, one module per kind of job:
`sources` (what a run folder gives the jobs, and the `SourceCache` of what is built from it),
`datasets` (scenes, demos, corpus, LeRobot import / export), `training` (pretrain, progress,
fine-tune, a vmapped group of fine-tunes), `source_check`, `evaluate` (one checkpoint or
several as one program, the eval folder's files, videos), `standalone` (one checkpoint folder
on its own) and `assemble` (an arrangement's episodes.csv).

Each job writes into the folder it is given (the runner's temp folder, published whole by
`artifacts.publish_step`) and knows nothing of the run's schedule; each step's cache key is
`artifacts.step_key` (a standalone checkpoint's eval, `standalone.step_key`). The runner
calls the jobs through this namespace.
"""

from stagejax.experiment.jobs.assemble import assemble
from stagejax.experiment.jobs.datasets import (export_demos, import_demos, make_corpus,
                                               make_demos, write_scenes)
from stagejax.experiment.files import ANNOTATION_INFO, RECORDS_FILE
from stagejax.experiment.jobs.evaluate import (EvalInputs, checkpoint_views, eval_many,
                                               eval_summary, load_records, run_eval,
                                               run_inputs, save_records, write_eval,
                                               write_videos)
from stagejax.experiment.jobs.source_check import check_source
from stagejax.experiment.jobs.sources import (SourceCache, Sources, demo_tasks,
                                              interface_spec)
from stagejax.experiment.jobs.standalone import (choose_progress, eval_config,
                                                 standalone_inputs)
from stagejax.experiment.jobs.training import (PRETRAIN_SUMMARY, TRAIN_LOG, corpus_coverage,
                                               finetune, finetune_recipe, load_params,
                                               load_tokenizer, save_checkpoint, save_member,
                                               save_weights,
                                               train_finetune, train_group, train_logs,
                                               train_pretrain, train_progress)

__all__ = [
    "ANNOTATION_INFO", "EvalInputs", "PRETRAIN_SUMMARY", "RECORDS_FILE", "SourceCache",
    "Sources", "TRAIN_LOG", "assemble", "check_source", "checkpoint_views", "choose_progress",
    "corpus_coverage", "demo_tasks", "eval_config", "eval_many", "eval_summary", "export_demos",
    "finetune", "finetune_recipe", "import_demos", "interface_spec", "load_params", "load_records", "load_tokenizer",
    "make_corpus", "make_demos", "run_eval", "run_inputs", "save_checkpoint", "save_member",
    "save_records", "save_weights", "standalone_inputs", "train_finetune", "train_group",
    "train_logs", "train_pretrain", "train_progress", "write_eval", "write_scenes",
    "write_videos",
]
