"""LeRobot datasets from a run's demos, and demos from a LeRobot dataset.

`export(run_or_demos_dir, out_dir, fmt)` writes every demonstration of `OUT/demos` (one
episode each) as a LeRobot dataset:

  lerobot-v2.1  the layout GR00T's loader reads: data/chunk-000/episode_000000.parquet,
                videos/chunk-000/<key>/episode_000000.mp4, meta/{info.json, episodes.jsonl,
                tasks.jsonl, episodes_stats.jsonl, stats.json, modality.json}. Stage phrases
                follow GR00T's annotation convention: they are rows of tasks.jsonl after the
                instructions, and the column `annotation.human.action.stage_description`
                holds the row of each frame's stage (`annotation.human.action.task_description`
                the instruction's). modality.json names the state parts, and the ninth
                stage-state value z as the optional state key `stage_state` (its own scalar
                column `observation.stage_state`, so an 8-dim GR00T config ignores it).
  lerobot-v3    current LeRobot (codebase v3.0, as lerobot 0.7 reads and edits it):
                data/chunk-000/file-000.parquet (all episodes), videos/<key>/chunk-000/
                file-000.mp4, meta/{info.json, stats.json, tasks.parquet,
                episodes/chunk-000/file-000.parquet}. The stages are LeRobot's language
                columns: every frame's `language_persistent` holds its episode's `subtask`
                rows (the phrase, stamped with the stage's first frame), so LeRobot's
                `active_at(t, style="subtask")` is the frame's stage phrase;
                `language_events` is empty.

Both carry per frame: `observation.images.image` (agentview) and
`observation.images.wrist_image` (eye-in-hand) as video, `observation.state` (8 named dims),
`action` (7), `task_index`, `stage_index` (the ordinal stage k, one-based),
`stage_progress` (the local progress target p_t), `observation.stage_state` (z) and
`stage_canonical_index` (the phrase's index in its task's canonical phrases, which a demo's
order of stages need not show: a column, so that it survives LeRobot's edit tools, which
drop meta/stagejax.json). Stats (dataset and per episode) are min/max/mean/std/count and
LeRobot's quantiles q01/q10/q50/q90/q99. Videos are H.264 through PyAV, by default yuv444p
at crf 0 (pixels within 1-2 grey levels of the demos; yuv420p halves the colour resolution,
which at 16-64 px costs far more, but is what browsers play), with a keyframe at every
episode start and their encoder settings (video.g, video.crf, ...) in info.json, so that
LeRobot's split / delete cut by copying packets and never re-encode at its default crf 30.

`import_lerobot(src_dir, demos_dir, cfg)` reads such a dataset (either version; also one
LeRobot wrote or edited itself, and the older v3 layout with per-frame `subtask_index` into
meta/subtasks.parquet) back into a demos folder (`task{N}.npz`, `annotations.json` from the
stage phrase of every frame, `norm_stats.json`, `manifest.json`, `summary.json`), which
`data.dataset.load_dataset` and the runner's fine-tuning steps read. Instructions are matched
to LIBERO-10's tasks; images are resized to the config's camera resolution.

Needs pyarrow and PyAV: `pip install 'stagejax[lerobot]'`.

Modules: `schema` (the formats' names and paths, the extras), `export`, `reader` (the import
and video decoding); the one mp4 writer is `stagejax.sim.video.Mp4Writer`.
"""

from __future__ import annotations

from stagejax.data.lerobot.export import (DemoEpisode, demos_folder, encode_video, export,
                                          read_demos)
from stagejax.data.lerobot.reader import decode_video, import_lerobot
from stagejax.data.lerobot.schema import (ACTION_NAMES, CAMERAS, CHUNKS_SIZE, CODEBASE_VERSION,
                                          EXTRA_FORMAT, EXTRA_HINT, EXTRA_META, FORMATS,
                                          IMAGE_KEYS, LANGUAGE_EVENTS, LANGUAGE_PERSISTENT,
                                          PIX_FMTS, QUANTILES, ROBOT_TYPE, STAGE_ANNOTATION,
                                          STAGE_CANONICAL, STAGE_INDEX, STAGE_PROGRESS,
                                          STAGE_STATE, STATE_NAMES, SUBTASK_INDEX, SUBTASK_STYLE,
                                          TASK_ANNOTATION, V3_DATA_PATH, V3_VIDEO_PATH,
                                          V21_DATA_PATH, V21_VIDEO_PATH)

__all__ = ["DemoEpisode", "demos_folder", "encode_video", "export", "read_demos", "decode_video",
           "import_lerobot", "ACTION_NAMES", "CAMERAS", "CHUNKS_SIZE", "CODEBASE_VERSION",
           "EXTRA_FORMAT", "EXTRA_HINT", "EXTRA_META", "FORMATS", "IMAGE_KEYS",
           "LANGUAGE_EVENTS", "LANGUAGE_PERSISTENT", "PIX_FMTS", "QUANTILES", "ROBOT_TYPE",
           "STAGE_ANNOTATION", "STAGE_CANONICAL", "STAGE_INDEX", "STAGE_PROGRESS", "STAGE_STATE",
           "STATE_NAMES", "SUBTASK_INDEX", "SUBTASK_STYLE", "TASK_ANNOTATION", "V3_DATA_PATH",
           "V3_VIDEO_PATH", "V21_DATA_PATH", "V21_VIDEO_PATH"]
