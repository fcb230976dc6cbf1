"""What the LeRobot export and import share: the formats, the feature and file names of the
layouts (v2.1 for GR00T, v3 for current LeRobot), and the optional extras they need (pyarrow
and PyAV: `pip install 'stagejax[lerobot]'`)."""

from __future__ import annotations

from stagejax.errors import InputError

FORMATS = ("lerobot-v2.1", "lerobot-v3")
CODEBASE_VERSION = {"lerobot-v2.1": "v2.1", "lerobot-v3": "v3.0"}
IMAGE_KEYS = ("observation.images.image", "observation.images.wrist_image")
CAMERAS = ("agentview", "robot0_eye_in_hand")  # camera c of the demos -> IMAGE_KEYS[c]
STATE_NAMES = ("eef_pos_x", "eef_pos_y", "eef_pos_z", "eef_axis_angle_x", "eef_axis_angle_y",
               "eef_axis_angle_z", "gripper_qpos_0", "gripper_qpos_1")
ACTION_NAMES = ("delta_eef_pos_x", "delta_eef_pos_y", "delta_eef_pos_z", "delta_eef_rot_x",
                "delta_eef_rot_y", "delta_eef_rot_z", "gripper")
STAGE_STATE = "observation.stage_state"
STAGE_INDEX = "stage_index"
STAGE_PROGRESS = "stage_progress"
STAGE_CANONICAL = "stage_canonical_index"  # one-based index of the frame's phrase in its task's
# canonical phrases: a column, so that the order survives LeRobot's edits (which drop meta/stagejax.json)
LANGUAGE_PERSISTENT = "language_persistent"  # v3: LeRobot's (0.6+) per-frame language columns
LANGUAGE_EVENTS = "language_events"
SUBTASK_STYLE = "subtask"  # the style of a stage's row; the active one is LeRobot's active_at(t)
LANGUAGE_ROLE = "assistant"  # the role LeRobot's annotator gives subtask rows
SUBTASK_INDEX = "subtask_index"  # the older v3 layout (read only): index into meta/subtasks.parquet
SUBTASKS_PATH = "meta/subtasks.parquet"
TASK_ANNOTATION = "annotation.human.action.task_description"  # v2.1 (GR00T)
STAGE_ANNOTATION = "annotation.human.action.stage_description"  # v2.1 (GR00T)
EXTRA_META = "meta/stagejax.json"
EXTRA_FORMAT = "stagejax-lerobot/1"
CHUNKS_SIZE = 1000
ROBOT_TYPE = "panda"
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
PIX_FMTS = ("yuv444p", "yuv420p")
# LeRobot's DEFAULT_QUANTILES, written as q01 ... q99 beside min/max/mean/std (pi0.5's QUANTILES
# normalisation needs q01/q99)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
VIDEO_GOP = 2  # frames between keyframes (LeRobot's default g), plus one at every episode start
# The encoder settings per pix_fmt; info.json records them as video.<name>, which LeRobot's edit
# tools read back when they must re-encode (without them they fall back to crf 30).
VIDEO_CRF = {"yuv444p": 0, "yuv420p": 18}
VIDEO_PRESET = "medium"
EXTRA_HINT = "pip install 'stagejax[lerobot]'"


def pyarrow_modules():
    """(pyarrow, pyarrow.parquet), or a clear error naming the extra."""
    try:
        import pyarrow as pa  # optional extra: lerobot (pyarrow)
        import pyarrow.parquet as pq  # optional extra: lerobot (pyarrow)
    except ImportError:
        raise InputError(f"LeRobot datasets need pyarrow (the `lerobot` extra): {EXTRA_HINT}") from None
    return pa, pq


def pyav():
    """The PyAV module, or a clear error naming the extra."""
    try:
        import av  # optional extra: lerobot (PyAV)
    except ImportError:
        raise InputError(f"LeRobot dataset videos need PyAV (the `lerobot` extra): {EXTRA_HINT}") from None
    return av
