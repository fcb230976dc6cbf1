"""Running the study: `runner.Runner` (schedules direct / continuation / matched / eval over
cached artifacts), `artifacts` (keys, folders, atomic writes, DONE markers, resume), `groups`
(the cells and how they are batched), `jobs` (the training / evaluation work), `provenance`,
`progress` (ETA lines, timings), `stats` (Wilson intervals) and `report` (tables and plots
from CSVs)."""
