"""Names of the files in a run folder that the jobs write and the report reads, defined once
here because the report must stay JAX-free and the jobs import JAX."""

RECORDS_FILE = "records.npz"  # eval/: per-episode pointer records
ANNOTATION_INFO = "annotation_set.json"  # beside episodes.csv: the stages the run used
UNITS_INFO = "units.json"  # beside the arrangements of a folder merged from unit bundles
