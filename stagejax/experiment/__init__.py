"""Running the study: `runner.Runner` (schedules the arrangements and `eval` over cached
artifacts), `arrangements` (one record per arrangement: start, budget, interfaces, CLI help,
report section), `artifacts` (keys, folders, atomic writes, DONE markers, resume), `groups`
(the cells and how they are batched), `jobs` (the work itself: data, training, evaluation,
assembly), `files` (names of the run-folder files the report reads), `progress` (ETA lines, timings), `source_quality` (the source check,
step 0 of direct with every interface: its config, programs, JSON, table), `stats` (Wilson intervals), `report` (tables and plots from CSVs), `units` (one seed's
unit and its bundle: packing, digests, reading), `units_merge` (bundles into the folder the
report reads) and `cluster` (units as submitit jobs)."""
