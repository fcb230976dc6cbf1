"""Running the study: `runner.Runner` (`make(step, cell)`: any step reused or made;
`run_arrangement`, `eval_checkpoint`), `steps` (one record per pipeline step: folder, cache key
(`key`), inputs, group, job; `At`, `Standalone`, `Ref`, `Facts`, `register`), `arrangements`
(one record per arrangement: start, budget, interfaces, CLI help, report section),
`artifacts` (key parts, atomic writes, DONE markers, resume), `groups`
(the cells and how they are batched), `jobs` (the work itself: data, training, evaluation,
assembly), `files` (names of the run-folder files the report reads), `progress` (ETA lines, timings), `source_quality` (the source check,
step 0 of direct with every interface: its config, programs, JSON, table), `stats` (Wilson intervals), `report` (tables and plots from CSVs), `units` (one seed's
unit and its bundle: packing, digests, reading), `units_merge` (bundles into the folder the
report reads) and `cluster` (units as submitit jobs)."""
